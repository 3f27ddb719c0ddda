"""Restarts against the CPU budget: controller a's scene sweeps (the quick preset's 190 pairs,
both modes) at 8 restarts (the default) and at 4, on the default run's checkpoints and keys:
python docs/results/restarts_trials/run.py CKPT_DIR OUT_JSON
(CKPT_DIR: `robustness.py --out`'s folder from the quick default, seed 0). The 8-restart sweep
is the default's own and must repeat its numbers."""
import dataclasses
import sys
import time

import jax
import numpy as np

from cgen_jax.control import goals as gl
from cgen_jax.io import write_json
from cgen_jax.pipelines import husky, husky_scene, robustness
from cgen_jax.pipelines.common import Stages, provenance

ckpt, out = sys.argv[1], sys.argv[2]
cfg = robustness.get_config("quick")
stages = Stages("restarts", print)
prep = husky.prepare(cfg.husky, ckpt, seed=0, progress=False, log=print, stages=stages)
sc = robustness.scenarios(cfg, prep)
thetas, goals = gl.goal_grid(cfg.n_goals, prep.speed)
k_sc = jax.random.split(husky.key_of(0, "scene"))[1]  # controller a's key in run()
th = np.tile(np.asarray(thetas), len(sc["images"]))
res = {"provenance": provenance(), "controller": "a", "pairs": len(th), "runs": {}}
for restarts in (8, 4):
    ss = dataclasses.replace(cfg.husky.scene_search, restarts=restarts)
    c = dataclasses.replace(cfg, husky=dataclasses.replace(cfg.husky, scene_search=ss))
    t0 = time.perf_counter()
    decks = robustness.scene_sweep(c, prep, prep.controllers["a"], sc, np.asarray(goals),
                                   thetas, k_sc, stages, f"a_r{restarts}")
    wall = time.perf_counter() - t0
    row = {"wall_s": wall}
    for m, r in decks.items():
        s = husky_scene.summarise(r, th)
        row[m] = {"search_s": r["search_s"], "verify_s": r["verify_s"],
                  "screened_s": r.get("screened_s"),
                  "gradient": [s["verified_rate"], s["verified_ci"]],
                  "pooled": [s["pooled"]["verified_rate"], s["pooled"]["verified_ci"]]}
        print(restarts, m, row[m], flush=True)
    res["runs"][restarts] = row
    write_json(out, res)
