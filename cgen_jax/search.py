"""Latent-space counterfactual search: the paper's Husky cGen, one optimisation per instance.

For one image ``x`` and one regression goal ``t_r`` the VAE latent ``z`` (started at the
encoder's mean, ``z0``) is optimised by gradient descent (optax, ``K`` steps in one
``lax.scan``) on

    L_cgen(z) = α·L_g(x, D(z)) + β·L_c(D(z)) + γ·L_p(P(D(z)), t_r)

with ``L_g = d_g`` (the distance to the original), ``L_c = d_c(critic(D(z)), 1)`` (how fake the
critic finds the decoded image) and ``L_p = d_p`` (the frozen predictor to the goal). Every
network enters as a plain JAX function ``(params, x) -> y`` and its params as an argument, so
nothing is trained but ``z``.

``single_search`` is written for one instance; ``batch_search`` is its ``jax.vmap`` over
(scenario, goal) pairs, jitted once per set of functions and config, with the weights
unbatched (its K steps in one ``lax.scan``, or on the CPU one jitted vmapped step per Python
iteration: ``SearchConfig.loop``); ``chunk_size`` runs it over chunks for batches that do
not fit, and
``shard=True`` spreads the batch axis over all local devices (``NamedSharding``). An instance
whose loss or gradient turns non-finite (or whose z leaves ``max_z_norm``) stops moving and is
flagged ``diverged``; it returns the best z seen while it was finite; vmapped instances share
no reduction, so it cannot spoil the others.

Example:
  >>> cfg = SearchConfig(steps=200)
  >>> out = batch_search(decode, critic, predict, params, xs, goals, keys, cfg=cfg,
  ...                    encode=encode)          # xs [B, H, W, C], goals [B, 5, 2], keys [B]
  >>> out.x_cf.shape, out.parts.l_p.shape       # ([B, H, W, C], [B])
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from cgen_jax import losses
from cgen_jax.data.common import check_images
from cgen_jax.io import OMIT_DEFAULT

Apply = Callable[..., jax.Array]


@dataclasses.dataclass(frozen=True)
class SearchConfig:
    """One latent search.

    Attributes:
      steps: optimisation steps K.
      lr: Adam's step size on z.
      alpha, beta, gamma: weights of L_g, L_c, L_p, each in [0, 1] (the paper: 0.8, 0.1, 0.1).
      kind_g: ``d_g``: "mse" (the paper), "l1+l2" or "bce".
      kind_c: ``d_c`` of the critic's logit against "real": "mse" (the paper), "bce", "hinge".
      init: "mean" (z0 = the encoder's mean; the key is unused) or "sample" (z0 = mean +
        init_scale · σ · ε, ε drawn with the key).
      init_scale: the spread of "sample".
      form: the counterfactual a latent stands for: "decode" (the paper: x' = D(z)) or
        "residual" (x' = clip(x + D(z) - D(z0), 0, 1): the decoded change applied to the
        original, so whatever the search does not change keeps the original's pixels,
        details the VAE blurs included; x' = x at the start).
      edit_colours: with "residual", RGB directions the edit is projected onto, pixel by
        pixel (least squares): e.g. ``(CONE - WALKWAY, BARRIER - WALKWAY)`` lets the search
        paint or erase obstacles but not move the deck. None: the edit is unconstrained.
      p_unit: L_p = d_p(P(x') / p_unit, t_r / p_unit): the unit the predictor's error is
        priced in (1: the predictor's own units, metres for the Husky controllers).
      converge_window: the search counts as converged when the loss changed by less than
        ``converge_rtol`` (relative) over its last ``converge_window`` steps (all of them
        when there are fewer).
      converge_rtol: see ``converge_window``.
      max_z_norm: a latent farther than this from the origin is flagged diverged.
      loop: how ``batch_search`` runs the K steps: "scan" (one ``lax.scan`` in one jitted
        call), "host" (a Python loop over one jitted, vmapped step; XLA:CPU runs the
        convolutions' input gradients about 2.5x slower inside a loop) or "auto" (host on
        the CPU, scan elsewhere). The same computation either way: results agree to float
        rounding (1e-5 relative), though a verification threshold can flip on a borderline
        counterfactual.
      precision: "float32", or "bfloat16": the networks run in bfloat16 (their weights and
        activations cast in each step; on GPUs the tensor cores' fast path), while z, Adam
        and the loss stay float32. The networks must compute in their inputs' dtype, as
        ``nets.apply_fn`` modules do. Its effect on the counterfactuals is measured in
        ``benchmarks/precision.py``.
    """

    steps: int = 200
    lr: float = 0.05
    alpha: float = 0.8
    beta: float = 0.1
    gamma: float = 0.1
    kind_g: str = "mse"
    kind_c: str = "mse"
    init: str = "mean"
    init_scale: float = 1.0
    form: str = "decode"
    edit_colours: tuple[tuple[float, float, float], ...] | None = None
    p_unit: float = 1.0
    converge_window: int = 20
    converge_rtol: float = 0.01
    max_z_norm: float = 100.0
    loop: str = "auto"
    precision: str = dataclasses.field(default="float32", metadata=OMIT_DEFAULT)

    def __post_init__(self):
        if self.steps < 1:
            raise ValueError(f"steps must be >= 1, got {self.steps}")
        if not self.lr > 0:
            raise ValueError(f"lr must be > 0, got {self.lr}")
        for name in ("alpha", "beta", "gamma"):
            losses.check_weight(name, getattr(self, name))
        if self.kind_g not in ("mse", "l1+l2", "bce"):
            raise ValueError(f"kind_g must be 'mse', 'l1+l2' or 'bce', got {self.kind_g!r}")
        if self.kind_c not in ("mse", "bce", "hinge"):
            raise ValueError(f"kind_c must be 'mse', 'bce' or 'hinge', got {self.kind_c!r}")
        if not self.p_unit > 0:
            raise ValueError(f"p_unit must be > 0, got {self.p_unit}")
        if self.form not in ("decode", "residual"):
            raise ValueError(f"form must be 'decode' or 'residual', got {self.form!r}")
        if self.edit_colours is not None and self.form != "residual":
            raise ValueError("edit_colours constrains the residual edit: set form='residual'")
        if self.init not in ("mean", "sample"):
            raise ValueError(f"init must be 'mean' or 'sample', got {self.init!r}")
        if self.converge_window < 1:
            raise ValueError(f"converge_window must be >= 1, got {self.converge_window}")
        if self.loop not in ("auto", "scan", "host"):
            raise ValueError(f"loop must be 'auto', 'scan' or 'host', got {self.loop!r}")
        if self.precision not in ("float32", "bfloat16"):
            raise ValueError(f"precision must be 'float32' or 'bfloat16', got "
                             f"{self.precision!r}")

    def resolved_loop(self, backend: str | None = None) -> str:
        """"scan" or "host": ``loop`` with "auto" resolved for ``backend`` (default: JAX's)."""
        if self.loop != "auto":
            return self.loop
        return "host" if (backend or jax.default_backend()) == "cpu" else "scan"

    @property
    def weights(self) -> losses.Weights:
        return losses.Weights(self.alpha, self.beta, self.gamma)


class SearchParams(NamedTuple):
    """The frozen networks' params: the VAE (encoder and decoder), the critic, the predictor."""

    generator: object
    critic: object
    predictor: object


class SearchResult(NamedTuple):
    """What one search returns (a leading batch axis from ``batch_search``).

    Attributes:
      x_cf: the counterfactual D(z) [H, W, C] at the lowest loss seen.
      z: that latent [L]; z0: the start [L].
      parts: ``LossParts`` (l_g, l_c, l_p, l_cgen) at ``z``; parts0: the same at ``z0``.
      trace: ``LossParts`` of [K] arrays, the loss parts before each step.
      prediction: P(x_cf) [..] (the predictor's output shape); prediction0: P(x), on the
        original (not on its reconstruction D(z0)).
      best_step: the step whose z is returned (K: the final z).
      converged: the loss settled (see ``SearchConfig.converge_window``).
      diverged: a loss or gradient turned non-finite, or |z| exceeded ``max_z_norm``.
      objective: what the search minimised, at ``z`` (for a space with a projection: of the
        projected z); objective0: the same at ``z0``; price: the space's own prices in it
        (0 in the latent space).
      restart: which of ``batch_search``'s restarts this is (0: the start z0);
      restart_objective: [R] every restart's final objective (inf: diverged).
    """

    x_cf: jax.Array
    z: jax.Array
    z0: jax.Array
    parts: losses.LossParts
    parts0: losses.LossParts
    trace: losses.LossParts
    prediction: jax.Array
    prediction0: jax.Array
    best_step: jax.Array
    converged: jax.Array
    diverged: jax.Array
    objective: jax.Array
    objective0: jax.Array
    price: jax.Array
    restart: jax.Array | None = None
    restart_objective: jax.Array | None = None


def _one(apply: Apply, params, x: jax.Array) -> jax.Array:
    """``apply`` on one instance (a batch of one inside, so any batched network works)."""
    return apply(params, x[None])[0]


def _net(apply: Apply, params, x: jax.Array, cfg: SearchConfig) -> jax.Array:
    """``_one`` at ``cfg.precision``: weights and input cast to it, the output to float32."""
    if cfg.precision == "float32":
        return _one(apply, params, x)
    low = jnp.dtype(cfg.precision)
    params = jax.tree.map(lambda a: a.astype(low) if jnp.issubdtype(a.dtype, jnp.floating)
                          else a, params)
    return _one(apply, params, x.astype(low)).astype(jnp.float32)


# ----------------------------------------------------------------------------- search spaces
@dataclasses.dataclass(frozen=True)
class LatentSpace:
    """The paper's search space: ``z`` a VAE latent, x' = D(z) (or the decoded change applied
    to the original: ``SearchConfig.form``), the critic in the objective.

    A search space is a hashable object with the methods below (``scenes.husky.space.SceneSpace``
    is the other one): ``start`` gives z0 (and what ``render`` needs besides z), ``render``
    maps z to the counterfactual image (``frac`` in [0, 1] is the search's progress, for
    spaces that anneal), ``price`` adds the space's own prices to the objective, and a space
    with ``has_hard`` also scores the *projected* z (``hard=True``): the best z and the
    result are then chosen and reported on that."""

    decode: Apply
    encode: Apply
    uses_critic = True  # the critic's L_c is part of the objective
    has_hard = False  # z is its own projection

    def image(self, x):
        return x

    def start(self, gen, x, key, jitter, cfg: SearchConfig):
        mean, logvar = jax.tree.map(lambda a: a[0], self.encode(gen, x[None]))
        z0 = mean + jitter * cfg.init_scale * jnp.exp(0.5 * logvar) * jax.random.normal(
            key, mean.shape, mean.dtype)
        base = _net(self.decode, gen, z0, cfg) if cfg.form == "residual" else None
        return z0, base

    def render(self, gen, x, z, base, frac, cfg: SearchConfig, hard: bool = False):
        x_cf = _net(self.decode, gen, z, cfg)
        if cfg.form == "residual":
            delta = x_cf - base
            if cfg.edit_colours is not None:
                basis = jnp.asarray(cfg.edit_colours, jnp.float32).T  # [C, K]
                delta = delta @ (basis @ jnp.linalg.pinv(basis))  # projector onto their span
            x_cf = jnp.clip(x + delta, 0.0, 1.0)
        return x_cf

    def price(self, gen, x, z, base, frac, hard: bool = False):
        return jnp.float32(0.0)


def as_space(decode, encode=None):
    """``decode`` itself when it is a search space, else ``LatentSpace(decode, encode)``."""
    if hasattr(decode, "start") and hasattr(decode, "render"):
        return decode
    if encode is None:
        raise ValueError("a latent search needs encode=(vae_params, x) -> (mean, logvar); or "
                         "pass a search space (e.g. scenes.husky.space.SceneSpace) as decode")
    return LatentSpace(decode, encode)


def _evaluate(space, critic: Apply, predict: Apply, params: SearchParams, cfg: SearchConfig,
              x, goal, aux, z, frac, hard: bool = False, with_critic: bool | None = None):
    """(objective, weighted ``LossParts``, price, x', P(x')) of ``z`` for one (x, goal).

    The objective is ``α·L_g + β·L_c + γ·L_p + price`` with L_c in it only for spaces that
    use the critic; ``parts.l_cgen`` is the paper's weighted sum, L_c included whenever the
    critic was evaluated (``with_critic``: default ``space.uses_critic``)."""
    with_critic = space.uses_critic if with_critic is None else with_critic
    x_cf = space.render(params.generator, x, z, aux, frac, cfg, hard)
    l_g = losses.d_g(space.image(x), x_cf, cfg.kind_g)
    l_c = (losses.d_c(_net(critic, params.critic, x_cf, cfg), 1.0, cfg.kind_c) if with_critic
           else jnp.float32(0.0))
    pred = _net(predict, params.predictor, x_cf, cfg)
    l_p = losses.d_p(jnp.reshape(pred, (-1,)) / cfg.p_unit, goal / cfg.p_unit)
    parts = losses.weighted(losses.LossParts(l_g, l_c, l_p, l_g), cfg.weights)
    price = space.price(params.generator, x, z, aux, frac, hard)
    if hasattr(space, "goal_terms"):  # e.g. the scene space's further views of the goal
        price = price + space.goal_terms(lambda im: _net(predict, params.predictor, im, cfg),
                                         params.generator, x, z, goal, frac, cfg, hard)
    critic_term = 0.0 if space.uses_critic else cfg.beta * parts.l_c
    return parts.l_cgen - critic_term + price, parts, price, x_cf, pred


def loss_parts(decode: Apply, critic: Apply, predict: Apply, params: SearchParams,
               x: jax.Array, goal: jax.Array, z: jax.Array, cfg: SearchConfig,
               base: jax.Array | None = None
               ) -> tuple[losses.LossParts, jax.Array, jax.Array]:
    """The weighted loss parts of latent ``z`` for one ``(x, goal)``; also the counterfactual
    x' (``cfg.form``; "residual" needs ``base = D(z0)``) and P(x')."""
    space = LatentSpace(decode, None)
    _, parts, _, x_cf, pred = _evaluate(space, critic, predict, params, cfg, x, goal, base, z,
                                        1.0)
    return parts, x_cf, pred


def single_search(decode, critic: Apply, predict: Apply, params: SearchParams,
                  x, goal: jax.Array, key: jax.Array, *, cfg: SearchConfig,
                  encode: Apply | None = None, jitter=None) -> SearchResult:
    """One counterfactual search. Pure; jit and vmap it (``batch_search`` does both).

    Args:
      decode: ``(generator_params, z [1, L]) -> images [1, H, W, C]`` in [0, 1] (with
        ``encode``: the latent space), or a search space (``LatentSpace``,
        ``scenes.husky.space.SceneSpace``; ``encode`` then unused).
      critic: ``(critic_params, images [1, H, W, C]) -> logits [1, 1]`` ("real" > 0).
      predict: the frozen controller ``(predictor_params, images [1, ...]) -> [1, ...]``.
      params: ``SearchParams``.
      x: the original image [H, W, C], float in [0, 1] (a scene space's instance: its
        ``SceneInstance``).
      goal: the regression goal t_r, any shape with as many elements as P's output.
      key: PRNG key (the start's draw: ``cfg.init == "sample"`` or ``jitter``).
      cfg: ``SearchConfig`` (its ``loop`` applies to ``batch_search``; this is one scan).
      encode: ``(generator_params, images [1, ...]) -> (mean [1, L], logvar [1, L])``.
      jitter: 0 (start at z0 as the space gives it) or 1 (a random start drawn with ``key``);
        default 1 when ``cfg.init == "sample"``, else 0. ``batch_search``'s restarts set it.

    Returns:
      ``SearchResult``.
    """
    space = as_space(decode, encode)
    jitter = _jitter(cfg) if jitter is None else jnp.float32(jitter)
    z0, goal, aux = _start(space, params, x, goal, key, jitter, cfg)
    step = functools.partial(_step, space, critic, predict, params, cfg, x, goal, aux)
    carry, trace = jax.lax.scan(step, _carry0(cfg, z0), jnp.arange(cfg.steps, dtype=jnp.int32))
    return _finish(space, critic, predict, params, cfg, x, goal, aux, z0, carry, trace)


def _jitter(cfg: SearchConfig):
    return jnp.float32(cfg.init == "sample")


# The search in three pure parts, so that ``batch_search`` can also drive the steps from the
# host (``SearchConfig.loop``): start (z0), one Adam step, the result.
def _start(space, params, x, goal, key, jitter, cfg: SearchConfig):
    z0, aux = space.start(params.generator, x, key, jitter, cfg)
    goal = jnp.reshape(goal, (-1,)).astype(jnp.float32)
    return z0, goal, aux


def _carry0(cfg: SearchConfig, z0):
    """(z, Adam state, best z, best objective, best step, diverged)."""
    return (z0, optax.adam(cfg.lr).init(z0), z0, jnp.float32(jnp.inf), jnp.int32(0),
            jnp.bool_(False))


def _where(c, a, b):
    return jax.tree.map(lambda u, v: jnp.where(c, u, v), a, b)


def _sq_norm(z) -> jax.Array:
    return sum(jnp.sum(jnp.square(a)) for a in jax.tree.leaves(z))


def _all_finite(tree) -> jax.Array:
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(a)) for a in jax.tree.leaves(tree)]))


def _step(space, critic, predict, params, cfg: SearchConfig, x, goal, aux, carry, i):
    frac = i.astype(jnp.float32) / max(cfg.steps - 1, 1)

    def value(z):
        obj, parts, _, _, _ = _evaluate(space, critic, predict, params, cfg, x, goal, aux, z,
                                        frac)
        return obj, parts

    z, opt_state, best_z, best_loss, best_step, bad = carry
    (loss, parts), g = jax.value_and_grad(value, has_aux=True)(z)
    finite = jnp.isfinite(loss) & _all_finite(g)
    score = loss
    if space.has_hard:  # choose on the projected z: what the result will be
        score = _evaluate(space, critic, predict, params, cfg, x, goal, aux, z, frac,
                          hard=True)[0]
    better = finite & ~bad & jnp.isfinite(score) & (score < best_loss)
    best_z = _where(better, z, best_z)
    best_loss = jnp.where(better, score, best_loss)
    best_step = jnp.where(better, i, best_step)
    g = jax.tree.map(lambda a: jnp.where(finite, a, 0.0), g)
    updates, new_opt = optax.adam(cfg.lr).update(g, opt_state, z)
    new_z = optax.apply_updates(z, updates)
    keep = finite & ~bad  # a diverged instance stops where it was last finite
    z = _where(keep, new_z, z)
    opt_state = _where(keep, new_opt, opt_state)
    bad = bad | ~finite | (jnp.sqrt(_sq_norm(z)) > cfg.max_z_norm)
    return (z, opt_state, best_z, best_loss, best_step, bad), parts


def _finish(space, critic, predict, params, cfg: SearchConfig, x, goal, aux, z0, carry,
            trace) -> SearchResult:
    hard = space.has_hard
    at = functools.partial(_evaluate, space, critic, predict, params, cfg, x, goal, aux,
                           frac=1.0, hard=hard, with_critic=True)
    z_end, _, best_z, best_loss, best_step, bad = carry
    end_obj = at(z=z_end)[0]
    take_end = jnp.isfinite(end_obj) & (end_obj < best_loss) & ~bad
    z = _where(take_end, z_end, best_z)
    best_step = jnp.where(take_end, cfg.steps, best_step)
    obj, parts, price, x_cf, pred = at(z=z)
    obj0, parts0, _, _, _ = at(z=z0)
    pred0 = _one(predict, params.predictor, space.image(x))  # the controller on the original
    w = min(cfg.converge_window, cfg.steps)
    last, before = trace.l_cgen[-1], trace.l_cgen[-w]
    converged = ~bad & (jnp.abs(before - last) <= cfg.converge_rtol * jnp.abs(before))
    return SearchResult(x_cf, z, z0, parts, parts0, trace, pred, pred0, best_step, converged,
                        bad, obj, obj0, price)


_FNS = ("space", "critic", "predict", "cfg")


@functools.partial(jax.jit, static_argnames=_FNS)
def _host_start(space, critic, predict, cfg, params, xs, goals, keys, jitter):
    z0, goals, aux = jax.vmap(lambda x, g, k, j: _start(space, params, x, g, k, j, cfg))(
        xs, goals, keys, jitter)
    return z0, goals, aux, jax.vmap(functools.partial(_carry0, cfg))(z0)


@functools.partial(jax.jit, static_argnames=_FNS)
def _host_step(space, critic, predict, cfg, params, xs, goals, aux, carry, i):
    return jax.vmap(lambda x, g, b, c: _step(space, critic, predict, params, cfg, x, g, b, c,
                                             i))(xs, goals, aux, carry)


@functools.partial(jax.jit, static_argnames=_FNS)
def _host_finish(space, critic, predict, cfg, params, xs, goals, aux, z0, carry, trace):
    return jax.vmap(lambda *a: _finish(space, critic, predict, params, cfg, *a))(
        xs, goals, aux, z0, carry, trace)


def _host_batch(space, critic, predict, cfg, params, xs, goals, keys, jitter):
    """The vmapped search with its steps driven from Python: one jitted call per step.
    XLA:CPU runs the input-gradient convolutions inside a while loop (``lax.scan``) about
    2.5x slower than the same step outside one (measured, benchmarks/RESULTS.md)."""
    fns = (space, critic, predict, cfg)
    z0, goals_flat, aux, carry = _host_start(*fns, params, xs, goals, keys, jitter)
    trace = []
    for i in range(cfg.steps):
        carry, parts = _host_step(*fns, params, xs, goals_flat, aux, carry, jnp.int32(i))
        trace.append(parts)
    trace = jax.tree.map(lambda *a: jnp.stack(a, 1), *trace)
    return _host_finish(*fns, params, xs, goals_flat, aux, z0, carry, trace)


@functools.partial(jax.jit, static_argnames=("space", "critic", "predict", "cfg",
                                             "chunk_size"))
def _batch(space, critic, predict, cfg, chunk_size, params, xs, goals, keys, jitter):
    def one(x, goal, key, j):
        return single_search(space, critic, predict, params, x, goal, key, cfg=cfg, jitter=j)

    if chunk_size is None:
        return jax.vmap(one)(xs, goals, keys, jitter)
    return jax.lax.map(lambda a: one(*a), (xs, goals, keys, jitter), batch_size=chunk_size)


def check_inputs(xs, goals, n_outputs: int | None = None) -> None:
    """One-line ``ValueError`` unless ``xs`` is a finite image batch [B, H, W, C] in [0, 1] and
    ``goals`` [B, ...] are finite (with ``n_outputs`` elements each, when given)."""
    check_images(xs)
    xs_np, goals_np = np.asarray(xs), np.asarray(goals)
    if goals_np.ndim < 1 or goals_np.shape[0] != xs_np.shape[0]:
        raise ValueError(f"goals must be [B, ...] with B = {xs_np.shape[0]} (one per image), "
                         f"got shape {goals_np.shape}")
    if not np.all(np.isfinite(goals_np)):
        raise ValueError("goals contain NaN or inf")
    per = int(np.prod(goals_np.shape[1:]))
    if n_outputs is not None and per != n_outputs:
        raise ValueError(f"each goal has {per} elements, the predictor outputs {n_outputs}; "
                         "pass goals [B, 5, 2] or [B, 10] for the Husky controllers")


def _repeat(tree, n: int):
    return jax.tree.map(lambda a: jnp.repeat(jnp.asarray(a), n, 0), tree)


def _pad(tree, pad: int):
    return jax.tree.map(lambda a: jnp.concatenate([a, jnp.repeat(a[-1:], pad, 0)]), tree)


# batch_search is 63 lines, 23 of them its docstring: the argument checks and the choice of
# vmap, lax.map chunks or a mesh, each a few lines.
def batch_search(decode, critic: Apply, predict: Apply, params: SearchParams, xs,
                 goals, keys: jax.Array, *, cfg: SearchConfig, encode: Apply | None = None,
                 chunk_size: int | None = None, shard: bool = False,
                 restarts: int = 1, select: bool = True) -> SearchResult:
    """``single_search`` over a batch of (image, goal) pairs: ``jax.vmap``, jitted once per
    functions / config / chunk size (the functions must be hashable, e.g. ``nets.apply_fn``;
    pass the same objects on every call and a second call of the same shapes does not
    recompile). Params are shared, not batched.

    Args:
      decode: a decoder with ``encode`` (the latent space) or a search space (see
        ``single_search``).
      xs: images [B, H, W, C] float in [0, 1] (a scene space: a batch of its instances);
        goals: [B, ...]; keys: [B] PRNG keys.
      chunk_size: run as ``lax.map`` over chunks of this many searches (peak memory of one
        chunk) instead of one vmap over all of them.
      shard: split the batch axis over all local devices (``NamedSharding``; the batch is
        padded to a multiple of the device count and the padding dropped from the result).
      restarts: searches per instance, batched with the instances: the first from the
        space's z0, the others from random starts (each instance's key split); the one with
        the lowest final objective is returned (``SearchResult.restart`` says which).
      select: False returns every restart instead (batch B·R, instance-major), e.g. for a
        caller that verifies each one.

    Returns:
      ``SearchResult`` with a leading batch axis B.
    """
    space = as_space(decode, encode)
    if hasattr(space, "check"):
        space.check(xs)
    images = space.image(xs)
    n_out = None
    if np.ndim(images) == 4:
        try:
            n_out = jax.eval_shape(predict, params.predictor, jax.ShapeDtypeStruct(
                (1, *np.shape(images)[1:]), jnp.float32))
        except (ValueError, TypeError) as e:
            first = (str(e).strip().splitlines() or [type(e).__name__])[0][:160]
            raise ValueError(f"images {tuple(np.shape(images)[1:])} do not fit the predictor "
                             f"({first}); resize them to the networks' input") from None
    check_inputs(images, goals, None if n_out is None else int(np.prod(n_out.shape[1:])))
    b = len(images)
    if len(keys) != b:
        raise ValueError(f"need one key per instance: {b} images, {len(keys)} keys")
    if chunk_size is not None and chunk_size < 1:
        raise ValueError(f"chunk_size must be a positive integer, got {chunk_size}")
    if not (isinstance(restarts, (int, np.integer)) and restarts >= 1):
        raise ValueError(f"restarts must be a positive integer, got {restarts!r}")
    xs = jax.tree.map(lambda a: jnp.asarray(a, jnp.float32) if jnp.issubdtype(
        jnp.asarray(a).dtype, jnp.floating) else jnp.asarray(a), xs)
    goals = jnp.asarray(goals, jnp.float32)
    jitter = jnp.full((b,), _jitter(cfg))
    if restarts > 1:  # instance-major: search b·R + r is restart r of instance b
        keys = jax.vmap(lambda k: jax.random.split(k, restarts))(keys)
        keys = keys.reshape((-1,) + keys.shape[2:])
        xs, goals = _repeat(xs, restarts), _repeat(goals, restarts)
        jitter = jnp.tile(jnp.arange(restarts) > 0, b).astype(jnp.float32)
        jitter = jnp.maximum(jitter, _jitter(cfg))
    out = _sharded(space, critic, predict, cfg, chunk_size, params, xs, goals, keys, jitter,
                   shard)
    if restarts == 1 or not select:
        return out
    return best_restart(out, restarts)


def best_restart(out: SearchResult, restarts: int) -> SearchResult:
    """Per instance, the restart with the lowest finite objective (``out``'s batch is
    instance-major, ``restarts`` searches an instance)."""
    obj = jnp.where(jnp.isfinite(out.objective) & ~out.diverged, out.objective, jnp.inf)
    obj = obj.reshape(-1, restarts)
    pick = jnp.argmin(obj, 1)
    rows = jnp.arange(obj.shape[0]) * restarts + pick
    best = jax.tree.map(lambda a: a[rows], out)
    return best._replace(restart=pick.astype(jnp.int32),
                         restart_objective=obj)


def _sharded(space, critic, predict, cfg, chunk_size, params, xs, goals, keys, jitter, shard):
    if not shard:
        return _run(space, critic, predict, cfg, chunk_size, params, xs, goals, keys, jitter)
    n = len(goals)
    devices = jax.local_devices()
    pad = -n % len(devices)
    if pad:
        xs, goals, keys, jitter = _pad((xs, goals, keys, jitter), pad)
    mesh = Mesh(np.asarray(devices), ("batch",))
    batched = NamedSharding(mesh, PartitionSpec("batch"))
    xs, goals, keys, jitter = jax.device_put((xs, goals, keys, jitter), batched)
    params = jax.device_put(params, NamedSharding(mesh, PartitionSpec()))
    out = _run(space, critic, predict, cfg, chunk_size, params, xs, goals, keys, jitter)
    return jax.tree.map(lambda a: a[:n], out) if pad else out


def _run(space, critic, predict, cfg, chunk_size, params, xs, goals, keys, jitter):
    if cfg.resolved_loop() == "scan":
        return _batch(space, critic, predict, cfg, chunk_size, params, xs, goals, keys,
                      jitter)
    fns = (space, critic, predict, cfg)
    b = len(goals)
    if chunk_size is None or chunk_size >= b:
        return _host_batch(*fns, params, xs, goals, keys, jitter)
    pad = -b % chunk_size  # one chunk shape: one compilation
    if pad:
        xs, goals, keys, jitter = _pad((xs, goals, keys, jitter), pad)
    cut = lambda t, i: jax.tree.map(lambda a: a[i:i + chunk_size], t)  # noqa: E731
    outs = [_host_batch(*fns, params, *cut((xs, goals, keys, jitter), i))
            for i in range(0, b + pad, chunk_size)]
    return jax.tree.map(lambda *a: jnp.concatenate(a)[:b], *outs)


class RandomResult(NamedTuple):
    """What ``random_search`` returns, per instance and budget (leading axes
    [B, N_budgets, keep], best first): the best ``keep`` z among the first ``budget`` draws,
    their (projected) objectives and the draws' indices (-1 and inf where fewer draws were
    finite); ``evaluations`` [N_budgets] the controller evaluations a budget spent per
    instance."""

    z: object
    objective: jax.Array
    index: jax.Array
    evaluations: np.ndarray


def no_critic(params, images):
    """A critic that cannot tell real from generated (logit 0 for every frame): L_c when
    there is no critic (a scene search only reports it), or when a score does not use it."""
    return jnp.zeros((images.shape[0], 1), images.dtype)


def objective_score(space, critic: Apply, predict: Apply, params: SearchParams,
                    cfg: SearchConfig, x, goal, aux, z) -> jax.Array:
    """A random draw's score by default: the objective the gradient search minimises
    (projected where the space projects). Any function of this signature (module level, so
    it hashes as a static argument) may score ``random_search``'s draws instead; lower is
    better, inf refuses the draw."""
    return _evaluate(space, critic, predict, params, cfg, x, goal, aux, z, 1.0,
                     hard=space.has_hard)[0]


@functools.partial(jax.jit, static_argnames=("space", "critic", "predict", "cfg", "budgets",
                                             "keep", "score"))
def _random(space, critic, predict, cfg, budgets, keep, score, params, xs, goals, keys):
    def one(x, goal, key):
        goal = jnp.reshape(goal, (-1,)).astype(jnp.float32)

        def body(carry, k_i):
            best_z, best, best_i, i = carry  # the `keep` best so far, unordered
            z, aux = space.start(params.generator, x, k_i, jnp.float32(1.0), cfg)
            obj = score(space, critic, predict, params, cfg, x, goal, aux, z)
            worst = jnp.argmax(best)
            slot = (jnp.arange(keep) == worst) & jnp.isfinite(obj) & (obj < best[worst])
            put = lambda a, v: jnp.where(  # noqa: E731
                slot.reshape((keep,) + (1,) * (a.ndim - 1)), v[None], a)
            return ((jax.tree.map(put, best_z, z), jnp.where(slot, obj, best),
                     jnp.where(slot, i, best_i), i + 1), None)

        z0, _ = space.start(params.generator, x, key, jnp.float32(0.0), cfg)
        carry = (jax.tree.map(lambda a: jnp.repeat(a[None], keep, 0), z0),
                 jnp.full((keep,), jnp.inf, jnp.float32), jnp.full((keep,), -1, jnp.int32),
                 jnp.int32(0))
        out, prev = [], 0
        for k_b, b in zip(jax.random.split(key, len(budgets)), budgets):
            carry, _ = jax.lax.scan(body, carry, jax.random.split(k_b, b - prev))
            order = jnp.argsort(carry[1])  # best first
            out.append(jax.tree.map(lambda a: a[order], carry[:3]))
            prev = b
        return jax.tree.map(lambda *a: jnp.stack(a), *out)

    return jax.vmap(one)(xs, goals, keys)


def random_search(decode, critic: Apply, predict: Apply, params: SearchParams, xs, goals,
                  keys: jax.Array, *, cfg: SearchConfig, budgets, encode: Apply | None = None,
                  evaluations_per_draw: int = 1, chunk_size: int | None = None,
                  keep: int = 1, score=objective_score) -> RandomResult:
    """The black-box baseline at a given budget: for each instance, ``max(budgets)`` draws of
    the space's random start (a scene space: random local edits of the deck), each scored by
    the same objective the gradient search minimises (projected where the space projects),
    the best kept; the best among the first ``b`` draws is reported for every ``b`` in
    ``budgets`` (one pass). ``evaluations_per_draw``: controller evaluations a draw costs
    (for the ``evaluations`` field). ``chunk_size``: instances at a time (memory).
    ``keep``: how many of the best draws to return per budget (e.g. as many as a gradient
    search's restarts, for the same number of verifying rollouts). ``score``: what ranks the
    draws (``objective_score``'s signature; e.g. a closed-loop drive of the deck, with
    ``evaluations_per_draw`` its controller passes)."""
    space = as_space(decode, encode)
    if hasattr(space, "check"):
        space.check(xs)
    budgets = tuple(sorted({int(b) for b in budgets}))
    if not budgets or budgets[0] < 1:
        raise ValueError(f"budgets must be positive draw counts, got {budgets}")
    goals = jnp.asarray(goals, jnp.float32)
    b = len(goals)
    size = b if chunk_size is None else chunk_size
    outs = []
    for i in range(0, b, size):
        cut = lambda t: jax.tree.map(lambda a: a[i:i + size], t)  # noqa: E731
        part = (cut(xs), goals[i:i + size], keys[i:i + size])
        m = len(part[1])
        if m < size:
            part = _pad(part, size - m)
        outs.append(jax.tree.map(lambda a: a[:m], _random(space, critic, predict, cfg,
                                                          budgets, keep, score, params,
                                                          *part)))
    z, obj, idx = jax.tree.map(lambda *a: jnp.concatenate(a), *outs)
    return RandomResult(z, obj, idx, np.asarray(budgets) * evaluations_per_draw)


def pairs(n_scenes: int, goals) -> tuple[np.ndarray, jax.Array]:
    """Every (scenario, goal) pair, scenario-major: (scene index [S·G], goals [S·G, ...]).
    ``goals`` is [G, ...]; instance ``s·G + g`` is scene ``s`` with goal ``g``."""
    goals = jnp.asarray(goals)
    g = goals.shape[0]
    return (np.repeat(np.arange(n_scenes), g),
            jnp.tile(goals, (n_scenes,) + (1,) * (goals.ndim - 1)))
