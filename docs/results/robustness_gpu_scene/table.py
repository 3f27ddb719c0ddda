"""The edits of the gradient search's verified-or-kept decks per controller and goal angle, from
results.json (GPU preset): obstacles added / removed, moved (count), robot turn (signed, deg).
python table.py [MODE]  (pose, the default, or environment)"""
import json
import sys
from pathlib import Path

mode = sys.argv[1] if len(sys.argv) > 1 else "pose"
r = json.loads((Path(__file__).parent / "results.json").read_text())
names = list(r["controllers"])
print(f"| goal angle | " + " | ".join(f"{n}: +obst / -obst / moved / turn" for n in names) + " |")
print("|---|" + "---|" * len(names))
rows = {n: r["controllers"][n]["scene"][mode]["per_goal"] for n in names}
for i, g in enumerate(rows[names[0]]):
    cells = []
    for n in names:
        e = rows[n][i]["edits"]
        cells.append(f"{e['cones_added'] + e['barriers_added']:.1f} / "
                     f"{e['cones_removed'] + e['barriers_removed']:.1f} / {e['moved']:.1f} / "
                     f"{e['robot_turn_deg']:+.0f}°")
    print(f"| {g['theta_deg']:+.0f}° | " + " | ".join(cells) + " |")
