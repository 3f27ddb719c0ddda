"""IM1 / IM2 of a finished classification run re-scored with autoencoders fitted for equal steps.

    python docs/results/im_equal_steps/rescore_im.py RUN_DIR [RUN_DIR ...]

Each RUN_DIR holds ``results.json`` and ``counterfactuals.npz`` of a run made before the IM
autoencoders took equal steps (until 2026-12-17 each took ``im_ae_epochs`` epochs of its own
images, so AE_target of the 241 glasses faces took 6 steps where AE_all took 124). The three
are trained again as a run now trains them (``classification.train_im_autoencoders``, the
run's seed and keys, the same steps for all), and the saved counterfactuals are scored.
Prints the old and new means and medians; writes $IM_OUT/<run>.json (default /tmp/im_equal).
"""
import dataclasses, json, os, sys

import numpy as np

from cgen_jax import metrics, nets
from cgen_jax.pipelines import classification as c


def config(raw: dict) -> c.Config:
    def arch(d):
        return None if d is None else nets.ConvArch(
            **{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})

    raw = {**raw, **{k: arch(raw[k]) for k in ("arch", "oracle_arch", "clf_arch")}}
    fields = {f.name for f in dataclasses.fields(c.Config)}
    return c.Config(**{k: tuple(v) if isinstance(v, list) else v for k, v in raw.items()
                       if k in fields})


out_dir = os.environ.get("IM_OUT", "/tmp/im_equal")
os.makedirs(out_dir, exist_ok=True)
for src in sys.argv[1:]:
    saved = json.load(open(os.path.join(src, "results.json")))
    cfg = dataclasses.replace(config(saved["config"]), im_ae_steps=None)
    task = c.load_task(cfg, None, seed=saved["seed"], progress=False)
    if cfg.max_train is not None:
        task = task._replace(train_x=task.train_x[: cfg.max_train],
                             train_y=task.train_y[: cfg.max_train])
    keys = c.run_keys(saved["seed"])
    _, aes, _, steps = c.train_im_autoencoders(task, cfg, keys, False)
    arr = np.load(os.path.join(src, "counterfactuals.npz"))
    x_cf = arr["counterfactuals"]
    rec = {k: np.asarray(aes[k](x_cf)) for k in ("target", "original", "all")}
    im1 = metrics.im1_per_image(x_cf, rec["target"], rec["original"])
    im2 = metrics.im2_per_image(x_cf, rec["target"], rec["all"])
    new = {"im1": float(im1.mean()), "im1_median": float(np.median(im1)),
           "im2": float(im2.mean()), "im2_median": float(np.median(im2))}
    old = {k: saved[k] for k in new}
    n_img = {k: int(np.sum(task.train_y == getattr(task, k))) for k in ("target", "original")}
    row = {"run": src, "seed": saved["seed"], "steps_each": steps, "class_images": n_img,
           "n_train": int(len(task.train_x)), "old": old, "equal_steps": new}
    print(json.dumps(row), flush=True)
    with open(os.path.join(out_dir, os.path.basename(os.path.normpath(src)) + ".json"), "w") as f:
        json.dump(row, f, indent=1)
