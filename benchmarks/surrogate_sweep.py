"""Arm surrogate sweep: which net, scene count and schedule clear 95 % success accuracy.

    python benchmarks/surrogate_sweep.py [N_TRAIN_MAX N_VAL [NAME,NAME,...]]

Draws N_TRAIN_MAX + N_VAL balanced arm scenes (no MJX follow: the labels are the hop rule's),
trains each named config on the first n_train of them and scores the last N_VAL: success
accuracy (output below delta / 2 <=> target reached), MAE, and accuracy by decision margin.
Data stay on the device as uint8 and batches are gathered there; each config is trained by the
library's `predictors.train_predictor` (the one `train.fit` loop) with this file's net. One
JSON line per config is
appended to $OUT/surrogate_sweep.jsonl (default benchmarks/results/). The README's sweep table
is benchmarks/results/surrogate_sweep_gpu.jsonl, run on an NVIDIA H100 with 40000 8000.
"""
import argparse
import json
import os
import time
from pathlib import Path

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from cgen_jax import nets
from cgen_jax.control import predictors as pr
from cgen_jax.io import atomic_write
from cgen_jax.scenes import datasets as ds
from cgen_jax.scenes.arm import sim as am

_p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
_p.add_argument("n_train_max", nargs="?", type=int, default=40000,
                help="scenes drawn for training (default 40000)")
_p.add_argument("n_val", nargs="?", type=int, default=8000, help="held-out scenes (8000)")
_p.add_argument("names", nargs="?", default=None,
                help="comma-separated config names (default: all)")
ARGS = _p.parse_args()
OUT = os.environ.get("OUT", "benchmarks/results")
N_TRAIN_MAX, N_VAL = ARGS.n_train_max, ARGS.n_val
scene = am.ArmScene()
t = time.time()
arr, _ = ds.arm_scenes(scene, jax.random.key(1), N_TRAIN_MAX + N_VAL, simulate=False,
                       progress=False, batch_size=2048)
print("scenes drawn in", round(time.time() - t, 1), "s on", jax.devices()[0].device_kind,
      flush=True)
lay = ds.stored_layouts(am.Layout, arr)
delta = scene.cfg.delta_m
marg = np.asarray(am.batch_hop_chain(lay, delta)["margin"])[N_TRAIN_MAX:]
X = jnp.asarray(arr["images"], jnp.uint8)
Y = np.asarray(arr["outcome"], np.float32)[:, None]
xv, yv = arr["images"][N_TRAIN_MAX:], np.asarray(arr["outcome"])[N_TRAIN_MAX:]


class Net(nn.Module):
    """`nets.Predictor` with free conv stacks and optional x / y coordinate input channels."""

    features: tuple
    strides: tuple
    coords: bool
    hidden: tuple

    @nn.compact
    def __call__(self, x):
        if self.coords:
            h, w = x.shape[-3:-1]
            gy, gx = jnp.meshgrid(jnp.linspace(-1, 1, h), jnp.linspace(-1, 1, w), indexing="ij")
            g = jnp.broadcast_to(jnp.stack([gy, gx], -1), x.shape[:-1] + (2,))
            x = jnp.concatenate([x, g], -1)
        for f, s in zip(self.features, self.strides):
            x = nets.act(nn.Conv(f, (3, 3), strides=(s, s), padding="SAME")(x))
        x = x.reshape(x.shape[:-3] + (-1,))
        for n in self.hidden:
            x = nets.act(nn.Dense(n)(x))
        return nn.Dense(1)(x)


def run(name, n_train, epochs, features, strides, coords=False, hidden=(128,), bs=64, lr=1e-3,
        loss="mse", sched="const", shift=2):
    if n_train > N_TRAIN_MAX:  # a gather past the end would silently read the held-out scenes
        raise ValueError(f"{name}: n_train {n_train} > N_TRAIN_MAX {N_TRAIN_MAX}; draw more")
    net = Net(features, strides, coords, hidden)
    # Augmentation, step size and loss as the library's predictors have them (the net is this one).
    cfg = pr.PredictorConfig(nets.rgb64_arch(), out_dim=1, hidden=hidden, epochs=epochs,
                             batch_size=bs, lr=lr, shift_px=shift, target_scale=0.3, loss=loss,
                             lr_schedule="cosine" if sched == "cos" else "constant")
    t = time.time()
    state, _ = pr.train_predictor(cfg, jax.random.key(0), X[:n_train], Y[:n_train], net=net,
                                  progress=False)
    pred = pr.make_predict_fn(cfg, net)(state.params, xv)[:, 0]
    ok = (pred < 0.15) == (yv == 0)
    r = {"name": name, "device": jax.devices()[0].device_kind, "n_train": n_train,
         "n_val": N_VAL, "epochs": epochs, "time_s": round(time.time() - t, 1),
         "acc": float(ok.mean()), "mae": float(np.abs(pred - yv).mean()),
         "acc_margin<5mm": float(ok[marg < .005].mean()),
         "acc_margin5-10mm": float(ok[(marg >= .005) & (marg < .01)].mean()),
         "acc_margin>=10mm": float(ok[marg >= .01].mean()), "frac<5mm": float((marg < .005).mean())}
    print(json.dumps(r), flush=True)
    path = Path(OUT) / "surrogate_sweep.jsonl"  # one line more, the file replaced atomically
    old = path.read_text() if path.is_file() else ""
    with atomic_write(path, "w") as f:
        f.write(old + json.dumps(r) + "\n")


B, S = (16, 32, 64, 128), (2, 2, 2, 2)
configs = {
  "base_5k_e20": dict(n_train=5000, epochs=20, features=B, strides=S),
  "coords_5k_e20": dict(n_train=5000, epochs=20, features=B, strides=S, coords=True),
  "s1_5k_e20": dict(n_train=5000, epochs=20, features=(16,) + B, strides=(1,) + S),
  "huber_5k_e20": dict(n_train=5000, epochs=20, features=B, strides=S, loss="huber"),
  "base_20k_e20": dict(n_train=20000, epochs=20, features=B, strides=S),
  "coords_20k_e20": dict(n_train=20000, epochs=20, features=B, strides=S, coords=True),
  "s1_20k_e20": dict(n_train=20000, epochs=20, features=(16,) + B, strides=(1,) + S),
  "w32_20k_e20": dict(n_train=20000, epochs=20, features=tuple(2 * f for f in B), strides=S),
  "huber_20k_e20": dict(n_train=20000, epochs=20, features=B, strides=S, loss="huber"),
  "base_40k_e20": dict(n_train=40000, epochs=20, features=B, strides=S),
  "base_20k_e40cos": dict(n_train=20000, epochs=40, features=B, strides=S, sched="cos"),
  "coords_s1_w32_40k_e30cos": dict(n_train=40000, epochs=30, features=(32, 32, 64, 128, 256),
                                   strides=(1,) + S, coords=True, sched="cos"),
}
only = ARGS.names.split(",") if ARGS.names else list(configs)
for name in only:
    run(name, **configs[name])
