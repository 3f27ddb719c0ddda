"""The 256-layout ground truth and each measure's rank agreement with it, from results.json:
python docs/results/robustness_truth256_quick/table.py"""
import json
from pathlib import Path

from cgen_jax import plots
from cgen_jax.pipelines import robustness

here = Path(__file__).parent
r = json.loads((here / "results.json").read_text())
gt, ra = r["ground_truth"], r["rank_agreement"]
names = ra["controllers"]
print("| controller | " + " | ".join(f"completed: {g}" for g in gt["regimes"])
      + " | all regimes [95 %] | mean progress | tours with a collision |")
print("|---|" + "---|" * (len(gt["regimes"]) + 3))
for n in gt["rank"]:
    o = gt["overall"][n]
    print(f"| {n} | " + " | ".join(f"{gt['regimes'][g]['controllers'][n]['completion_rate']:.3f}"
                                   for g in gt["regimes"])
          + f" | **{o['completion_rate']:.3f}** [{o['completion_ci'][0]:.3f}, "
            f"{o['completion_ci'][1]:.3f}] | {o['mean_progress']:.3f} | "
            f"{o['tours_with_collision']:.3f} |")
print()
print(robustness.measures_table(ra))
plots.rank_agreement(ra, here / "rank_agreement.png")
