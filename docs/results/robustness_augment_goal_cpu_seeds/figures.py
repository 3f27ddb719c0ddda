"""Redraw augment_seeds.png from seeds.json: each model's tour completion on the 256 held-out
cones + barriers layouts, per seed (dots), mean and 95 % t-interval over seeds (python figures.py)."""
import json
from pathlib import Path

from cgen_jax import plots

here = Path(__file__).parent
aug = json.loads((here / "seeds.json").read_text())["augment"]
flat = {m: v["completion_rate"] for m, v in aug["models"].items()}
plots.over_seeds(flat, list(flat), here / "augment_seeds.png", ylim=(0, 1),
                 title="tours completed of 256 held-out cones+barriers layouts, seeds 0, 1, 2 "
                       f"({' / '.join(map(str, aug['selected']['per_seed']))} decks a set)")
