"""The ceiling of the pose-mode scene counterfactual on the first draw (the robustness job's
10 x 19 pairs, CPU default, seed 0): per controller the gradient search (the default, the same
key as `docs/results/robustness_quick_pooled/run.py`), the screened baseline at 1x (49 draws a
pair) and at 512 draws (10.5x), each driven in MJX, and their union (any of them verified),
binned by the original drive's error.
python ceiling.py CKPT_DIR OUT_JSON [CONTROLLER ...]"""
import dataclasses
import sys

import jax
import numpy as np

from cgen_jax.control import goals as gl
from cgen_jax.io import write_json
from cgen_jax.pipelines import husky, robustness
from cgen_jax.pipelines.common import Stages, provenance

ckpt, out = sys.argv[1], sys.argv[2]
names = sys.argv[3:] or list(husky.CONTROLLERS)
big = 512 * 25 / 1224  # 512 draws at 25 passes each, as a multiple of the search's 1,224
cfg = robustness.get_config("quick")
h = cfg.husky
cfg = dataclasses.replace(cfg, husky=dataclasses.replace(h, scene_search=dataclasses.replace(
    h.scene_search, modes=("pose",), random_budgets=(), screened_budgets=(1.0, big))))
stages = Stages("ceiling", print)
prep = husky.prepare(cfg.husky, ckpt, seed=0, progress=False, log=print, stages=stages)
sc = robustness.scenarios(cfg, prep)
thetas, goals = gl.goal_grid(cfg.n_goals, prep.speed)
key = husky.key_of(0, "scene")
bins = [(0.0, 0.3), (0.3, 0.6), (0.6, 1.0), (1.0, np.inf)]
res = {"provenance": provenance(), "draws_big": 512, "controllers": {}}
for name in husky.CONTROLLERS:
    key, k_n = jax.random.split(key)
    if name not in names:
        continue
    r = robustness.scene_sweep(cfg, prep, prep.controllers[name], sc, np.asarray(goals),
                               thetas, k_n, stages, name)["pose"]
    sets = {"gradient": r["verified"], "screened_1x": r["screened"][1.0]["verified"],
            "screened_512": r["screened"][big]["verified"]}
    sets["pooled"] = sets["gradient"] | sets["screened_1x"]
    sets["union"] = sets["pooled"] | sets["screened_512"]
    e0 = np.asarray(r["error_before"])
    row = {k: float(np.mean(v)) for k, v in sets.items()}
    row["by_error_before"] = [
        {"bin_m": [lo, None if hi == np.inf else hi], "pairs": int(m.sum()),
         **{k: float(np.mean(v[m])) if m.any() else None for k, v in sets.items()}}
        for lo, hi in bins for m in [(e0 >= lo) & (e0 < hi)]]
    row["screened_s"] = float(r["screened_s"])
    res["controllers"][name] = row
    print(name, {k: round(v, 3) for k, v in row.items() if isinstance(v, float)}, flush=True)
    for b in row["by_error_before"]:
        print("  ", b, flush=True)
    write_json(out, {**res, "timings_s": stages.timings_s})
