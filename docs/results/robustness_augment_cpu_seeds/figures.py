"""Redraw augment_seeds.png from seeds.json: each model's tour completion per seed (dots), mean
and 95 % t-interval over seeds, on the held-out cones + barriers layouts (left) and on the
augmented controller's failure decks of a fresh draw (right), into FOLDER/augment_seeds.png:
python figures.py [FOLDER] (default: this folder; also ../robustness_augment_a_cpu_seeds)."""
import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

here = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).parent
s = json.loads((here / "seeds.json").read_text())
aug = s["augment"]
models = list(aug["models"])
c = aug["controller"]
fig, axes = plt.subplots(1, 2, figsize=(10, 3.6), sharey=True)
panels = [(f"{aug['held_out_layouts'][0]} held-out cones+barriers layouts", lambda m: aug["models"][m]["completion_rate"]),
          (f"{c}'s failure decks of a fresh draw ({' / '.join(map(str, aug['eval_decks']['per_seed']))}"
           " a seed)", lambda m: aug["models"][m]["failure_decks"]["completion_rate"])]
for ax, (title, get) in zip(axes, panels):
    for i, m in enumerate(models):
        r = get(m)
        ax.scatter(np.full(len(r["per_seed"]), i) + np.linspace(-0.12, 0.12, len(r["per_seed"])),
                   r["per_seed"], s=14, color="tab:gray", zorder=3)
        lo, hi = r["ci"] if r.get("ci") else (r["mean"], r["mean"])
        ax.errorbar(i, r["mean"], yerr=[[r["mean"] - lo], [hi - r["mean"]]], fmt="o",
                    color="tab:blue", capsize=4, zorder=4)
    ax.set_xticks(range(len(models)), models, rotation=20, fontsize=8)
    ax.set_ylim(0, 1)
    ax.set_title(title, fontsize=9)
axes[0].set_ylabel("tours completed")
fig.suptitle(f"failure-deck augmentation of {c}, seeds {', '.join(map(str, s['seeds']))} "
             f"({' / '.join(map(str, aug['selected']['per_seed']))} decks a set); mean and 95 % "
             "t-interval over seeds", fontsize=9)
fig.tight_layout()
fig.savefig(here / "augment_seeds.png", dpi=120)
