"""Redraw augment.png from results.json: python docs/results/robustness_augment_quick/figures.py"""

import json
from pathlib import Path

from cgen_jax import plots

here = Path(__file__).parent
a = json.loads((here / "results.json").read_text())["augment"]
plots.augmentation({m: {"completion_rate": t["tours"]["completion_rate"],
                        "completion_ci": t["tours"]["completion_ci"],
                        "mean_progress": t["tours"]["mean_progress"], "cf_loss": None}
                    for m, t in a["models"].items()}, here / "augment.png",
                   title=f"scene-space counterfactual augmentation of controller b "
                         f"({a['selected']} decks each; ± 95 % interval over "
                         f"{a['held_out_layouts']} held-out layouts)")
