"""The latent path (the paper's VAE) on the CPU default's held-out second draw (21 x 19 pairs a
controller), with the keys ``robustness.run(space="both", second_draw=7)`` uses there:
python latent_second.py CKPT_DIR OUT_JSON (CKPT_DIR: a finished or interrupted
`experiments/robustness.py` run's --out whose checkpoints it loads; trained there if absent)."""
import sys

import jax
import numpy as np

from cgen_jax.control import goals as gl
from cgen_jax.io import write_json
from cgen_jax.pipelines import husky, robustness
from cgen_jax.pipelines.common import Stages, provenance

ckpt, out = sys.argv[1], sys.argv[2]
cfg = robustness.get_config("quick", second_draw=7)
stages = Stages("latent_second", print)
prep = husky.prepare(cfg.husky, ckpt, seed=0, progress=False, log=print, stages=stages)
sc = robustness.scenarios(cfg, prep)
_, goals = gl.goal_grid(cfg.n_goals, prep.speed)
goals = np.asarray(goals)
sc2 = robustness.second_scenarios(cfg, prep, sc, husky.key_of(0, "draw2"))
fns = husky.search_fns(prep)
res = {"preset": "quick", "seed": 0, "provenance": provenance(), "n_scenarios": len(sc2["images"]),
       "n_goals": cfg.n_goals, "controllers": {}}
k2_latent = husky.key_of(0, "latent2")
for name in husky.CONTROLLERS:
    k2_latent, k_s, k_v = jax.random.split(k2_latent, 3)
    sw, v = robustness.sweep_and_verify(cfg, prep, fns, prep.controllers[name], sc2, goals, k_s,
                                        k_v, stages, f"{name}_draw2")
    res["controllers"][name] = robustness._latent_summary(sw, v)
    print(name, {k: round(x, 3) for k, x in res["controllers"][name].items()
                 if isinstance(x, float)}, flush=True)
res["timings_s"] = stages.timings_s
write_json(out, res)
