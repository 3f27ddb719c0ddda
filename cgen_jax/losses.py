"""Pure losses: distances d_g, d_c, d_p, the cGen objectives and the VAE ELBO.

Each distance is written for **one** instance and reduces to a scalar by a mean over its
elements; a batch is the mean of per-instance values (``jax.vmap`` at the edge, or the
``batch_*`` helpers). Weights are checked when they are concrete Python / NumPy numbers; traced
weights (inside ``jit``) are the caller's responsibility and are checked at the API edge.
"""

from __future__ import annotations

from typing import Literal, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

Kind = Literal["mse", "bce", "l1+l2", "hinge"]


def check_weight(name: str, value) -> None:
    """Raise a one-line ``ValueError`` unless a concrete weight lies in [0, 1].

    Traced values (inside ``jit``) pass through unchecked: validate at the API edge.
    """
    try:
        v = np.asarray(value, dtype=np.float64)
    except jax.errors.TracerArrayConversionError:
        return  # traced inside jit: checked at the API edge
    except (TypeError, ValueError):
        v = np.asarray(np.nan)
    if v.shape != () or not np.isfinite(v) or not 0.0 <= float(v) <= 1.0:
        raise ValueError(f"{name} must be a number in [0, 1], got {value!r}; pass e.g. {name}=0.8")


def d_g(x: jax.Array, x_cf: jax.Array, kind: Kind = "mse") -> jax.Array:
    """Generator distance between an input and its counterfactual (one instance).

    ``mse``: mean_i (x_i - x'_i)^2.  ``bce``: mean_i -[x_i log x'_i + (1 - x_i) log(1 - x'_i)],
    with ``x'`` clipped to [1e-6, 1 - 1e-6] (x' is a sigmoid output, x the target in [0, 1]).
    ``l1+l2``: mean_i |x_i - x'_i| + mean_i (x_i - x'_i)^2 (the L1 part prices the area
    changed, so edits stay sparse).

    Args:
      x: original, any shape, values in [0, 1].
      x_cf: counterfactual, same shape.
      kind: ``"mse"`` (the paper), ``"bce"`` or ``"l1+l2"``.

    Returns:
      scalar float32.
    """
    if kind == "mse":
        return jnp.mean((x - x_cf) ** 2)
    if kind == "bce":
        p = jnp.clip(x_cf, 1e-6, 1.0 - 1e-6)
        return jnp.mean(-(x * jnp.log(p) + (1.0 - x) * jnp.log1p(-p)))
    if kind == "l1+l2":
        return jnp.mean(jnp.abs(x - x_cf)) + jnp.mean((x - x_cf) ** 2)
    raise ValueError(f"d_g: unknown kind {kind!r}; use 'mse', 'bce' or 'l1+l2'")


def d_c(logit: jax.Array, target: jax.Array, kind: Kind = "mse") -> jax.Array:
    """Classifier distance between C's output on x' and the wanted label t_c (one instance).

    ``mse``: mean (sigmoid(logit) - t_c)^2, as in the paper.
    ``bce``: mean of the binary cross-entropy of ``logit`` against ``t_c`` (for t_c = 1 the
    non-saturating GAN generator loss -log sigmoid(logit)).
    ``hinge``: mean -(2 t_c - 1) · logit (the hinge GAN's generator loss, -logit for t_c = 1).

    Args:
      logit: C's logit(s), shape ``[]`` or ``[1]``.
      target: t_c in [0, 1] (1 = target class / real), broadcastable to ``logit``.
      kind: ``"mse"``, ``"bce"`` or ``"hinge"``.

    Returns:
      scalar float32.
    """
    target = jnp.broadcast_to(jnp.asarray(target, logit.dtype), logit.shape)
    if kind == "mse":
        return jnp.mean((jax.nn.sigmoid(logit) - target) ** 2)
    if kind == "bce":
        return jnp.mean(optax.sigmoid_binary_cross_entropy(logit, target))
    if kind == "hinge":
        return jnp.mean(-(2.0 * target - 1.0) * logit)
    raise ValueError(f"d_c: unknown kind {kind!r}; use 'mse', 'bce' or 'hinge'")


def d_p(pred: jax.Array, goal: jax.Array) -> jax.Array:
    """Predictor distance to the regression goal t_r (one instance): mean (P(x') - t_r)^2."""
    return jnp.mean((pred - jnp.reshape(goal, pred.shape)) ** 2)


def erased(x: jax.Array, x_cf: jax.Array) -> jax.Array:
    """The ink a counterfactual takes away (one instance): mean_i relu(x_i - x'_i), the
    one-sided half of the L1 distance that prices darkening the original's bright pixels (a
    digit's stroke) and not adding new ones. Scalar float32."""
    return jnp.mean(jax.nn.relu(x - x_cf))


def identity_hinge(x: jax.Array, x_cf: jax.Array, ratio: float = 0.8) -> jax.Array:
    """The price of a counterfactual that could be taken for another input (a batch).

    With ``D_ij`` the mean squared pixel distance between counterfactual ``x'_i`` and original
    ``x_j``: ``mean_i relu(D_ii - ratio · min_{j≠i} D_ij)``, zero while every counterfactual is
    nearer its own original than ``ratio`` times its nearest other one (identity retrieval@1,
    with a margin), so it never pulls an edit that already keeps its input.

    Args:
      x: originals [B, ...], B >= 1 (one row: no other original, the price is 0).
      x_cf: their counterfactuals, the same shape.
      ratio: ρ in (0, 1].

    Returns:
      scalar float32.
    """
    b = x.shape[0]
    if b < 2:
        return jnp.zeros((), jnp.float32)
    d = _mean_sq_dist(x_cf.reshape(b, -1), x.reshape(b, -1))
    own = jnp.diagonal(d)
    other = jnp.min(jnp.where(jnp.eye(b, dtype=bool), jnp.inf, d), axis=1)
    return jnp.mean(jax.nn.relu(own - ratio * other))


def code_prior_hinge(z_cf: jax.Array, bank: jax.Array, scale) -> jax.Array:
    """The price of a counterfactual whose code lies far from every real target's (a batch).

    With ``n_i = min_j mean_k (z'_ik - b_jk)²`` the squared distance (per latent dimension)
    from counterfactual i's code to its nearest code of the bank: ``mean_i relu(n_i / scale -
    1)``, zero while each code is as near a real target's as ``scale`` (e.g. the bank's own
    median nearest-neighbour distance, ``code_scale``), so it pulls only the edits whose
    image encodes like no real target, and towards the nearest one.

    Args:
      z_cf: codes of the counterfactuals [B, d] (an encoder applied to x').
      bank: codes of real target-class images [M, d], M >= 1.
      scale: positive typical distance, in the units of ``n_i``.

    Returns:
      scalar float32.
    """
    return jnp.mean(jax.nn.relu(jnp.min(_mean_sq_dist(z_cf, bank), axis=1) / scale - 1.0))


def _mean_sq_dist(a: jax.Array, b: jax.Array) -> jax.Array:
    """``D_ij = mean_k (a_ik - b_jk)²`` for rows a [N, d], b [M, d]: [N, M], in the expanded
    form (one matrix product)."""
    return (jnp.sum(a * a, 1)[:, None] + jnp.sum(b * b, 1)[None, :] - 2.0 * a @ b.T) / a.shape[1]


def code_scale(bank: np.ndarray) -> float:
    """The median over a bank's codes [M, d] (M >= 2) of the squared distance per dimension to
    the nearest other code: how near a real target's code a typical real target lies."""
    b = np.asarray(bank, np.float64)
    if b.ndim != 2 or len(b) < 2:
        raise ValueError(f"code_scale: the bank must be codes [M, d] with M >= 2, got shape "
                         f"{b.shape}; encode more real target images")
    sq, nearest = np.sum(b * b, 1), np.empty(len(b))
    for i in range(0, len(b), 1024):  # rows in blocks: memory O(1024 · M), not O(M²)
        d = (sq[i:i + 1024, None] + sq[None, :] - 2.0 * b[i:i + 1024] @ b.T) / b.shape[1]
        d[np.arange(len(d)), np.arange(i, i + len(d))] = np.inf
        nearest[i:i + len(d)] = d.min(1)
    return float(np.median(np.maximum(nearest, 0.0)))


class LossParts(NamedTuple):
    """The cGen loss parts, always reported separately (DESIGN.md)."""

    l_g: jax.Array  # distance to the original
    l_c: jax.Array  # classifier / discriminator term
    l_p: jax.Array  # predictor-to-goal term (0 for classification)
    l_cgen: jax.Array  # the weighted sum that is optimised


class Weights(NamedTuple):
    """Weights of the cGen sum ``L_cgen = w_g·L_g + w_c·L_c + w_p·L_p``, each in [0, 1]."""

    w_g: jax.Array
    w_c: jax.Array
    w_p: jax.Array


def classification_weights(alpha=0.8) -> Weights:
    """Classification cGen: L = (1 - α)·L_g + α·L_c, α in [0, 1] (default 0.8)."""
    check_weight("alpha", alpha)
    return check_weights(Weights(1.0 - alpha, alpha, 0.0))


def regression_weights(alpha=0.8, beta=0.1, gamma=0.1) -> Weights:
    """Regression cGen: L = α·L_g + β·L_c + γ·L_p, each weight in [0, 1] (defaults 0.8, 0.1,
    0.1 as in the paper)."""
    for name, w in (("alpha", alpha), ("beta", beta), ("gamma", gamma)):
        check_weight(name, w)
    return check_weights(Weights(alpha, beta, gamma))


def check_weights(weights: Weights) -> Weights:
    """Validate concrete weights (each in [0, 1]) and return them as float32 scalars, so that
    jitted steps see one dtype whatever the caller passed (no recompilation)."""
    weights = Weights(*weights)
    for name, w in zip(Weights._fields, weights):
        check_weight(name, w)
    return Weights(*(jnp.asarray(w, jnp.float32) for w in weights))


def weighted(parts: LossParts, weights: Weights) -> LossParts:
    """``parts`` with ``l_cgen = w_g·l_g + w_c·l_c + w_p·l_p``."""
    w_g, w_c, w_p = weights
    return parts._replace(l_cgen=w_g * parts.l_g + w_c * parts.l_c + w_p * parts.l_p)


def classification_objective(l_g, l_c, alpha=0.8) -> LossParts:
    """Classification cGen objective: L = (1 - α)·L_g + α·L_c, α in [0, 1] (default 0.8)."""
    zero = jnp.zeros_like(jnp.asarray(l_g, jnp.float32))
    return weighted(LossParts(l_g, l_c, zero, zero), classification_weights(alpha))


def regression_objective(l_g, l_c, l_p, alpha=0.8, beta=0.1, gamma=0.1) -> LossParts:
    """Regression cGen objective: L = α·L_g + β·L_c + γ·L_p, each weight in [0, 1]
    (defaults 0.8, 0.1, 0.1 as in the paper)."""
    return weighted(LossParts(l_g, l_c, l_p, jnp.zeros_like(jnp.asarray(l_g, jnp.float32))),
                    regression_weights(alpha, beta, gamma))


def single_classification_loss(
    x, x_cf, logit, t_c=1.0, alpha=0.8, kind_g: Kind = "mse", kind_c: Kind = "mse"
) -> LossParts:
    """``(1-α)·d_g(x, x') + α·d_c(C(x'), t_c)`` for one instance (see ``d_g``, ``d_c``);
    ``kind_g`` / ``kind_c`` choose MSE (the paper) or BCE for each distance."""
    return classification_objective(d_g(x, x_cf, kind_g), d_c(logit, t_c, kind_c), alpha)


def batch_classification_loss(
    x, x_cf, logits, t_c=1.0, alpha=0.8, kind_g: Kind = "mse", kind_c: Kind = "mse"
) -> LossParts:
    """Mean over a batch ``[B, ...]`` of ``single_classification_loss``."""
    check_weight("alpha", alpha)
    parts = jax.vmap(single_classification_loss, in_axes=(0, 0, 0, None, None, None, None))(
        x, x_cf, logits, t_c, alpha, kind_g, kind_c
    )
    return jax.tree.map(jnp.mean, parts)


def gaussian_kl(mean: jax.Array, logvar: jax.Array) -> jax.Array:
    """KL(N(mean, exp(logvar)) || N(0, I)) = -½ Σ (1 + logvar - mean² - exp(logvar))."""
    return -0.5 * jnp.sum(1.0 + logvar - mean**2 - jnp.exp(logvar))


def single_elbo_parts(x, x_recon, mean, logvar, weight=None) -> tuple[jax.Array, jax.Array]:
    """The two terms of one instance's negative ELBO with a Bernoulli decoder:
    (Σ_i w_i · BCE(x_i, x̂_i), KL(q(z|x) || N(0, I))), ``weight`` w broadcastable to x
    (None: 1 for every pixel, the plain ELBO)."""
    if weight is None:
        return d_g(x, x_recon, "bce") * x.size, gaussian_kl(mean, logvar)
    p = jnp.clip(x_recon, 1e-6, 1.0 - 1e-6)
    bce = -(x * jnp.log(p) + (1.0 - x) * jnp.log1p(-p))
    return jnp.sum(weight * bce), gaussian_kl(mean, logvar)


def single_elbo_loss(x, x_recon, mean, logvar, beta_kl: float = 1.0) -> jax.Array:
    """Negative ELBO of one instance with a Bernoulli decoder:
    Σ_i BCE(x_i, x̂_i) + β_KL · KL(q(z|x) || N(0, I))."""
    rec, kl = single_elbo_parts(x, x_recon, mean, logvar)
    return rec + beta_kl * kl
