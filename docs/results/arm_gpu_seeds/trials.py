"""Why the arm's GPU preset adds no cube (0.000 on seeds 0 and 1, H100): G variants on one
seed's scenes and surrogate (both made once, the surrogate cached), each through
``regression.run``. Exploratory: python docs/results/arm_gpu_seeds/trials.py OUT [names...]."""

import dataclasses
import json
import sys
import time

import jax
import numpy as np

from cgen_jax import nets
from cgen_jax.pipelines import regression
from cgen_jax.sim import arm as am

base = regression.get_config("gpu")
VARIANTS = {
    "gpu": {},
    "presence0": {"presence_logit0": 0.0},
    "presence1": {"presence_logit0": 1.0},
    "g_quick_arch": {"arch": nets.rgb64_arch(8, 64)},
    "batch64": {"batch_size": 64},
    "beta0": {"beta": 0.0, "alpha": 0.9},  # no critic term (α + β + γ kept at 1)
    "presence1_beta0": {"presence_logit0": 1.0, "beta": 0.0, "alpha": 0.9},
}

make, memo = regression.make_scenes, {}


def make_once(key, n, scene, progress=True):  # the same seed's scenes for every variant
    k = (np.asarray(jax.random.key_data(key)).tobytes(), n)
    if k not in memo:
        memo[k] = make(key, n, scene, progress)
    return memo[k]


regression.make_scenes = make_once


def run(out, name):
    v = dict(VARIANTS[name])
    p0 = v.pop("presence_logit0", -2.0)
    cfg = dataclasses.replace(base, **v)
    real = regression._generator
    regression._generator = lambda cfg_, arm_cfg=None: (am.CubeInsertionGenerator(
        cfg_.arch, arm_cfg or am.ArmConfig(), cfg_.n_slots, presence_logit0=p0), None)
    try:
        t0 = time.perf_counter()
        r = regression.run(cfg, f"{out}/{name}", seed=0, progress=False)
    finally:
        regression._generator = real
    keep = {k: r[k] for k in ("mjx_success_rate", "classical_success_rate",
                              "surrogate_success_rate", "realisable_rate")}
    keep["objects_added"] = r["objects_added"]["mean"]
    keep["l_p"] = [round(h["l_p"], 3) for h in r["cgen_history"]]
    keep["l_g"] = [round(h["l_g"], 5) for h in r["cgen_history"]]
    keep["l_c"] = [round(h["l_c"], 3) for h in r["cgen_history"]]
    keep["c_acc"] = [round(h["c_acc"], 3) for h in r["cgen_history"]]
    keep["s"] = round(time.perf_counter() - t0, 1)
    print(name, json.dumps(keep), flush=True)
    return keep


if __name__ == "__main__":
    out, names = sys.argv[1], sys.argv[2:] or list(VARIANTS)
    rows = {}
    for n in names:
        rows[n] = run(out, n)
        with open(f"{out}/trials.json", "w") as f:
            json.dump({"seed": 0, "preset": "gpu", "variants": VARIANTS.__repr__(),
                       "rows": rows}, f, indent=1)
