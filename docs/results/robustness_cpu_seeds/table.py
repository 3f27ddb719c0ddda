"""Per-seed table of a `robustness.py --seeds` folder, from its JSON:
python docs/results/robustness_cpu_seeds/table.py [FOLDER]"""

import json
import sys
from pathlib import Path

folder = Path(sys.argv[1] if len(sys.argv) > 1 else Path(__file__).parent)
s = json.loads((folder / "seeds.json").read_text())
print("| seed | device | total s | pooled verified, pose on: a / b / c | obstacle edits only "
      "| cf loss a / b / c | η* a / b / c |")
print("|---|---|---|---|---|---|---|")
for i, run in enumerate(s["runs"]):
    r = json.loads((folder / f"seed_{run['seed']}" / "results.json").read_text())
    c = r["controllers"]
    rates = [" / ".join(f"{c[n]['scene'][m]['pooled']['verified_rate']:.3f}" for n in "abc")
             for m in ("pose", "environment")]
    print(f"| {run['seed']} | {run['device']} | {run['total_s']:.0f} | {rates[0]} | {rates[1]} | "
          + " / ".join(f"{c[n]['cf_loss']:.4f}" for n in "abc") + " | "
          + " / ".join(f"{c[n]['noise_eta_star_mean']:.3f}" for n in "abc") + " |")
print()
for f, v in s["findings"].items():
    d = ", ".join(f"{x['mean']:+.3g} [{x['ci'][0]:+.3g}, {x['ci'][1]:+.3g}]"
                  for x in v["differences"])
    print(f"- {f}: **{v['verdict']}** (holds in {v['holds_in']} of {v['of']}; {d})")
