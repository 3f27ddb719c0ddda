"""Train states, jitted steps, pre-training and cGen's adversarial alternation.

Training is a Python loop over one jitted step (progress and logging stay in Python). A frozen
network is never inside an optimiser: its params are a plain argument of the other network's
step, so freezing is structural (``make_cgen_steps``).
"""

from __future__ import annotations

from typing import Callable, Iterator, NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax.training.train_state import TrainState
from tqdm.auto import tqdm

from cgen_jax import losses


def new_state(apply_fn: Callable, params, lr: float | optax.Schedule) -> TrainState:
    """``TrainState`` with Adam(lr), ``lr`` a float or an optax schedule of the step. The step
    counter starts as an int32 array, not a Python int, so the first and later calls of a
    jitted step share one compilation."""
    state = TrainState.create(apply_fn=apply_fn, params=params, tx=optax.adam(lr))
    return state.replace(step=jnp.zeros((), jnp.int32))


def create_state(module: nn.Module, key: jax.Array, sample: jax.Array,
                 lr: float | optax.Schedule, *init_args) -> TrainState:
    """Initialise ``module`` on one example and wrap it with Adam(lr) in a ``TrainState``."""
    return new_state(module.apply, module.init(key, sample, *init_args)["params"], lr)


def init_output_bias(params, x: np.ndarray):
    """Start the decoder's sigmoid output at the per-channel data mean.

    Sets ``params["decoder"]["out"]["bias"] = logit(mean_c x)``. Started at sigmoid(0) = 0.5
    instead, MSE training of a sigmoid output on mostly-dark images (MNIST) first drives every
    output towards 0 and can saturate there for good; this data-dependent init avoids that.
    """
    mean = np.clip(np.asarray(x, np.float64).reshape(-1, x.shape[-1]).mean(0), 0.01, 0.99)
    bias = np.log(mean / (1.0 - mean)).astype(np.float32)
    dec = dict(params["decoder"])
    dec["out"] = {**dec["out"], "bias": jnp.asarray(bias)}
    return {**params, "decoder": dec}


def create_autoencoder_state(module: nn.Module, key: jax.Array, x: np.ndarray, lr: float,
                             *init_args) -> TrainState:
    """``create_state`` for an ``Autoencoder`` / ``VAE`` with ``init_output_bias`` applied."""
    params = module.init(key, x[:1], *init_args)["params"]
    return new_state(module.apply, init_output_bias(params, x), lr)


def with_new_optimizer(state: TrainState, lr: float) -> TrainState:
    """The same params with a fresh Adam(lr) state (e.g. a smaller step for the adversarial
    phase after pre-training)."""
    return new_state(state.apply_fn, state.params, lr)


def batch_indices(key: jax.Array, n: int, batch_size: int) -> Iterator[np.ndarray]:
    """Shuffled index batches of one epoch; the last partial batch is dropped so every batch
    has the same static shape (no recompilation). ``batch_size`` is capped at ``n``."""
    if n == 0:
        raise ValueError("cannot iterate over an empty dataset; check the class filter")
    b = min(batch_size, n)
    perm = np.asarray(jax.random.permutation(key, n))
    for i in range(n // b):
        yield perm[i * b:(i + 1) * b]


def _mean_dicts(ds: list[dict]) -> dict:
    return {k: float(np.mean([float(d[k]) for d in ds])) for k in ds[0]}


# --------------------------------------------------------------------------- autoencoders


@jax.jit
def ae_step(state: TrainState, x: jax.Array) -> tuple[TrainState, dict]:
    """One Adam step on the reconstruction MSE mean_b d_g(x_b, AE(x_b)). x: [B, H, W, C]."""

    def loss_fn(params):
        recon = state.apply_fn({"params": params}, x)
        return jnp.mean(jax.vmap(losses.d_g)(x, recon))

    loss, grads = jax.value_and_grad(loss_fn)(state.params)
    return state.apply_gradients(grads=grads), {"loss": loss}


@jax.jit
def vae_step(state: TrainState, x: jax.Array, key: jax.Array,
             beta_kl: float = 1.0) -> tuple[TrainState, dict]:
    """One Adam step on the mean negative ELBO (Bernoulli decoder). x: [B, H, W, C]."""

    def loss_fn(params):
        recon, mean, logvar = state.apply_fn({"params": params}, x, key)
        per = jax.vmap(losses.single_elbo_loss, in_axes=(0, 0, 0, 0, None))(
            x, recon, mean, logvar, beta_kl)
        return jnp.mean(per)

    loss, grads = jax.value_and_grad(loss_fn)(state.params)
    return state.apply_gradients(grads=grads), {"loss": loss}


def train_autoencoder(state: TrainState, x: np.ndarray, key: jax.Array, *, epochs: int,
                      batch_size: int, desc: str = "autoencoder", progress: bool = True,
                      vae: bool = False) -> tuple[TrainState, list[float]]:
    """Train an ``Autoencoder`` (or a ``VAE`` with ``vae=True``) for ``epochs`` epochs.

    Returns:
      the trained state and the mean training loss of each epoch.
    """
    history = []
    for _ in tqdm(range(epochs), desc=desc, disable=not progress, leave=False):
        key, perm_key = jax.random.split(key)
        ms = []
        for idx in batch_indices(perm_key, len(x), batch_size):
            if vae:
                key, step_key = jax.random.split(key)
                state, m = vae_step(state, x[idx], step_key)
            else:
                state, m = ae_step(state, x[idx])
            ms.append(m)
        history.append(_mean_dicts(ms)["loss"])
    return state, history


# --------------------------------------------------------------------------- classifiers


def class_weights(y: np.ndarray, num_classes: int) -> np.ndarray:
    """Per-example weights N / (K · N_y) so each class carries equal total weight."""
    counts = np.bincount(y, minlength=num_classes).astype(np.float64)
    w = len(y) / (num_classes * np.maximum(counts, 1.0))
    return w[y].astype(np.float32)


def _classifier_loss(logits: jax.Array, y: jax.Array, w: jax.Array) -> jax.Array:
    if logits.shape[-1] == 1:
        per = optax.sigmoid_binary_cross_entropy(logits[..., 0], y.astype(logits.dtype))
    else:
        per = optax.softmax_cross_entropy_with_integer_labels(logits, y)
    return jnp.sum(w * per) / jnp.sum(w)


def predict_labels(logits: jax.Array) -> jax.Array:
    """Class decisions: ``logit > 0`` for one output, ``argmax`` for several. [B] int32."""
    if logits.shape[-1] == 1:
        return (logits[..., 0] > 0).astype(jnp.int32)
    return jnp.argmax(logits, axis=-1).astype(jnp.int32)


@jax.jit
def classifier_step(state: TrainState, x: jax.Array, y: jax.Array,
                    w: jax.Array) -> tuple[TrainState, dict]:
    """One Adam step on the weighted cross-entropy (sigmoid for one logit, softmax else)."""

    def loss_fn(params):
        logits = state.apply_fn({"params": params}, x)
        return _classifier_loss(logits, y, w), logits

    (loss, logits), grads = jax.value_and_grad(loss_fn, has_aux=True)(state.params)
    acc = jnp.mean(predict_labels(logits) == y)
    return state.apply_gradients(grads=grads), {"loss": loss, "acc": acc}


def train_classifier(state: TrainState, x: np.ndarray, y: np.ndarray, key: jax.Array, *,
                     epochs: int, batch_size: int, num_classes: int, balanced: bool = True,
                     desc: str = "classifier", progress: bool = True,
                     augment: Callable | None = None) -> tuple[TrainState, list[dict]]:
    """Train a ``Classifier`` on integer labels ``y`` (binary when ``num_outputs == 1``).

    Args:
      balanced: weight examples by inverse class frequency (CelebA's Eyeglasses is 6 %).
      augment: optional ``(key, x_batch) -> x_batch`` applied to each training batch.

    Returns:
      the trained state and per-epoch ``{"loss", "acc"}`` means.
    """
    w_all = class_weights(y, num_classes) if balanced else np.ones(len(y), np.float32)
    history = []
    for _ in tqdm(range(epochs), desc=desc, disable=not progress, leave=False):
        key, perm_key = jax.random.split(key)
        ms = []
        for idx in batch_indices(perm_key, len(x), batch_size):
            xb = x[idx]
            if augment is not None:
                key, aug_key = jax.random.split(key)
                xb = augment(aug_key, xb)
            state, m = classifier_step(state, xb, y[idx], w_all[idx])
            ms.append(m)
        history.append(_mean_dicts(ms))
    return state, history


def gaussian_noise_augment(std: float) -> Callable:
    """``(key, x) -> x + N(0, std²)``: noise augmentation for classifier training, which
    makes C's input gradients smoother and more aligned with the image's content."""

    @jax.jit
    def augment(key, x):
        return x + std * jax.random.normal(key, x.shape, x.dtype)

    return augment


def make_predict(module: nn.Module, batch_size: int = 512) -> Callable:
    """A function ``(params, x [N, ...]) -> outputs [N, ...]`` that applies ``module`` in
    jitted chunks (fixed chunk size, padded, so any N reuses one compilation)."""
    apply = jax.jit(lambda p, xb: module.apply({"params": p}, xb))

    def predict(params, x):
        x = np.asarray(x)
        n = len(x)
        b = min(batch_size, max(n, 1))
        outs = []
        for i in range(0, n, b):
            xb = x[i:i + b]
            pad = b - len(xb)
            if pad:
                xb = np.concatenate([xb, np.zeros((pad,) + xb.shape[1:], xb.dtype)])
            outs.append(np.asarray(apply(params, xb))[: b - pad])
        return np.concatenate(outs)

    return predict


# --------------------------------------------------------------------------- cGen alternation


class CGenSteps(NamedTuple):
    """The two jitted steps of the classification cGen alternation.

    ``generator(g_state, c_params, x, alpha)``: one step on
    ``(1-α)·d_g(x, G(x)) + α·d_c(C(G(x)), 1)`` with ``C`` frozen (its params an argument).
    ``discriminator(c_state, g_params, x_target, x_orig)``: one step teaching ``C`` to output 1
    on real target-class images and 0 on ``G(x_orig)``, with ``G`` frozen.
    """

    generator: Callable
    discriminator: Callable


def make_cgen_steps(generator: nn.Module, classifier: nn.Module,
                    kind_g: losses.Kind = "mse", kind_c: losses.Kind = "mse") -> CGenSteps:
    """Build the jitted generator / discriminator steps for modules ``G`` and ``C``;
    ``kind_g`` / ``kind_c`` choose the distances ``d_g`` / ``d_c`` (MSE or BCE)."""

    def g_apply(p, x):
        return generator.apply({"params": p}, x)

    def c_apply(p, x):
        return classifier.apply({"params": p}, x)

    @jax.jit
    def generator_step(g_state: TrainState, c_params, x, alpha):
        def loss_fn(g_params):
            x_cf = g_apply(g_params, x)
            parts = losses.batch_classification_loss(x, x_cf, c_apply(c_params, x_cf), 1.0,
                                                     alpha, kind_g, kind_c)
            return parts.l_cgen, parts

        (_, parts), grads = jax.value_and_grad(loss_fn, has_aux=True)(g_state.params)
        return g_state.apply_gradients(grads=grads), parts._asdict()

    @jax.jit
    def discriminator_step(c_state: TrainState, g_params, x_target, x_orig):
        x_fake = jax.lax.stop_gradient(g_apply(g_params, x_orig))
        x = jnp.concatenate([x_target, x_fake])
        y = jnp.concatenate([jnp.ones(len(x_target), jnp.int32),
                             jnp.zeros(len(x_fake), jnp.int32)])

        def loss_fn(c_params):
            logits = c_apply(c_params, x)
            return _classifier_loss(logits, y, jnp.ones(len(y))), logits

        (loss, logits), grads = jax.value_and_grad(loss_fn, has_aux=True)(c_state.params)
        acc = jnp.mean(predict_labels(logits) == y)
        return c_state.apply_gradients(grads=grads), {"c_loss": loss, "c_acc": acc}

    return CGenSteps(generator_step, discriminator_step)


def train_cgen(steps: CGenSteps, g_state: TrainState, c_state: TrainState, x_orig: np.ndarray,
               x_target: np.ndarray, key: jax.Array, *, rounds: int, alpha: float,
               batch_size: int, g_epochs: int = 1, c_epochs: int = 1,
               progress: bool = True, desc: str = "cGen") -> tuple[TrainState, TrainState, list]:
    """Alternate generator epochs (``C`` frozen) and classifier epochs (``G`` frozen).

    Args:
      steps: from ``make_cgen_steps``.
      x_orig: original-class images [N, H, W, C] (the generator's inputs).
      x_target: real target-class images [M, H, W, C] (the classifier's positives); each
        classifier step pairs a batch of originals with an equal batch drawn from them.
      rounds: number of (generator epochs, classifier epochs) rounds.
      alpha: weight of the classifier term, in [0, 1].

    Returns:
      ``(g_state, c_state, history)``, history one dict per round with the generator's mean
      ``l_g, l_c, l_cgen`` and the classifier's mean ``c_loss, c_acc``.
    """
    losses.check_weight("alpha", alpha)
    alpha = jnp.float32(alpha)
    history = []
    bar = tqdm(range(rounds), desc=desc, disable=not progress, leave=False)
    for _ in bar:
        g_ms, c_ms = [], []
        for _ in range(g_epochs):
            key, perm_key = jax.random.split(key)
            for idx in batch_indices(perm_key, len(x_orig), batch_size):
                g_state, m = steps.generator(g_state, c_state.params, x_orig[idx], alpha)
                g_ms.append(m)
        for _ in range(c_epochs):
            key, perm_key, pos_key = jax.random.split(key, 3)
            for idx in batch_indices(perm_key, len(x_orig), batch_size):
                pos_key, sub = jax.random.split(pos_key)
                pos = np.asarray(jax.random.randint(sub, (len(idx),), 0, len(x_target)))
                c_state, m = steps.discriminator(c_state, g_state.params, x_target[pos],
                                                 x_orig[idx])
                c_ms.append(m)
        rec = _mean_dicts(g_ms)
        rec.pop("l_p", None)
        if c_ms:
            rec.update(_mean_dicts(c_ms))
        history.append(rec)
        bar.set_postfix(l_c=f"{rec['l_c']:.3f}", l_g=f"{rec['l_g']:.4f}")
    return g_state, c_state, history
