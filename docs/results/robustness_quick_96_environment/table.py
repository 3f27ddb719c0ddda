"""Obstacle edits only at the 96-demo CPU default, first draw: the table in README.md and
docs/RESULTS.md from results.json (python table.py)."""
import json
from pathlib import Path

res = json.loads(Path(__file__).with_name("results.json").read_text())
d = res["draws"]["first"]
print("| controller | gradient: verified [95 %] | fell > 0.1 m | halved | screened 1x: verified | "
      "pooled: verified [95 %] | fell > 0.1 m | new collisions (pooled) | unrealisable (pooled) |")
print("|---|---|---|---|---|---|---|---|---|")
for name, c in d["controllers"].items():
    p, s1 = c["pooled"], c["screened"]["1x"]
    print(f"| {name} | {c['verified_rate']:.3f} [{c['verified_ci'][0]:.2f}, "
          f"{c['verified_ci'][1]:.2f}] | {c['improved_rate']:.2f} | {c['halved_rate']:.2f} | "
          f"{s1['verified_rate']:.3f} | **{p['verified_rate']:.3f}** [{p['verified_ci'][0]:.2f}, "
          f"{p['verified_ci'][1]:.2f}] | {p['improved_rate']:.2f} | "
          f"{p['new_collision_rate']:.3f} | {p['unrealisable_rate']:.3f} |")
names = list(d["controllers"])
print("\n| goal angle | " + " | ".join(f"{n}: gradient verified / fell > 0.1 m" for n in names)
      + " |")
print("|---|" + "---|" * len(names))
for row in zip(*(d["controllers"][n]["per_goal"] for n in names)):
    print(f"| {row[0]['theta_deg']:+.0f}° | " + " | ".join(
        f"{r['verified_rate']:.2f} / {r.get('improved_rate', float('nan')):.2f}" for r in row)
        + " |")
