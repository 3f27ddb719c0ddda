"""Learned predictors P: image -> regression target, trained with augmentation.

The arm's surrogate (image -> the classical controller's output, metres) and the Husky MPC
predictors (egocentric image -> the next five positions, [10] metres, robot frame) are both a
`cgen_jax.nets.Predictor` trained here by MSE regression with ``train.fit``.
"""

from __future__ import annotations

import dataclasses
import functools

import chex
import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax.training.train_state import TrainState

from cgen_jax import nets, train
from cgen_jax.data.common import as_float


@dataclasses.dataclass(frozen=True)
class PredictorConfig:
    """A predictor's network and training."""

    arch: nets.ConvArch
    out_dim: int
    hidden: tuple[int, ...] = (128,)
    epochs: int = 10
    batch_size: int = 64
    lr: float = 1e-3
    # "constant", or "cosine": decay from lr to 5 % of it over all the training steps.
    lr_schedule: str = "constant"
    noise_std: float = 0.02  # augmentation: Gaussian pixel noise
    brightness: float = 0.1  # augmentation: x * (1 + U(-b, b))
    shift_px: int = 0  # augmentation: random translation by up to this many pixels (wrapped)
    target_scale: float = 1.0  # targets are divided by this for training (unit variance-ish)
    loss: str = "mse"  # "mse", or "huber" (delta 0.1 in scaled units)

    def __post_init__(self):
        if self.epochs < 0 or self.batch_size < 1 or self.lr <= 0:
            raise ValueError("epochs >= 0, batch_size >= 1 and lr > 0 are required")
        if self.lr_schedule not in ("constant", "cosine"):
            raise ValueError(f"lr_schedule must be 'constant' or 'cosine', got "
                             f"{self.lr_schedule!r}")
        if self.loss not in ("mse", "huber"):
            raise ValueError(f"loss must be 'mse' or 'huber', got {self.loss!r}")


@functools.lru_cache(maxsize=64)
def learning_rate(cfg: PredictorConfig, n_train: int) -> float | optax.Schedule:
    """The Adam step size: ``cfg.lr``, or its cosine decay over ``cfg.epochs`` epochs of
    ``n_train`` samples (the last partial batch of an epoch is dropped). Cached, so equal
    arguments give the same schedule object (and so one optimiser, one compilation)."""
    if cfg.lr_schedule == "constant":
        return cfg.lr
    steps = max(1, cfg.epochs * train.batches_per_epoch(n_train, cfg.batch_size))
    return optax.cosine_decay_schedule(cfg.lr, steps, alpha=0.05)


def module(cfg: PredictorConfig) -> nets.Predictor:
    return nets.Predictor(cfg.arch, out_dim=cfg.out_dim, hidden=cfg.hidden)


def augment(key: jax.Array, x: jax.Array, cfg: PredictorConfig) -> jax.Array:
    """Label-preserving augmentation of a batch ``x [B, H, W, C]``: brightness, noise, shift
    (``train.augment_images`` with the config's ranges)."""
    return train.augment_images(key, x, brightness=cfg.brightness, noise_std=cfg.noise_std,
                                shift_px=cfg.shift_px)


def _regression_loss(err: jax.Array, kind: str) -> jax.Array:
    if kind == "huber":
        return jnp.mean(optax.huber_loss(err, delta=0.1))
    return jnp.mean(err ** 2)


@functools.partial(jax.jit, static_argnums=0)
def _step(cfg: PredictorConfig, state: TrainState, batch, key):
    x = augment(key, as_float(batch["x"]), cfg)

    def loss_fn(params):
        pred = state.apply_fn({"params": params}, x)
        return _regression_loss(pred - batch["y"] / cfg.target_scale, cfg.loss)

    loss, grads = jax.value_and_grad(loss_fn)(state.params)
    return state.apply_gradients(grads=grads), {"train_loss": loss}


def make_step(cfg: PredictorConfig):
    """The jitted training step ``(state, batch {"x", "y"}, key) -> (state, {"train_loss"})``
    (augmented; MSE or Huber on targets divided by ``target_scale``). Equal configs share one
    compilation."""
    return functools.partial(_step, cfg)


def apply_fn(cfg: PredictorConfig, net: nn.Module | None = None) -> nets.ModuleApply:
    """The pure function ``(params, x [..., H, W, C]) -> [..., out_dim]`` in target units, for
    use inside jit / vmap / grad (the closed loop, the counterfactual search). Hashable: equal
    configs give equal functions, so jitted callers compile once."""
    return nets.apply_fn(net or module(cfg), scale=cfg.target_scale)


def make_predict_fn(cfg: PredictorConfig, net: nn.Module | None = None):
    """``(params, x [N, H, W, C]) -> [N, out_dim]`` NumPy, in target units (chunked, jitted
    once per architecture; uint8 images accepted)."""
    predict = train.make_predict(net or module(cfg))
    return lambda params, x: predict(params, x) * cfg.target_scale


def train_predictor(cfg: PredictorConfig, key: jax.Array, x, y, *, x_val=None, y_val=None,
                    net: nn.Module | None = None, desc: str = "predictor",
                    progress: bool = True) -> tuple[TrainState, list[dict]]:
    """Train a predictor on ``x [N, H, W, C]`` (uint8, or float32 in [0, 1]; NumPy or already
    on the device) and targets ``y [N, out_dim]``, with ``train.fit``.

    Args:
      net: a Flax module to train instead of ``module(cfg)`` (same input and output).

    Returns the final state and one history row per epoch (``train_loss``, and ``val_mae`` in
    target units when validation data are given).
    """
    chex.assert_shape(x, (None, *cfg.arch.image_shape))
    y = np.asarray(y, np.float32).reshape(len(x), -1)
    if y.shape[1] != cfg.out_dim:
        raise ValueError(f"targets have {y.shape[1]} columns, the predictor outputs "
                         f"{cfg.out_dim}")
    if not np.all(np.isfinite(y)):
        raise ValueError("targets contain NaN or inf; drop those samples first")
    net = net or module(cfg)
    init_key, key = jax.random.split(key)
    state = train.create_state(net, init_key, x[:1], learning_rate(cfg, len(x)))
    on_epoch = None
    if x_val is not None:
        predict = make_predict_fn(cfg, net)
        y_val = np.asarray(y_val, np.float32).reshape(len(x_val), -1)
        on_epoch = lambda _, st: {  # noqa: E731
            "val_mae": float(np.abs(predict(st.params, x_val) - y_val).mean())}
    return train.fit(make_step(cfg), state, {"x": x, "y": y}, key, epochs=cfg.epochs,
                     batch_size=cfg.batch_size, step_key=True, on_epoch=on_epoch, desc=desc,
                     progress=progress, leave=True)
