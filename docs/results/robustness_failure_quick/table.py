"""The failure study's tables and rank_agreement.png, from results.json:
python docs/results/robustness_failure_quick/table.py"""
import json
from pathlib import Path

from cgen_jax import plots
from cgen_jax.pipelines import robustness

here = Path(__file__).parent
r = json.loads((here / "results.json").read_text())
gt, ra = r["ground_truth"], r["rank_agreement"]
names = ra["controllers"]
print("| controller | trained on | tours completed [95 %] (the truth) | smallest failure edit, "
      "obstacles [95 %] | none / cones / cones+barriers | already failing | broken | held "
      f"past {r['failure_config']['start_edits']} |")
print("|---|---|---|---|---|---|---|---|")
for n in names:
    f, o = r["controllers"][n]["failure"], gt["overall"][n]
    print(f"| {n} | {r['controllers'][n]['trained_on']} | {o['completion_rate']:.2f} "
          f"[{o['completion_ci'][0]:.2f}, {o['completion_ci'][1]:.2f}] | "
          f"**{f['min_edits_mean']:.2f}** [{f['min_edits_ci'][0]:.2f}, {f['min_edits_ci'][1]:.2f}]"
          f" | " + " / ".join(f"{v['min_edits_mean']:.2f}" for v in f["regimes"].values())
          + f" | {f['failed_before_rate']:.2f} | {f['broken_rate']:.2f} | {f['held_rate']:.2f} |")
print()
print(robustness.measures_table(ra))
plots.rank_agreement(ra, here / "rank_agreement.png")
