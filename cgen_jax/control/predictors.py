"""Learned predictors P: image -> regression target, trained with augmentation.

The arm's surrogate (image -> the classical controller's output, metres) and the Husky MPC
predictors (egocentric image -> the next five positions, [10] metres, robot frame) are both a
`cgen_jax.nets.Predictor` trained here by MSE regression; a Python loop over one jitted step.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax.training.train_state import TrainState
from tqdm.auto import tqdm

from cgen_jax import nets, train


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

    def __post_init__(self):
        if self.epochs < 0 or self.batch_size < 1 or self.lr <= 0:
            raise ValueError("epochs >= 0, batch_size >= 1 and lr > 0 are required")
        if self.lr_schedule not in ("constant", "cosine"):
            raise ValueError(f"lr_schedule must be 'constant' or 'cosine', got "
                             f"{self.lr_schedule!r}")


def learning_rate(cfg: PredictorConfig, n_train: int) -> float | optax.Schedule:
    """The Adam step size: ``cfg.lr``, or its cosine decay over ``cfg.epochs`` epochs of
    ``n_train`` samples (the last partial batch of an epoch is dropped)."""
    if cfg.lr_schedule == "constant":
        return cfg.lr
    steps = max(1, cfg.epochs * (n_train // min(cfg.batch_size, n_train)))
    return optax.cosine_decay_schedule(cfg.lr, steps, alpha=0.05)


def module(cfg: PredictorConfig) -> nets.Predictor:
    return nets.Predictor(cfg.arch, out_dim=cfg.out_dim, hidden=cfg.hidden)


def augment(key: jax.Array, x: jax.Array, cfg: PredictorConfig) -> jax.Array:
    """Label-preserving augmentation of a batch ``x [B, H, W, C]``: brightness, noise, shift."""
    k_b, k_n, k_s = jax.random.split(key, 3)
    b = x.shape[0]
    scale = 1.0 + jax.random.uniform(k_b, (b, 1, 1, 1), minval=-1, maxval=1) * cfg.brightness
    x = x * scale + cfg.noise_std * jax.random.normal(k_n, x.shape)
    if cfg.shift_px:
        shifts = jax.random.randint(k_s, (b, 2), -cfg.shift_px, cfg.shift_px + 1)
        x = jax.vmap(lambda im, s: jnp.roll(im, s, axis=(0, 1)))(x, shifts)
    return jnp.clip(x, 0.0, 1.0)


def make_step(cfg: PredictorConfig):
    """A jitted training step ``(state, x, y, key) -> (state, loss)`` (MSE, augmented)."""

    @jax.jit
    def step(state: TrainState, x, y, key):
        x = augment(key, x, cfg)

        def loss_fn(params):
            pred = state.apply_fn({"params": params}, x)
            return jnp.mean((pred - y / cfg.target_scale) ** 2)

        loss, grads = jax.value_and_grad(loss_fn)(state.params)
        return state.apply_gradients(grads=grads), loss

    return step


def make_predict_fn(cfg: PredictorConfig):
    """``(params, x [N, H, W, C]) -> [N, out_dim]`` in target units (chunked, jitted)."""
    predict = train.make_predict(module(cfg))
    return lambda params, x: predict(params, x) * cfg.target_scale


def apply_fn(cfg: PredictorConfig):
    """The pure function ``(params, x [..., H, W, C]) -> [..., out_dim]`` in target units, for
    use inside jit / vmap / grad (the closed loop, the counterfactual search)."""
    m = module(cfg)
    return lambda params, x: m.apply({"params": params}, x) * cfg.target_scale


def train_predictor(cfg: PredictorConfig, key: jax.Array, x: np.ndarray, y: np.ndarray, *,
                    x_val: np.ndarray | None = None, y_val: np.ndarray | None = None,
                    desc: str = "predictor", progress: bool = True
                    ) -> tuple[TrainState, list[dict]]:
    """Train a predictor on ``x [N, H, W, C]`` float32 in [0, 1], ``y [N, out_dim]``.

    Returns the final state and one history row per epoch (train loss, val MAE if given).
    """
    x, y = np.asarray(x, np.float32), np.asarray(y, np.float32).reshape(len(x), -1)
    if y.shape[1] != cfg.out_dim:
        raise ValueError(f"targets have {y.shape[1]} columns, the predictor outputs "
                         f"{cfg.out_dim}")
    if not np.all(np.isfinite(y)):
        raise ValueError("targets contain NaN or inf; drop those samples first")
    init_key, key = jax.random.split(key)
    state = train.create_state(module(cfg), init_key, jnp.asarray(x[:1]),
                               learning_rate(cfg, len(x)))
    step = make_step(cfg)
    predict = make_predict_fn(cfg)
    history = []
    for epoch in tqdm(range(cfg.epochs), desc=desc, disable=not progress):
        key, perm_key = jax.random.split(key)
        losses = []
        for idx in train.batch_indices(perm_key, len(x), cfg.batch_size):
            key, k = jax.random.split(key)
            state, loss = step(state, x[idx], y[idx], k)
            losses.append(loss)
        row = {"epoch": epoch + 1, "train_mse": float(np.mean(jax.device_get(losses)))}
        if x_val is not None:
            row["val_mae"] = float(np.abs(predict(state.params, x_val)
                                          - np.asarray(y_val).reshape(len(x_val), -1)).mean())
        history.append(row)
    return state, history
