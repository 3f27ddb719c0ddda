"""The second draw (7 scenarios a group the first draw did not take, 19 goals), pose mode, at the
CPU default: robustness.run's second-draw block with the P-scored random baseline off and the
screened one on (random_budgets=(), screened_budgets=(1.0,))."""
import sys, json, dataclasses, time; pass
import numpy as np, jax
from cgen_jax.pipelines import robustness, husky, husky_scene
from cgen_jax.pipelines.common import Stages, provenance
from cgen_jax.control import goals as gl
from cgen_jax.io import write_json
out = sys.argv[1]
cfg = robustness.get_config("quick", second_draw=7)
h = cfg.husky
cfg = dataclasses.replace(cfg, husky=dataclasses.replace(h, scene_search=dataclasses.replace(
    h.scene_search, modes=("pose",), random_budgets=(), screened_budgets=(1.0,))))
stages = Stages("draw2", print)
prep = husky.prepare(cfg.husky, "/work/main/runs/robustness_quick", seed=0, progress=False, log=print, stages=stages)
sc = robustness.scenarios(cfg, prep)
thetas, goals = gl.goal_grid(cfg.n_goals, prep.speed); goals = np.asarray(goals)
sc2 = robustness.second_scenarios(cfg, prep, sc, husky.key_of(0, "draw2"))
n2 = len(sc2["images"])
res = {"preset": "quick", "seed": 0, "provenance": provenance(), "n_scenarios": n2,
       "n_goals": cfg.n_goals, "scenario_groups": sc2["group"].tolist(),
       "rule": "random held-out frames the first draw did not take",
       "scene_search": dataclasses.asdict(cfg.husky.scene_search), "controllers": {}}
k2 = husky.key_of(0, "scene2")
for name in husky.CONTROLLERS:
    k2, k_n = jax.random.split(k2)
    decks = robustness.scene_sweep(cfg, prep, prep.controllers[name], sc2, goals, thetas, k_n, stages, f"{name}_draw2")
    th2 = np.tile(np.asarray(thetas), n2)
    res["controllers"][name] = {m: husky_scene.summarise(r, th2) for m, r in decks.items()}
    r = res["controllers"][name]["pose"]
    print(f"[draw2] {name}: verified {r['verified_rate']:.3f} {r['verified_ci']}, screened {r['screened']['1x']['verified_rate']:.3f}", flush=True)
res["timings_s"] = stages.timings_s
write_json(f"{out}/results.json", res)
