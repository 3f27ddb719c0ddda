"""Search trials on the cached quick run: python trial.py NAME key=val ..."""
import sys, json, dataclasses, time
import numpy as np, jax
from cgen_jax.pipelines import husky
from cgen_jax import search, verify_husky as vh
from cgen_jax.control import goals as gl
name = sys.argv[1]
kw = {}
for a in sys.argv[2:]:
    k, v = a.split("=")
    kw[k] = v if k in ("kind_g", "kind_c", "form", "init") else (int(v) if k == "steps" else float(v))
cfg = husky.get_config("quick")
from cgen_jax.sim import husky as hk
if kw.pop("obst", 0):
    kw["edit_colours"] = tuple(tuple(float(a) - float(b) for a, b in zip(c, hk.WALKWAY)) for c in (hk.CONE, hk.BARRIER))
cfg = dataclasses.replace(cfg, search=dataclasses.replace(cfg.search, **kw))
prep = husky.prepare(cfg, "/tmp/h12/quick", seed=0, progress=False, log=lambda m: 0, controllers=("a",))
sc = husky.scenarios(cfg, prep)
thetas, grid = gl.goal_grid(cfg.n_goals, prep.speed)
idx, goals = search.pairs(len(sc["images"]), grid); goals = np.asarray(goals)
th = np.tile(np.asarray(thetas), len(sc["images"]))
t = time.time()
res, tc = husky.run_searches(cfg, prep, "a", sc["images"][idx], goals, jax.random.key(1))
v = vh.verify_husky(prep.scene, prep.predict, prep.controllers["a"], res["x_cf"], jax.tree.map(lambda a: a[idx], sc["layout"]), sc["pose"][idx], goals, cfg.verify)
row = husky.summarise(res, v, goals, th)
out = {k: row[k] for k in ("goal_error_before", "goal_error_after", "l_g", "l_c", "l_p", "verified_improvement_rate", "unrealisable_rate", "unrealisable_reasons", "modifications", "closed_loop_error_before", "closed_loop_error_after", "converged_rate")}
out["per_goal"] = [(g["theta_deg"], round(g["verified_improvement_rate"], 2), g["goal_error_after"]) for g in row["per_goal"]]
print(name, kw, json.dumps(out))
np.savez(f"/tmp/h12/trial_{name}.npz", x=sc["images"][idx], cf=res["x_cf"], improved=v["improved"], real=v["realisable"], th=th)
