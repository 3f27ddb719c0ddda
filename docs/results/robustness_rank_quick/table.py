"""The rank study's tables and rank_agreement.png, from results.json:
python docs/results/robustness_rank_quick/table.py"""
import json
from pathlib import Path

from cgen_jax import plots

here = Path(__file__).parent
r = json.loads((here / "results.json").read_text())
gt, ra = r["ground_truth"], r["rank_agreement"]
names = ra["controllers"]
print("| controller | trained on | " + " | ".join(f"tours completed: {g}" for g in gt["regimes"])
      + " | all regimes [95 %] | mean progress |")
print("|---|---|" + "---|" * (len(gt["regimes"]) + 2))
for n in names:
    rep = r["training"]["controllers"][n]
    what = r["controllers"][n]["trained_on"] + (
        f", {rep['share_of_demos']:.0%} of its demos" if "share_of_demos" in rep else "") + (
        ", no augmentation" if rep.get("augmentation") is False else "")
    o = gt["overall"][n]
    print(f"| {n} | {what} | " + " | ".join(
        f"{gt['regimes'][g]['controllers'][n]['completion_rate']:.2f}" for g in gt["regimes"])
        + f" | {o['completion_rate']:.2f} [{o['completion_ci'][0]:.2f}, "
          f"{o['completion_ci'][1]:.2f}] | {o['mean_progress']:.2f} |")
print()
print("| measure | larger = more robust | " + " | ".join(names)
      + " | Kendall τ vs completion | vs progress | MJX rollouts a controller |")
print("|---|---|" + "---|" * (len(names) + 3))
fmt = lambda v: "n/a" if v is None else f"{v:.4g}"  # noqa: E731
for m, x in ra["measures"].items():
    print(f"| {m} | {'yes' if x['larger_is_more_robust'] else 'no'} | "
          + " | ".join(fmt(v) for v in x["values"])
          + f" | {fmt(x['kendall_tau'])} | {fmt(x['kendall_tau_progress'])} | "
            f"{x['mjx_rollouts']:,} ({x['simulated_s']:,.0f} s simulated) |")
c = ra["ground_truth_cost"]
print(f"\nGround truth: {c['mjx_rollouts']:,} tours a controller ({c['simulated_s']:,.0f} s "
      f"simulated).")
plots.rank_agreement(ra, here / "rank_agreement.png")
