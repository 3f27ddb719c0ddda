"""What lifts the quick preset's controller a off the tour-completion floor (issue 35's first
step): per variant of the quick preset (image size, demos, recovery views, width, epochs),
cones+barriers demos in MJX, controller a trained on them (``husky.train_controller``, the
pipeline's split), then ``robustness.ground_truth`` on fresh cones+barriers layouts (its own
key, the same layouts for every variant of one image size).
python probe.py OUT_JSON [N_LAYOUTS]"""
import dataclasses
import sys
import time

import jax
import numpy as np

from cgen_jax import nets
from cgen_jax.control import predictors as pr
from cgen_jax.io import write_json
from cgen_jax.pipelines import husky, robustness
from cgen_jax.pipelines.common import provenance
from cgen_jax.sim import datasets as ds
from cgen_jax.sim import husky as hk

out = sys.argv[1]
n_layouts = int(sys.argv[2]) if len(sys.argv) > 2 else 64
base = husky.get_config("quick")
VARIANTS = {  # name: (image size, demos, recovery views, width, epochs)
    "quick": (32, 32, 1, 16, 10),
    "quick_96_demos": (32, 96, 1, 16, 10),
    "48px": (48, 32, 1, 16, 10),
    "64px": (64, 32, 1, 16, 10),
}
if len(sys.argv) > 3:
    VARIANTS = {k: VARIANTS[k] for k in sys.argv[3:]}
res = {"provenance": provenance(), "n_layouts": n_layouts, "regime": "cones+barriers",
       "variants": {}}
for name, (size, demos, views, width, epochs) in VARIANTS.items():
    t0 = time.perf_counter()
    ctrl = dataclasses.replace(base.controller, arch=nets.rgb_arch(size, width, 64),
                               epochs=epochs)
    cfg = dataclasses.replace(base, scene=dataclasses.replace(base.scene, image_size=size),
                              controller=ctrl, demos=demos, recovery_views=views,
                              vae_arch=nets.rgb_arch(size, 8, 32), critic_arch=nets.rgb_arch(size, 8))
    scene = hk.HuskyScene(cfg.scene)
    k_data, k_split, k_ctrl = jax.random.split(jax.random.key(0), 3)
    data, _ = ds.husky_demos(scene, k_data, "cones+barriers", demos, batch_size=cfg.demo_batch,
                             record_every=cfg.record_every, progress=False)
    t_data = time.perf_counter() - t0
    ids = np.unique(data["demo"])
    n_val = max(1, int(round(len(ids) * cfg.val_fraction)))
    held = np.isin(data["demo"], ids[np.asarray(jax.random.permutation(k_split, len(ids)))[:n_val]])
    params, rep = husky.train_controller(cfg, scene, k_ctrl, data, ~held, held, "a", False)
    t_train = time.perf_counter() - t0 - t_data
    gt = robustness.ground_truth(scene, pr.apply_fn(cfg.controller), {"a": params},
                                 husky.key_of(0, "truth"), n_layouts, regimes=("cones+barriers",))
    row = gt["regimes"]["cones+barriers"]["controllers"]["a"]
    res["variants"][name] = {
        "image_size": size, "demos": demos, "recovery_views": views, "width": width,
        "epochs": epochs, "n_train": rep["n_train"], "val_mae": rep["history"][-1]["val_mae"],
        "completion_rate": row["completion_rate"], "completion_ci": row["completion_ci"],
        "mean_progress": row["mean_progress"], "tours_with_collision": row["tours_with_collision"],
        "data_s": t_data, "train_s": t_train, "tours_s": time.perf_counter() - t0 - t_data - t_train}
    print(name, {k: (round(v, 3) if isinstance(v, float) else v)
                 for k, v in res["variants"][name].items()}, flush=True)
    write_json(out, res)
