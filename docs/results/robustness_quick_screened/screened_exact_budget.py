"""The screened baseline alone at exactly the gradient search's passes (49 draws), the pipeline's keys, first draw; at aeea4b1: python docs/results/robustness_quick_screened/screened_exact_budget.py OUT.json"""
import time, numpy as np, jax, jax.numpy as jnp
from cgen_jax.pipelines import robustness, husky, husky_scene
from cgen_jax.control import goals as gl
from cgen_jax.sim import husky_space as hs
from cgen_jax import verify_husky as vh
from cgen_jax.pipelines.common import Stages
cfg = robustness.get_config("quick")
prep = husky.prepare(cfg.husky, "/work/main/runs/robustness_quick", seed=0, progress=False, log=lambda *a: None, stages=Stages("p", lambda *a: None))
sc = robustness.scenarios(cfg, prep)
thetas, goals = gl.goal_grid(cfg.n_goals, prep.speed)
goals = np.asarray(goals); n_s, n_g = len(sc["images"]), cfg.n_goals
layouts = jax.tree.map(lambda a: np.repeat(a, n_g, 0), sc["layout"])
poses = np.repeat(sc["pose"], n_g, 0).astype(np.float32)
G = np.tile(goals, (n_s, 1, 1)).astype(np.float32)
TH = np.tile(np.asarray(thetas), n_s)
scene = prep.scene
import sys, json, dataclasses
from cgen_jax.pipelines.common import provenance
from cgen_jax.io import write_json
cfg2 = dataclasses.replace(cfg.husky.scene_search, modes=("pose",), screened_budgets=(1.0,))
space = husky_scene.scene_space(scene, cfg2.space_for("pose"))
xs = hs.instances(space, jax.tree.map(jnp.asarray, layouts), poses)
k_scene = husky.key_of(0, "scene")
out = {"provenance": provenance(), "n_pairs": len(poses), "controllers": {}}
for name in husky.CONTROLLERS:
    k_scene, k_sc = jax.random.split(k_scene)
    key = jax.random.split(k_sc, 1)[0]
    k_search, k_drive, k_rand = jax.random.split(key, 3)
    k_screen = jax.random.fold_in(key, 3)
    k_screen, k_sdrive = jax.random.split(k_screen)
    d = husky_scene._draws(cfg2, cfg2.screened_budgets, cfg2.screen_views)[1.0]
    t = time.time()
    err, z = husky_scene.screened_search(space, prep.predict, prep.controllers[name], xs, G,
                                         jax.random.split(k_screen, 1)[0], d, cfg2.restarts)
    ts = time.time() - t
    r = husky_scene._project_and_drive(space, scene, prep.predict, prep.controllers[name], xs, z,
            layouts, poses, G, cfg.husky.verify, jax.random.split(k_sdrive, 1)[0],
            err.reshape(-1), cfg2.restarts)
    r.pop("rows"); r.update(draws=d, evaluations_per_pair=d * cfg2.screen_views)
    o = husky_scene._outcome(r)
    o.update(draws=d, evaluations_per_pair=d * cfg2.screen_views, screen_s=round(ts, 1))
    out["controllers"][name] = o
    print(name, d, o["verified_rate"], o["verified_ci"], o["halved_rate"], o["new_collision_rate"], ts, flush=True)
write_json(sys.argv[1], out)
