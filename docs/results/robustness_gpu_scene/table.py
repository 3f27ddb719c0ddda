"""The edits of the gradient search's decks per controller and goal angle, from results.json
(GPU preset): cones added / removed, barriers added / removed (a pair), metres moved, the
robot's signed turn (deg); then the same over all angles.
python table.py [MODE]  (pose, the default, or environment)"""
import json
import sys
from pathlib import Path

mode = sys.argv[1] if len(sys.argv) > 1 else "pose"
r = json.loads((Path(__file__).parent / "results.json").read_text())
names = list(r["controllers"])


def cell(e):
    return (f"{e['cones_added']:.1f} / {e['cones_removed']:.1f} / {e['barriers_added']:.1f} / "
            f"{e['barriers_removed']:.1f} / {e['moved_m']:.2f} m / {e['robot_turn_deg']:+.0f}°")


print("| goal angle | " + " | ".join(f"{n}: cones +/- / barriers +/- / moved / turn"
                                     for n in names) + " |")
print("|---|" + "---|" * len(names))
rows = {n: r["controllers"][n]["scene"][mode]["per_goal"] for n in names}
for i, g in enumerate(rows[names[0]]):
    print(f"| {g['theta_deg']:+.0f}° | " + " | ".join(cell(rows[n][i]["edits"]) for n in names)
          + " |")
print("| all | " + " | ".join(cell(r["controllers"][n]["scene"][mode]["edits"]) for n in names)
      + " |")
