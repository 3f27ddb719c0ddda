"""The RESULTS.md table of this folder's results.json (python table.py [results.json])."""
import json
import sys
from pathlib import Path

path = Path(sys.argv[1] if len(sys.argv) > 1 else Path(__file__).with_name("results.json"))
res = json.loads(path.read_text())


def cell(r, bold=False):
    lo, hi = r["verified_ci"]
    v = f"{r['verified_rate']:.2f}"
    return f"{'**' + v + '**' if bold else v} [{lo:.2f}, {hi:.2f}] / {r['halved_rate']:.2f}"


print("| draw | controller | gradient | screened 1x | screened 2x | pooled: gradient + screened 1x"
      " | pooled from screened | new collisions: gradient / screened 2x / pooled |")
print("|---|---|---|---|---|---|---|---|")
for draw, d in res["draws"].items():
    n = d["n_scenarios"] * d["n_goals"]
    for name, c in d["controllers"].items():
        s1, s2, p = c["screened"]["1x"], c["screened"]["2x"], c["pooled"]
        print(f"| {draw} ({n}) | {name} | {cell(c)} | {cell(s1)} | {cell(s2)} | {cell(p, True)} "
              f"| {p['from_screened_rate']:.2f} | {c['new_collision_rate']:.3f} / "
              f"{s2['new_collision_rate']:.3f} / {p['new_collision_rate']:.3f} |")

if res.get("mode") == "environment":  # per goal angle, the gradient search's verified rate
    for draw, d in res["draws"].items():
        names = list(d["controllers"])
        print(f"\n| goal angle ({draw} draw) | " + " | ".join(names) + " |")
        print("|---|" + "---|" * len(names))
        rows = zip(*(d["controllers"][n]["per_goal"] for n in names))
        for row in rows:
            print(f"| {row[0]['theta_deg']:+.0f}° | "
                  + " | ".join(f"{r['verified_rate']:.2f}" for r in row) + " |")
