"""The gradient search, the screened baseline (1x and 2x the search's passes) and the search
pooled with the screened 1x (2x the passes and rollouts, beside the screened 2x),
pose mode, at the CPU default, on both draws (the robustness job's 10 x 19 pairs and the
held-out second draw of 21 x 19), with robustness.run's keys:
python run.py CKPT_DIR OUT_DIR [MODE [DRAW ...]]  (MODE pose (default) or environment; DRAW
first and / or second, both by default; CKPT_DIR: a finished `experiments/robustness.py` run's
--out, whose controllers it loads; an empty or new folder: trained there first). The preset is
``PRESET`` from the environment, quick by default (gpu: the GPU preset's draws and search);
``SCREENED`` the screened budgets, "1,2" by default ("1": the CPU default's alone)."""
import dataclasses
import os
import sys

import jax
import numpy as np

from cgen_jax.control import goals as gl
from cgen_jax.io import write_json
from cgen_jax.pipelines import husky, husky_scene, robustness
from cgen_jax.pipelines.common import Stages, provenance

ckpt, out = sys.argv[1], sys.argv[2]
mode = sys.argv[3] if len(sys.argv) > 3 else "pose"
which = sys.argv[4:] or ["first", "second"]
preset = os.environ.get("PRESET", "quick")
cfg = robustness.get_config(preset, second_draw=7)
h = cfg.husky
cfg = dataclasses.replace(cfg, husky=dataclasses.replace(h, scene_search=dataclasses.replace(
    h.scene_search, modes=(mode,), random_budgets=(),
    screened_budgets=tuple(float(b) for b in os.environ.get("SCREENED", "1,2").split(",")))))
stages = Stages("pooled", print)
prep = husky.prepare(cfg.husky, ckpt, seed=0, progress=False, log=print, stages=stages)
sc = robustness.scenarios(cfg, prep)
thetas, goals = gl.goal_grid(cfg.n_goals, prep.speed)
goals = np.asarray(goals)
draws = {"first": (sc, husky.key_of(0, "scene")),
         "second": (robustness.second_scenarios(cfg, prep, sc, husky.key_of(0, "draw2")),
                    husky.key_of(0, "scene2"))}
res = {"preset": preset, "seed": 0, "mode": mode, "provenance": provenance(),
       "scene_search": dataclasses.asdict(cfg.husky.scene_search), "draws": {}}
for draw, (s, key) in ((d, draws[d]) for d in which):
    n_s = len(s["images"])
    res["draws"][draw] = {"n_scenarios": n_s, "n_goals": cfg.n_goals,
                          "scenario_groups": s["group"].tolist(), "controllers": {}}
    for name in husky.CONTROLLERS:
        key, k_n = jax.random.split(key)
        decks = robustness.scene_sweep(cfg, prep, prep.controllers[name], s, goals, thetas,
                                       k_n, stages, f"{name}_{draw}")
        r = husky_scene.summarise(decks[mode], np.tile(np.asarray(thetas), n_s))
        res["draws"][draw]["controllers"][name] = r
        print(f"[pooled] {mode} {draw} {name}: gradient {r['verified_rate']:.3f}, screened "
              + ", ".join(f"{b} {x['verified_rate']:.3f}" for b, x in r["screened"].items())
              + f", pooled {r['pooled']['verified_rate']:.3f} {r['pooled']['verified_ci']}",
              flush=True)
        write_json(f"{out}/results.json", {**res, "timings_s": stages.timings_s})
