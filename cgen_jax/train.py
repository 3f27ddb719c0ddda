"""Train states and the one training loop, ``fit``, that every trainer of the package runs.

Training is a Python loop over one jitted step (progress bars and logging stay in Python):
``fit(step, state, data, key, ...)`` shuffles, batches and calls ``step``, keeps the step's
metrics on the device and fetches their epoch means once per epoch (no host sync per step).
The autoencoder, VAE and classifier trainers below, the predictors (``control.predictors``) and
both phases of the cGen alternation (``cgen``) are all ``fit`` with their own step.

A frozen network is never inside an optimiser: its params are a plain argument of the other
network's step, so freezing is structural (``cgen.make_cgen_steps``).
"""

from __future__ import annotations

import contextlib
import contextvars
import dataclasses
import functools
import os
from pathlib import Path
from typing import Callable, Iterator, Mapping

import chex
import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax.training.train_state import TrainState
from tqdm.auto import tqdm

from cgen_jax import checkpoint, losses
from cgen_jax.data.common import as_float
from cgen_jax.io import to_jsonable

# A step: (state, batch) -> (state, metrics) or, with a key, (state, batch, key) -> same.
Step = Callable[..., tuple[TrainState, Mapping[str, jax.Array]]]


@dataclasses.dataclass(frozen=True)
class VariablesApply:
    """``module.apply(variables, *args, method=method)`` as a ``TrainState.apply_fn`` that is
    equal (and hashes equal) for equal modules: the apply function is a static part of the
    state, so a bound ``module.apply`` (compared by identity) would recompile every jitted step
    for every new state."""

    module: nn.Module
    method: str | None = None

    def __call__(self, variables, *args):
        return self.module.apply(variables, *args, method=self.method)


@functools.lru_cache(maxsize=None)
def adam(lr: float | optax.Schedule) -> optax.GradientTransformation:
    """``optax.adam(lr)``, one object per step size: a ``TrainState``'s optimiser is a static
    part of it, compared by identity, so a fresh ``optax.adam`` for every new state would
    recompile every jitted step that takes the state."""
    return optax.adam(lr)


def new_state(apply_fn: Callable | None, params, lr: float | optax.Schedule | None = None, *,
              tx: optax.GradientTransformation | None = None) -> TrainState:
    """``TrainState`` with Adam(lr) (``lr`` a float or an optax schedule of the step), or with
    the optimiser ``tx``. The step counter starts as an int32 array, not a Python int, so the
    first and later calls of a jitted step share one compilation."""
    if (lr is None) == (tx is None):
        raise ValueError("new_state: pass a learning rate lr or an optimiser tx, not both")
    state = TrainState.create(apply_fn=apply_fn, params=params, tx=tx or adam(lr))
    return state.replace(step=jnp.zeros((), jnp.int32))


def create_state(module: nn.Module, key: jax.Array, sample: jax.Array,
                 lr: float | optax.Schedule, *init_args) -> TrainState:
    """Initialise ``module`` on one example and wrap it with Adam(lr) in a ``TrainState``."""
    params = module.init(key, as_float(sample), *init_args)["params"]
    return new_state(VariablesApply(module), params, lr)


def init_output_bias(params, x: np.ndarray):
    """Start the decoder's sigmoid output at the per-channel data mean.

    Sets ``params["decoder"]["out"]["bias"] = logit(mean_c x)`` (and a mask channel beyond the
    image's, if any, to logit(0.02)). Started at sigmoid(0) = 0.5
    instead, MSE training of a sigmoid output on mostly-dark images (MNIST) first drives every
    output towards 0 and can saturate there for good; this data-dependent init avoids that.
    """
    x = np.asarray(x)
    scale = 255.0 if x.dtype == np.uint8 else 1.0
    mean = np.clip(x.reshape(-1, x.shape[-1]).mean(0, dtype=np.float64) / scale, 0.01, 0.99)
    bias = np.log(mean / (1.0 - mean)).astype(np.float32)
    extra = params["decoder"]["out"]["bias"].shape[-1] - bias.shape[-1]
    if extra:  # a mask channel (``nets.MaskedResidualGenerator``): start it nearly closed
        bias = np.concatenate([bias, np.full((extra,), np.log(0.02 / 0.98), np.float32)])
    dec = dict(params["decoder"])
    dec["out"] = {**dec["out"], "bias": jnp.asarray(bias)}
    return {**params, "decoder": dec}


def create_autoencoder_state(module: nn.Module, key: jax.Array, x: np.ndarray, lr: float,
                             *init_args) -> TrainState:
    """``create_state`` for an ``Autoencoder`` / ``VAE`` with ``init_output_bias`` applied."""
    params = module.init(key, as_float(x[:1]), *init_args)["params"]
    return new_state(VariablesApply(module), init_output_bias(params, x), lr)


def with_new_optimizer(state: TrainState, lr: float) -> TrainState:
    """The same params with a fresh Adam(lr) state (e.g. a smaller step for the adversarial
    phase after pre-training)."""
    return new_state(state.apply_fn, state.params, lr)


# --------------------------------------------------------------------------- the loop


def batches_per_epoch(n: int, batch_size: int) -> int:
    """The batches of one epoch over ``n`` examples (``batch_indices``): ``batch_size`` capped at
    ``n``, the last partial batch dropped."""
    return n // min(batch_size, n)


def batch_indices(key: jax.Array, n: int, batch_size: int) -> Iterator[np.ndarray]:
    """Shuffled index batches of one epoch; the last partial batch is dropped so every batch
    has the same static shape (no recompilation). ``batch_size`` is capped at ``n``."""
    if n == 0:
        raise ValueError("cannot iterate over an empty dataset; check the class filter")
    b = min(batch_size, n)
    perm = np.asarray(jax.random.permutation(key, n))
    for i in range(batches_per_epoch(n, batch_size)):
        yield perm[i * b:(i + 1) * b]


def _epoch_means(metrics: list[Mapping[str, jax.Array]]) -> dict[str, float]:
    """Means of per-step device scalars, computed on the device and fetched in one transfer."""
    means = {k: jnp.mean(jnp.stack([m[k] for m in metrics])) for k in metrics[0]}
    return {k: float(v) for k, v in jax.device_get(means).items()}


# fit is 70 lines, 28 of them its docstring: the one training loop every model uses (epochs,
# batches, resume, history), kept in one place on purpose.
def fit(step: Step, state, data: Mapping[str, np.ndarray], key: jax.Array, *, epochs: int,
        batch_size: int, step_key: bool = False, on_epoch: Callable | None = None,
        max_steps: int | None = None, desc: str = "train", progress: bool = True,
        leave: bool = False, resume_dir: str | os.PathLike | None = None) -> tuple:
    """Train ``state`` for ``epochs`` epochs of ``step`` over ``data``; the one training loop.

    Each epoch: ``key, perm_key = split(key)``, the examples are shuffled with ``perm_key`` and
    cut into batches of ``batch_size`` (the last partial batch dropped: one static shape); each
    batch is ``{name: array[idx]}`` for every array of ``data`` (NumPy on the host or JAX on the
    device; uint8 images are fine, steps convert them with ``data.common.as_float``). With
    ``step_key`` every step also gets ``key, step_key = split(key)``.

    Args:
      step: a jitted ``(state, batch) -> (state, metrics)`` (``(state, batch, key)`` with
        ``step_key``), metrics a dict of scalar arrays.
      state: any pytree the step carries (a ``TrainState``, or a tuple of them).
      data: arrays of equal length ``N`` along axis 0.
      on_epoch: optional ``(epoch, state) -> dict`` of extra numbers for that epoch's row
        (e.g. a validation error).
      max_steps: stop after this many steps in all (mid-epoch if need be; that epoch's row
        averages the steps it ran), e.g. to give models on datasets of different sizes the same
        number of optimisation steps.
      desc, progress, leave: the progress bar.
      resume_dir: an orbax ``CheckpointManager`` folder (``checkpoint.Resumable``): the state,
        the loop's key and the history are saved there after every epoch, and a run that finds
        a checkpoint there goes on from it; the result is the same, bit for bit on the CPU, as
        a run never stopped. Default: a folder under ``resume_scope``'s, when one is open.

    Returns:
      ``(state, history)``, history one dict per epoch: ``epoch`` (1-based), the step metrics'
      means over the epoch, then ``on_epoch``'s numbers.
    """
    if not data:
        raise ValueError("fit: no data arrays given")
    n = {len(v) for v in data.values()}
    if len(n) != 1:
        raise ValueError(f"fit: data arrays differ in length {sorted(n)}; pass aligned arrays")
    n = n.pop()
    history, done, start = [], 0, 0
    if resume_dir is None:
        resume_dir = _scoped_resume_dir()
    saver = None if resume_dir is None else checkpoint.Resumable(resume_dir)
    if saver is not None and saver.latest() is not None:
        state, key, record = saver.restore(state, key)
        history, done, start = record["history"], record["done"], record["epochs_done"]
    for epoch in tqdm(range(start, epochs), desc=desc, disable=not progress, leave=leave,
                      initial=start, total=epochs):
        if max_steps is not None and done >= max_steps:
            break
        key, perm_key = jax.random.split(key)
        metrics = []
        for idx in batch_indices(perm_key, n, batch_size):
            if max_steps is not None and done >= max_steps:
                break
            done += 1
            batch = {k: v[idx] for k, v in data.items()}
            if step_key:
                key, k = jax.random.split(key)
                state, m = step(state, batch, k)
            else:
                state, m = step(state, batch)
            metrics.append(m)
        row = {"epoch": epoch + 1, **_epoch_means(metrics)}
        if on_epoch is not None:
            row.update(on_epoch(epoch + 1, state))
        history.append(row)
        if saver is not None:
            saver.save(epoch + 1, state, key, {"history": to_jsonable(history), "done": done,
                                               "epochs_done": epoch + 1})
    return state, history


_RESUME = contextvars.ContextVar("cgen_jax_resume", default=None)


@contextlib.contextmanager
def resume_scope(directory: str | os.PathLike, on_first: Callable[[], object] | None = None):
    """Within this block every ``fit`` without its own ``resume_dir`` checkpoints into
    ``directory/fit_<i>`` (i counts the fits in the block, in call order), so a whole training
    recipe (pre-training, then the alternation, ...) resumes where it was killed. Used by
    ``pipelines.common.cached``; the folder is removed by the caller once the result is saved.
    ``on_first()`` runs when the first fit asks for its folder (nothing is written before)."""
    token = _RESUME.set([Path(directory), 0, on_first])
    try:
        yield Path(directory)
    finally:
        _RESUME.reset(token)


def _scoped_resume_dir() -> Path | None:
    scope = _RESUME.get()
    if scope is None:
        return None
    if scope[1] == 0 and scope[2] is not None:
        scope[2]()
    scope[1] += 1
    return scope[0] / f"fit_{scope[1] - 1}"


# --------------------------------------------------------------------------- autoencoders


@jax.jit
def ae_step(state: TrainState, batch: Mapping[str, jax.Array]) -> tuple[TrainState, dict]:
    """One Adam step on the reconstruction MSE mean_b d_g(x_b, AE(x_b)), ``batch["x"]``
    [B, H, W, C]."""
    x = as_float(batch["x"])

    def loss_fn(params):
        recon = state.apply_fn({"params": params}, x)
        return jnp.mean(jax.vmap(losses.d_g)(x, recon))

    loss, grads = jax.value_and_grad(loss_fn)(state.params)
    return state.apply_gradients(grads=grads), {"loss": loss}


@functools.partial(jax.jit, static_argnames=("beta_kl", "pixel_weight"))
def vae_step(state: TrainState, batch: Mapping[str, jax.Array], key: jax.Array, *,
             beta_kl: float = 1.0, pixel_weight: Callable | None = None
             ) -> tuple[TrainState, dict]:
    """One Adam step on the mean negative ELBO (Bernoulli decoder), ``batch["x"]`` [B, H, W, C].
    ``pixel_weight(x) -> [B, H, W, 1]`` (hashable) weights each pixel's reconstruction term
    (None: the plain ELBO). Also reports the mean reconstruction and KL terms."""
    x = as_float(batch["x"])
    w = None if pixel_weight is None else pixel_weight(x)

    def loss_fn(params):
        recon, mean, logvar = state.apply_fn({"params": params}, x, key)
        rec, kl = jax.vmap(losses.single_elbo_parts)(x, recon, mean, logvar, w)
        return jnp.mean(rec + beta_kl * kl), (jnp.mean(rec), jnp.mean(kl))

    (loss, (rec, kl)), grads = jax.value_and_grad(loss_fn, has_aux=True)(state.params)
    return state.apply_gradients(grads=grads), {"loss": loss, "recon": rec, "kl": kl}


def train_autoencoder(state: TrainState, x: np.ndarray, key: jax.Array, *, epochs: int,
                      batch_size: int, desc: str = "autoencoder", progress: bool = True,
                      vae: bool = False, beta_kl: float = 1.0, steps: int | None = None,
                      pixel_weight: Callable | None = None) -> tuple[TrainState, list[float]]:
    """Train an ``Autoencoder`` (or a ``VAE`` with ``vae=True``) for ``epochs`` epochs, or for
    exactly ``steps`` optimisation steps when given.

    Returns:
      the trained state and the mean training loss of each epoch.
    """
    step = (functools.partial(vae_step, beta_kl=beta_kl, pixel_weight=pixel_weight) if vae
            else ae_step)
    if steps is not None:
        epochs = -(-steps // batches_per_epoch(len(x), batch_size))
    state, hist = fit(step, state, {"x": x}, key, epochs=epochs, batch_size=batch_size,
                      step_key=vae, max_steps=steps, desc=desc, progress=progress)
    return state, [row["loss"] for row in hist]


# --------------------------------------------------------------------------- augmentation


def augment_images(key: jax.Array, x: jax.Array, *, brightness: float = 0.0,
                   noise_std: float = 0.0, shift_px: int = 0, flip: bool = False) -> jax.Array:
    """Label-preserving augmentation of a batch ``x [B, H, W, C]`` in [0, 1], clipped back:
    ``x · (1 + U(-b, b))`` per image, ``+ N(0, noise_std²)`` per pixel, a random wrapped
    translation by up to ``shift_px`` pixels, and (``flip``) a random left-right mirror."""
    k_b, k_n, k_s = jax.random.split(key, 3)
    b = x.shape[0]
    scale = 1.0 + jax.random.uniform(k_b, (b, 1, 1, 1), minval=-1, maxval=1) * brightness
    x = x * scale + noise_std * jax.random.normal(k_n, x.shape)
    if shift_px:
        shifts = jax.random.randint(k_s, (b, 2), -shift_px, shift_px + 1)
        x = jax.vmap(lambda im, s: jnp.roll(im, s, axis=(0, 1)))(x, shifts)
    if flip:
        mirror = jax.random.bernoulli(jax.random.fold_in(k_s, 1), 0.5, (b, 1, 1, 1))
        x = jnp.where(mirror, x[:, :, ::-1], x)
    return jnp.clip(x, 0.0, 1.0)


# --------------------------------------------------------------------------- classifiers


def class_weights(y: np.ndarray, num_classes: int) -> np.ndarray:
    """Per-example weights N / (K · N_y) so each class carries equal total weight."""
    counts = np.bincount(y, minlength=num_classes).astype(np.float64)
    w = len(y) / (num_classes * np.maximum(counts, 1.0))
    return w[y].astype(np.float32)


def classifier_loss(logits: jax.Array, y: jax.Array, w: jax.Array | None = None) -> jax.Array:
    """Weighted cross-entropy: sigmoid BCE for one logit, softmax CE for several.
    sum_b w_b · CE(logits_b, y_b) / sum_b w_b, with ``w = 1`` when not given."""
    if logits.shape[-1] == 1:
        per = optax.sigmoid_binary_cross_entropy(logits[..., 0], y.astype(logits.dtype))
    else:
        per = optax.softmax_cross_entropy_with_integer_labels(logits, y)
    w = jnp.ones_like(per) if w is None else w
    return jnp.sum(w * per) / jnp.sum(w)


def predict_labels(logits: jax.Array) -> jax.Array:
    """Class decisions: ``logit > 0`` for one output, ``argmax`` for several. [B] int32."""
    if logits.shape[-1] == 1:
        return (logits[..., 0] > 0).astype(jnp.int32)
    return jnp.argmax(logits, axis=-1).astype(jnp.int32)


@functools.partial(jax.jit, static_argnames=("noise_std", "shift_px", "flip"))
def classifier_step(state: TrainState, batch: Mapping[str, jax.Array],
                    key: jax.Array | None = None, *, noise_std: float = 0.0, shift_px: int = 0,
                    flip: bool = False) -> tuple[TrainState, dict]:
    """One Adam step on the weighted cross-entropy of ``batch = {"x", "y", "w"}``.

    With ``noise_std`` the images get N(0, noise_std²) noise first (which makes C's input
    gradients smoother and more aligned with the image's content); with ``shift_px`` / ``flip``
    they are also translated / mirrored (``augment_images``, for an oracle that a pasted
    pattern does not fool as easily)."""
    x = as_float(batch["x"])
    if shift_px or flip:
        x = augment_images(key, x, noise_std=noise_std, shift_px=shift_px, flip=flip)
    elif noise_std:
        x = x + noise_std * jax.random.normal(key, x.shape, x.dtype)

    def loss_fn(params):
        logits = state.apply_fn({"params": params}, x)
        return classifier_loss(logits, batch["y"], batch["w"]), logits

    (loss, logits), grads = jax.value_and_grad(loss_fn, has_aux=True)(state.params)
    acc = jnp.mean(predict_labels(logits) == batch["y"])
    return state.apply_gradients(grads=grads), {"loss": loss, "acc": acc}


def train_classifier(state: TrainState, x: np.ndarray, y: np.ndarray, key: jax.Array, *,
                     epochs: int, batch_size: int, num_classes: int, balanced: bool = True,
                     noise_std: float = 0.0, shift_px: int = 0, flip: bool = False,
                     desc: str = "classifier",
                     progress: bool = True) -> tuple[TrainState, list[dict]]:
    """Train a ``Classifier`` on integer labels ``y`` (binary when ``num_outputs == 1``).

    Args:
      balanced: weight examples by inverse class frequency (CelebA's Eyeglasses is 6 %).
      noise_std, shift_px, flip: augmentation of the training images (0 / False: none).

    Returns:
      the trained state and per-epoch ``{"epoch", "loss", "acc"}`` means.
    """
    chex.assert_equal_shape_prefix((x, y), 1)
    w = class_weights(y, num_classes) if balanced else np.ones(len(y), np.float32)
    step = functools.partial(classifier_step, noise_std=float(noise_std), shift_px=int(shift_px),
                             flip=bool(flip))
    return fit(step, state, {"x": x, "y": np.asarray(y, np.int32), "w": w}, key, epochs=epochs,
               batch_size=batch_size, step_key=bool(noise_std or shift_px or flip), desc=desc,
               progress=progress)


# --------------------------------------------------------------------------- inference


@functools.partial(jax.jit, static_argnames=("module", "method"))
def jit_apply(module: nn.Module, params, x: jax.Array, method: str | None = None) -> jax.Array:
    """``module.apply({"params": params}, as_float(x), method=method)``, jitted once per (equal)
    module and method; params are an argument, never baked in as constants."""
    return module.apply({"params": params}, as_float(x), method=method)


def make_predict(module: nn.Module, batch_size: int = 256, method: str | None = None
                 ) -> Callable:
    """A function ``(params, x [N, ...]) -> outputs [N, ...]`` (NumPy) that applies ``module``
    (its ``method``, e.g. ``"encode"``) in jitted chunks of ``batch_size`` (the last one
    padded), so any N, any params and every ``make_predict`` of an equal module reuse one
    compilation. uint8 images are accepted."""

    def predict(params, x):
        x = np.asarray(x)
        n, b = len(x), batch_size  # every call pads to one chunk shape: one compilation
        if n == 0:
            raise ValueError("make_predict: no inputs (x is empty)")
        outs = []
        for i in range(0, n, b):
            xb = x[i:i + b]
            pad = b - len(xb)
            if pad:
                xb = np.concatenate([xb, np.zeros((pad,) + xb.shape[1:], xb.dtype)])
            outs.append(jit_apply(module, params, xb, method=method)[: b - pad])
        return np.concatenate(jax.device_get(outs))

    return predict
