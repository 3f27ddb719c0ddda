"""Issue 36's question, "what moved the arm's CPU default from 0.797 to 0.586?": the four runs
of `python experiments/arm.py --seed 0` of 2026-12-22 and the two of 2026-12-25 kept here, side
by side (python summary.py)."""
import json
from pathlib import Path

RUNS = {"old": "c26c15a (the commit of docs/results/arm_quick), mujoco 4.2.0",
        "old41": "c26c15a, mujoco / mujoco-mjx 4.1.0",
        "old317": "c26c15a, mujoco / mujoco-mjx 3.17.0",
        "new": "dd7d4f1 (main on 2026-12-22), mujoco 4.2.0",
        "dd7d4f1_ynn_on_epyc": "dd7d4f1, 2026-12-25's machine (AMD EPYC, 2 cores), ynn on",
        "dd7d4f1_ynn_off_epyc": "dd7d4f1, 2026-12-25's machine, XLA:CPU ynn fusion off"}
here = Path(__file__).parent
print("| code, MuJoCo | MJX-verified | classical on the image | failed at an added cube |")
print("|---|---|---|---|")
committed = json.loads((here.parents[0] / "arm_quick" / "results.json").read_text())
for name, what in [("committed", "docs/results/arm_quick (2026-12-15, versions unrecorded)"),
                   *RUNS.items()]:
    r = committed if name == "committed" else json.loads((here / f"{name}.json").read_text())
    print(f"| {what} | {r['mjx_success_rate']:.3f} | {r['classical_success_rate']:.3f} | "
          f"{r['failed_at_added_object']} |")
