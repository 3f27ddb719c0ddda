"""The cGen engine: generator and discriminator steps from pure apply functions, and the
alternation that trains them.

One factory serves both objectives of the paper, written as one weighted sum
``L_cgen = w_g·L_g + w_c·L_c + w_p·L_p`` (``losses.Weights``):

- classification: ``(1-α)·d_g(x, G(x)) + α·d_c(C(G(x)), 1)`` (no predictor; ``w_p = 0``);
- regression: ``α·d_g(x, G(x)) + β·d_c(C(G(x)), 1) + γ·d_p(P(G(x)), t_r)`` with a frozen P.

The networks enter as plain functions ``g_apply(params, x)``, ``c_apply(params, x)``,
``p_apply(params, x)`` (Flax ``module.apply`` wrapped by ``nets.apply_fn``, an Equinox model, or
any JAX function), so any JAX model plugs in. The loss parts are always returned separately.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Callable, NamedTuple

import chex
import jax
import jax.numpy as jnp
import numpy as np
from flax.training.train_state import TrainState
from tqdm.auto import tqdm

from cgen_jax import losses, train
from cgen_jax.data.common import as_float, check_images

Apply = Callable[[object, jax.Array], jax.Array]


class CGenSteps(NamedTuple):
    """The two jitted steps of the alternation and the loss they descend (built by
    ``make_cgen_steps``).

    ``generator(g_state, batch, *, c_params, p_params, weights)``: one step of G on
    ``L_cgen`` over ``batch = {"x": [B, H, W, C]}`` (plus ``"t_r": [B, ...]`` with a
    predictor), C and P frozen (their params are arguments). Returns ``(g_state, parts)``,
    parts ``{"l_g", "l_c", "l_p", "l_cgen"}`` batch means.

    ``discriminator(c_state, batch, key, *, g_params, x_real)``: one step teaching C to output
    1 on real images and 0 on ``G(batch["x"])``, G frozen. The real images of the step are
    ``len(batch["x"])`` rows of ``x_real`` drawn with ``key``. Returns
    ``(c_state, {"c_loss", "c_acc", "c_real", "c_fake"})``, the last two C's mean probability
    of "real" on real and generated images.

    ``parts(g_params, batch, *, c_params, p_params, weights)``: the generator's loss parts on
    ``batch`` without a step (e.g. on held-out inputs), the same dict as ``generator`` returns.
    """

    generator: Callable
    discriminator: Callable
    parts: Callable


def critic_loss(logits_real: jax.Array, logits_fake: jax.Array, kind: str = "bce") -> jax.Array:
    """The discriminator's loss on real and generated logits ``[B, 1]`` each.

    ``bce``: mean BCE(real, 1) and BCE(fake, 0) over the 2B images (the paper's classifier
    loss). ``hinge``: mean relu(1 - D(real)) + mean relu(1 + D(fake)) (keeps the critic's
    gradient alive when it is sure, so the generator keeps a signal)."""
    if kind == "bce":
        logits = jnp.concatenate([logits_real, logits_fake])
        y = jnp.concatenate([jnp.ones(len(logits_real), jnp.int32),
                             jnp.zeros(len(logits_fake), jnp.int32)])
        return train.classifier_loss(logits, y)
    if kind == "hinge":
        return (jnp.mean(jax.nn.relu(1.0 - logits_real))
                + jnp.mean(jax.nn.relu(1.0 + logits_fake)))
    raise ValueError(f"critic_loss: unknown kind {kind!r}; use 'bce' or 'hinge'")


def r1_penalty(c_apply: Apply, c_params, x_real: jax.Array) -> jax.Array:
    """R1 (Mescheder et al. 2018): mean_b ||∇_x D(x_b)||² on real images, which keeps the
    critic smooth around the data so its verdict stays informative."""
    grad = jax.grad(lambda x: jnp.sum(c_apply(c_params, x)))(x_real)
    return jnp.mean(jnp.sum(grad.reshape(len(grad), -1) ** 2, axis=1))


# make_cgen_steps is long (about 180 lines) on purpose: its two jitted steps and their loss
# closures share the static choices (distances, critic loss, prices, the alternatives), and the
# closure keeps those out of every traced signature; split, each piece would take a dozen
# static arguments.
def make_cgen_steps(g_apply: Apply, c_apply: Apply, p_apply: Apply | None = None, *,
                    kind_g: losses.Kind = "mse", kind_c: losses.Kind = "mse",
                    t_c: float = 1.0, critic: str = "bce", r1_gamma: float = 0.0,
                    identity_weight: float = 0.0, identity_ratio: float = 0.8,
                    prior: Callable[[jax.Array], jax.Array] | None = None,
                    prior_weight: float = 0.0, erase_weight: float = 0.0,
                    alternatives: Apply | None = None) -> CGenSteps:
    """Build the jitted generator / discriminator steps of cGen.

    Args:
      g_apply: the generator ``(g_params, x [B, H, W, C]) -> x' [B, H, W, C]`` in [0, 1].
      c_apply: the classifier / discriminator ``(c_params, x) -> logits [B, 1]``.
      p_apply: the frozen predictor ``(p_params, x) -> [B, ...]`` (regression, or a frozen
        class classifier with its wanted output as ``t_r``), or ``None``.
      kind_g: ``d_g``: ``"mse"`` (the paper), ``"bce"`` or ``"l1+l2"``. With ``batch["x_ref"]``
        (e.g. the pre-trained autoencoder's reconstruction G₀(x)) ``L_g`` is the mean of
        ``d_g`` to ``x`` and to ``x_ref``.
      kind_c: ``d_c`` of the generator's C term: ``"mse"`` (the paper), ``"bce"``
        (non-saturating) or ``"hinge"``.
      t_c: the label C should give the counterfactuals (1 = target class / real).
      critic: the discriminator's loss, ``"bce"`` (the paper) or ``"hinge"`` (``critic_loss``).
      r1_gamma: weight γ of the R1 penalty γ/2 · E||∇D(x_real)||² (0: none).
      identity_weight: weight of the identity price ``losses.identity_hinge`` added to
        ``L_g`` (0: none): each counterfactual should stay nearer its own original than
        ``identity_ratio`` times its distance to any other original of the batch.
      identity_ratio: ρ in (0, 1] of that price (squared per-pixel distances). The weighted
        price is inside ``l_g``; the generator step also logs it unweighted as
        ``price_identity``. Like ``r1_gamma`` it is fixed when the steps are built.
      prior: a price on the counterfactuals alone, ``(x' [B, H, W, C]) -> scalar`` (e.g.
        ``losses.code_prior_hinge`` of a frozen encoder's codes against real targets'), added
        to ``L_g`` times ``prior_weight`` and logged as ``price_prior``.
      prior_weight: its weight, a finite number >= 0 (0: the prior is not used).
      erase_weight: weight of ``losses.erased`` (the original's ink taken away, a one-sided
        L1) added to ``L_g`` (0: none), for edits that should only add (a 0 made an 8 keeps its
        stroke); logged as ``price_erase``. Both weights, like ``identity_weight``, are fixed
        when the steps are built.
      alternatives: for a generator with discrete on / off choices (e.g.
        ``arm.CubeInsertionGenerator``'s cube slots), ``(g_params, x) -> (x_drawn [B, ...],
        x_flipped [B, S, ...], logits [B, S])``: G's output with no gradient path to its
        choices, the same with choice ``i`` flipped, and each choice's logit (on when > 0).
        The generator step then descends each choice's local expectation, the mean over
        choices of ``σ·ℓ(on) + (1 - σ)·ℓ(off)`` with the per-example loss ℓ (Titsias &
        Lázaro-Gredilla 2015): a choice's logit gets the exact difference the loss makes
        with it on and off, where a straight-through slope sees none when P is flat around
        a satisfied prediction. It costs S more passes of C and P a step. The logged parts
        are those of ``x_drawn``. Not with the batch-level prices (identity, prior).

    Returns:
      ``CGenSteps``. The ``weights`` of each call are traced arguments: changing them does not
      recompile.
    """
    for name, k, ok in (("kind_g", kind_g, ("mse", "bce", "l1+l2")),
                        ("kind_c", kind_c, ("mse", "bce", "hinge")),
                        ("critic", critic, ("bce", "hinge"))):
        if k not in ok:
            raise ValueError(f"{name} must be one of {', '.join(ok)}; got {k!r}")
    if not r1_gamma >= 0:
        raise ValueError(f"r1_gamma must be >= 0, got {r1_gamma}")
    check_identity(identity_weight, identity_ratio)
    check_price("prior_weight", prior_weight)
    check_price("erase_weight", erase_weight)
    if prior_weight and not callable(prior):
        raise ValueError("prior_weight is set but no prior is given: pass prior=fn(x_cf)")
    if alternatives is not None and (identity_weight or prior_weight):
        raise ValueError("alternatives prices each example alone: the identity and prior "
                         "prices compare a batch; set identity_weight = prior_weight = 0")

    price_weights = {"price_identity": identity_weight, "price_prior": prior_weight,
                     "price_erase": erase_weight}

    def parts_of(g_params, c_params, p_params, batch) -> tuple[losses.LossParts, dict]:
        """The loss parts (``l_g`` with the weighted prices in it) and each price unweighted,
        those of nonzero weight only."""
        x = as_float(batch["x"])
        x_cf = g_apply(g_params, x)
        chex.assert_equal_shape((x, x_cf))
        d_g = jax.vmap(losses.d_g, in_axes=(0, 0, None))
        l_g = jnp.mean(d_g(x, x_cf, kind_g))
        if "x_ref" in batch:
            l_g = 0.5 * (l_g + jnp.mean(d_g(as_float(batch["x_ref"]), x_cf, kind_g)))
        prices = {}
        if identity_weight:
            prices["price_identity"] = losses.identity_hinge(x, x_cf, identity_ratio)
        if prior_weight:
            prices["price_prior"] = prior(x_cf)
        if erase_weight:
            prices["price_erase"] = jnp.mean(jax.vmap(losses.erased)(x, x_cf))
        for name, price in prices.items():
            l_g = l_g + price_weights[name] * price
        logits = c_apply(c_params, x_cf)
        l_c = jnp.mean(jax.vmap(losses.d_c, in_axes=(0, None, None))(logits, t_c, kind_c))
        if p_apply is None:
            l_p = jnp.zeros_like(l_g)
        else:
            l_p = jnp.mean(jax.vmap(losses.d_p)(p_apply(p_params, x_cf), batch["t_r"]))
        return losses.LossParts(l_g, l_c, l_p, jnp.zeros_like(l_g)), prices

    def per_example(x, x_ref, t_r, x_cf, c_params, p_params) -> dict:
        """Each example's unweighted parts ``l_g`` (its erase price in it), ``l_c``, ``l_p``
        [N] and ``price_erase`` where it is priced."""
        d_g = jax.vmap(losses.d_g, in_axes=(0, 0, None))
        l_g = d_g(x, x_cf, kind_g)
        if x_ref is not None:
            l_g = 0.5 * (l_g + d_g(x_ref, x_cf, kind_g))
        out = {}
        if erase_weight:
            out["price_erase"] = jax.vmap(losses.erased)(x, x_cf)
            l_g = l_g + erase_weight * out["price_erase"]
        logits = c_apply(c_params, x_cf)
        out["l_c"] = jax.vmap(losses.d_c, in_axes=(0, None, None))(logits, t_c, kind_c)
        out["l_p"] = (jnp.zeros_like(l_g) if p_apply is None
                      else jax.vmap(losses.d_p)(p_apply(p_params, x_cf), t_r))
        return {"l_g": l_g, **out}

    def local_expectation(g_params, c_params, p_params, batch, weights):
        """The objective ``alternatives`` gives (see above), and the drawn output's parts."""
        x = as_float(batch["x"])
        x_ref = as_float(batch["x_ref"]) if "x_ref" in batch else None
        t_r = batch.get("t_r")
        x_cf, x_flip, logits = alternatives(g_params, x)
        chex.assert_equal_shape((x, x_cf))
        n, s = logits.shape
        w_g, w_c, w_p = weights

        def loss(p):
            return w_g * p["l_g"] + w_c * p["l_c"] + w_p * p["l_p"]

        drawn = per_example(x, x_ref, t_r, x_cf, c_params, p_params)
        rep = lambda a: None if a is None else jnp.repeat(a, s, axis=0)  # noqa: E731
        flip = per_example(rep(x), rep(x_ref), rep(t_r), x_flip.reshape((n * s,) + x.shape[1:]),
                           c_params, p_params)
        l_d, l_f = loss(drawn)[:, None], loss(flip).reshape(n, s)
        on = logits > 0
        prob = jax.nn.sigmoid(logits)
        objective = jnp.mean(prob * jnp.where(on, l_d, l_f)
                             + (1.0 - prob) * jnp.where(on, l_f, l_d))
        means = {k: jnp.mean(v) for k, v in drawn.items()}
        parts = losses.weighted(losses.LossParts(means["l_g"], means["l_c"], means["l_p"],
                                                 jnp.zeros_like(means["l_g"])), weights)
        return objective, (parts, {k: v for k, v in means.items() if k.startswith("price_")})

    @jax.jit
    def generator_step(g_state: TrainState, batch, *, c_params, p_params=None,
                       weights: losses.Weights):
        def loss_fn(g_params):
            if alternatives is not None:
                return local_expectation(g_params, c_params, p_params, batch, weights)
            parts, prices = parts_of(g_params, c_params, p_params, batch)
            parts = losses.weighted(parts, weights)
            return parts.l_cgen, (parts, prices)

        (_, (parts, prices)), grads = jax.value_and_grad(loss_fn, has_aux=True)(
            g_state.params)
        return g_state.apply_gradients(grads=grads), parts._asdict() | prices

    @jax.jit
    def loss_parts(g_params, batch, *, c_params, p_params=None, weights: losses.Weights):
        parts, prices = parts_of(g_params, c_params, p_params, batch)
        return losses.weighted(parts, weights)._asdict() | prices

    @jax.jit
    def discriminator_step(c_state: TrainState, batch, key, *, g_params, x_real):
        x_orig = as_float(batch["x"])
        pos = jax.random.randint(key, (x_orig.shape[0],), 0, x_real.shape[0])
        x_pos = as_float(x_real[pos])
        x_fake = jax.lax.stop_gradient(g_apply(g_params, x_orig))

        def loss_fn(c_params):
            logits = c_apply(c_params, jnp.concatenate([x_pos, x_fake]))
            l_real, l_fake = logits[: len(x_pos)], logits[len(x_pos):]
            loss = critic_loss(l_real, l_fake, critic)
            if r1_gamma:
                loss = loss + 0.5 * r1_gamma * r1_penalty(c_apply, c_params, x_pos)
            return loss, (l_real, l_fake)

        (loss, (l_real, l_fake)), grads = jax.value_and_grad(loss_fn, has_aux=True)(
            c_state.params)
        acc = 0.5 * (jnp.mean(l_real[:, 0] > 0) + jnp.mean(l_fake[:, 0] <= 0))
        return c_state.apply_gradients(grads=grads), {
            "c_loss": loss, "c_acc": acc, "c_real": jnp.mean(jax.nn.sigmoid(l_real)),
            "c_fake": jnp.mean(jax.nn.sigmoid(l_fake))}

    return CGenSteps(generator_step, discriminator_step, loss_parts)


# train_cgen is 66 lines, 23 of them its docstring: the alternation's loop, one epoch of G then
# one of C a round, reads best whole.
def train_cgen(steps: CGenSteps, g_state: TrainState, c_state: TrainState, x_orig, x_real,
               key: jax.Array, *, rounds: int, weights: losses.Weights, batch_size: int,
               g_epochs: int = 1, c_epochs: int = 1, p_params=None, t_r=None,
               g_extra: dict | None = None, g_average: float | None = None,
               progress: bool = True, desc: str = "cGen") -> tuple[TrainState, TrainState, list]:
    """Alternate generator epochs (C and P frozen) and discriminator epochs (G frozen); every
    epoch is one ``train.fit``.

    Args:
      steps: from ``make_cgen_steps``.
      x_orig: the generator's inputs [N, H, W, C] (float in [0, 1] or uint8).
      x_real: real images [M, H, W, C]: the classifier's positives (target-class images, or
        real scenes for a realism critic); each discriminator step draws a batch of them.
      rounds: number of (generator epochs, discriminator epochs) rounds.
      weights: ``losses.classification_weights(α)`` or ``losses.regression_weights(α, β, γ)``.
      p_params, t_r: the frozen predictor's params and the goals [N, ...] (regression only).
      g_extra: more per-example arrays [N, ...] for the generator's batches, e.g.
        ``{"x_ref": G₀(x_orig)}`` (see ``make_cgen_steps``).
      g_average: if given, a decay d in [0, 1): the returned generator's params are the
        exponential average over rounds ``ḡ ← d·ḡ + (1 - d)·g`` of G's params after each
        round (started at the first round's), which damps the round-to-round swing of the
        game; the discriminator always trains against the current G.

    Returns:
      ``(g_state, c_state, history)``, history one dict per round with the generator's mean
      ``l_g, l_c, l_p, l_cgen`` (and the unweighted ``price_*`` of the steps' prices) and the
      discriminator's mean ``c_loss, c_acc, c_real, c_fake``.
    """
    weights = losses.check_weights(weights)
    check_images(x_orig, "train_cgen: x_orig", allow_uint8=True)
    check_images(x_real, "train_cgen: x_real", allow_uint8=True)
    if np.shape(x_orig)[1:] != np.shape(x_real)[1:]:
        raise ValueError(f"train_cgen: x_orig {np.shape(x_orig)[1:]} and x_real "
                         f"{np.shape(x_real)[1:]} must be images of one size")
    if (p_params is None) != (t_r is None):
        raise ValueError("train_cgen: pass both p_params and t_r (regression) or neither")
    if t_r is not None and (np.ndim(t_r) < 1 or len(t_r) != len(x_orig)
                            or not np.all(np.isfinite(t_r))):
        raise ValueError(f"train_cgen: t_r must be finite goals [N, ...] with N = "
                         f"{len(x_orig)}, got shape {np.shape(t_r)}")
    g_data = {"x": x_orig, **(g_extra or {})}
    if t_r is not None:
        g_data["t_r"] = np.asarray(t_r, np.float32)
    check_average(g_average)
    x_real = jnp.asarray(x_real)  # on the device once; each step gathers its batch there
    history, g_mean = [], None
    bar = tqdm(range(rounds), desc=desc, disable=not progress, leave=False)
    for _ in bar:
        key, g_key, c_key = jax.random.split(key, 3)
        g_step = functools.partial(steps.generator, c_params=c_state.params,
                                   p_params=p_params, weights=weights)
        g_state, g_hist = train.fit(g_step, g_state, g_data, g_key, epochs=g_epochs,
                                    batch_size=batch_size, progress=False)
        if g_average is not None:
            g_mean = g_state.params if g_mean is None else _ema(g_mean, g_state.params,
                                                                g_average)
        c_step = functools.partial(steps.discriminator, g_params=g_state.params, x_real=x_real)
        c_state, c_hist = train.fit(c_step, c_state, {"x": x_orig}, c_key, epochs=c_epochs,
                                    batch_size=batch_size, step_key=True, progress=False)
        rec = _mean_rows(g_hist) | _mean_rows(c_hist)
        history.append(rec)
        bar.set_postfix(l_c=f"{rec['l_c']:.3f}", l_g=f"{rec['l_g']:.4f}",
                        c_acc=f"{rec.get('c_acc', float('nan')):.2f}")
    if g_mean is not None:
        g_state = g_state.replace(params=g_mean)
    return g_state, c_state, history


def check_price(name: str, weight: float) -> None:
    """One-line ``ValueError`` unless a price's weight in ``L_g`` (``make_cgen_steps``) is a
    finite number >= 0 (a string, None, a bool or an array is refused the same way)."""
    if (isinstance(weight, bool) or not isinstance(weight, (int, float, np.number))
            or not (np.isfinite(weight) and weight >= 0)):
        raise ValueError(f"{name} must be a finite number >= 0, got {weight!r}")


def check_identity(identity_weight: float, identity_ratio: float) -> None:
    """One-line ``ValueError`` unless the identity price's weight (``make_cgen_steps``) is a
    finite number >= 0 and its ratio lies in (0, 1]."""
    check_price("identity_weight", identity_weight)
    if not 0 < identity_ratio <= 1:
        raise ValueError(f"identity_ratio must be in (0, 1], got {identity_ratio}")


def check_average(g_average: float | None) -> None:
    """One-line ``ValueError`` unless ``g_average`` (``train_cgen``) is None or a decay in
    [0, 1)."""
    if g_average is not None and not 0.0 <= g_average < 1.0:
        raise ValueError(f"g_average must be a decay in [0, 1) or None, got {g_average}")


@jax.jit
def _ema(mean, params, decay):
    return jax.tree.map(lambda m, p: decay * m + (1.0 - decay) * p, mean, params)


def _mean_rows(rows: list[dict]) -> dict:
    """Means of per-epoch history rows (``epoch`` dropped); empty when no epoch ran."""
    if not rows:
        return {}
    return {k: float(np.mean([r[k] for r in rows])) for k in rows[0] if k != "epoch"}


# ------------------------------------------- the improved game's class signals and prior
# The classification critic game keeps the class classifier frozen and enters it as the
# predictor p_apply (wanted output t_r), beside a real-vs-generated critic.


def code_prior(G, g_params, x_target) -> functools.partial:
    """The code prior of the improved game (``make_cgen_steps(prior=...)``): ``x' ->
    losses.code_prior_hinge(Enc(x'), bank, scale)``, which prices a counterfactual whose code
    under G's frozen encoder (Flax module ``G`` with an ``encode`` method, params ``g_params``)
    lies far from every real target's. The bank: the codes of the real targets ``x_target``;
    the scale: their median nearest-neighbour distance (``losses.code_scale``)."""
    bank = train.make_predict(G, method="encode")(g_params, x_target)
    scale = losses.code_scale(bank)
    if not (np.isfinite(scale) and scale > 0):
        raise ValueError(f"code_prior: the real targets' codes lie {scale} apart (duplicates or a "
                         f"collapsed encoder); pre-train G longer or set code_prior_weight=0")
    # g_params are closure constants of the jitted steps: no gradient reaches them
    return functools.partial(_code_prior, G, g_params, jnp.asarray(bank), scale)


def _code_prior(G, g_params, bank, scale, x_cf):
    return losses.code_prior_hinge(G.apply({"params": g_params}, x_cf, method="encode"), bank,
                                   scale)


@dataclasses.dataclass(frozen=True)
class ClassProbability:
    """``sigmoid(apply(params, x))``: the frozen class classifier's P(target), [B, 1], as the
    predictor output whose wanted value is 1 (hashable, like the apply it wraps)."""

    apply: Apply
    ensemble: bool = False  # params stacked on a leading axis: the members' mean

    def __call__(self, params, x):
        return _mean_over_members(lambda p: jax.nn.sigmoid(self.apply(p, x)), params,
                                  self.ensemble)


@dataclasses.dataclass(frozen=True)
class ClassShortfall:
    """``softplus(margin - apply(params, x))``: how far the frozen classifier's logit falls short
    of ``margin``, [B, 1], as the predictor output whose wanted value is 0."""

    apply: Apply
    margin: float
    ensemble: bool = False

    def __call__(self, params, x):
        return _mean_over_members(lambda p: jax.nn.softplus(self.margin - self.apply(p, x)),
                                  params, self.ensemble)


def _mean_over_members(fn, params, ensemble: bool):
    return jnp.mean(jax.vmap(fn)(params), axis=0) if ensemble else fn(params)
