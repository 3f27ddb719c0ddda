"""Robustness measures of a controller's predictor (the paper's Section on robustness analysis).

The noise baseline (the paper's): for a scenario ``x``, a noise draw ``μ`` and a grid of gains
``η``, the prediction change ``Δ(η) = ‖P(x) − P(x + η·μ)‖²``; the critical gain ``η*`` is the
smallest gain on the grid with ``Δ(η) > ε`` (``inf`` when none on the grid exceeds it). Written
for one (scenario, draw) and vmapped over scenarios × draws, params shared.

Choices the paper leaves open, and taken here (``NoiseConfig``): Gaussian noise
``μ ~ N(0, I)`` per pixel and channel; ``x + η·μ`` clipped to [0, 1] (an image stays an
image); ``‖·‖²`` the sum of squares over the predictor's outputs (the ten coordinates, metres²);
ε = 0.1; gains on an even grid; several draws per scenario.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from cgen_jax.data.common import check_images


@dataclasses.dataclass(frozen=True)
class NoiseConfig:
    """The noise baseline's grid and threshold.

    Attributes:
      epsilon: the prediction change (sum of squares over outputs) that counts as broken.
      max_eta: the largest gain on the grid; n_etas: grid points over [0, max_eta].
      draws: noise draws per scenario.
      clip: clip ``x + η·μ`` to [0, 1].
      reduce: "sum" (‖·‖², the paper's norm) or "mean" of the squared output changes.
    """

    epsilon: float = 0.1
    max_eta: float = 0.5
    n_etas: int = 51
    draws: int = 8
    clip: bool = True
    reduce: str = "sum"

    def __post_init__(self):
        if not self.epsilon > 0 or not self.max_eta > 0:
            raise ValueError("epsilon and max_eta must be > 0")
        if self.n_etas < 2 or self.draws < 1:
            raise ValueError("n_etas must be >= 2 and draws >= 1")
        if self.reduce not in ("sum", "mean"):
            raise ValueError(f"reduce must be 'sum' or 'mean', got {self.reduce!r}")

    @property
    def etas(self) -> np.ndarray:
        return np.linspace(0.0, self.max_eta, self.n_etas, dtype=np.float32)


class NoiseResult(NamedTuple):
    """``eta_star`` [S, D] (inf: never exceeded on the grid) and ``delta`` [S, D, E], the
    prediction change at every gain."""

    eta_star: jax.Array
    delta: jax.Array


def critical_gain(predict: Callable, params, x: jax.Array, key: jax.Array, cfg: NoiseConfig
                  ) -> tuple[jax.Array, jax.Array]:
    """η* and Δ(η) [E] for one image ``x`` [H, W, C] and one noise draw (from ``key``)."""
    etas = jnp.asarray(cfg.etas)
    mu = jax.random.normal(key, x.shape, x.dtype)
    noisy = x[None] + etas[:, None, None, None] * mu[None]
    if cfg.clip:
        noisy = jnp.clip(noisy, 0.0, 1.0)
    p0 = predict(params, x[None])
    sq = (predict(params, noisy) - p0) ** 2
    sq = sq.reshape(len(etas), -1)
    delta = jnp.sum(sq, -1) if cfg.reduce == "sum" else jnp.mean(sq, -1)
    over = delta > cfg.epsilon
    eta_star = jnp.where(jnp.any(over), etas[jnp.argmax(over)], jnp.inf)
    return eta_star, delta


@functools.partial(jax.jit, static_argnames=("predict", "cfg"))
def _noise(predict, cfg, params, xs, keys):
    per_draw = jax.vmap(critical_gain, in_axes=(None, None, None, 0, None))
    return jax.vmap(per_draw, in_axes=(None, None, 0, 0, None))(predict, params, xs, keys, cfg)


def noise_baseline(predict: Callable, params, xs, key: jax.Array,
                   cfg: NoiseConfig = NoiseConfig()) -> NoiseResult:
    """The critical gains of one predictor over scenarios ``xs`` [S, H, W, C] (float in
    [0, 1]) × ``cfg.draws`` noise draws, in one jitted vmap (``predict`` hashable, e.g.
    ``predictors.apply_fn``). The draws' keys come from ``key``, one per (scenario, draw):
    pass the same key to compare controllers on the same noise."""
    check_images(xs, "scenarios")
    xs = np.asarray(xs)
    keys = jax.random.split(key, (len(xs), cfg.draws))
    eta, delta = _noise(predict, cfg, params, jnp.asarray(xs, jnp.float32), keys)
    return NoiseResult(eta, delta)


# ----------------------------------------------------------------------------- counterfactual
class SweepResult(NamedTuple):
    """A counterfactual sweep of one controller over scenarios × goals, every field [S, G, ...]:
    the loss parts at the end of each search (``l_cgen`` weighted, the parts raw), the
    counterfactuals, the controller's output on them and on the originals, and the flags."""

    l_cgen: jax.Array
    l_g: jax.Array
    l_c: jax.Array
    l_p: jax.Array
    x_cf: jax.Array
    prediction: jax.Array
    prediction0: jax.Array
    converged: jax.Array
    diverged: jax.Array


def cf_sweep(decode: Callable, critic: Callable, predict: Callable, params, xs, goals,
             key: jax.Array, *, cfg, encode: Callable, chunk_size: int | None = None,
             shard: bool = False) -> SweepResult:
    """The counterfactual robustness measure of one controller: a latent search for every
    (scenario, goal) pair in one ``search.batch_search`` call (vmapped; ``chunk_size`` /
    ``shard`` as there).

    Args:
      params: ``search.SearchParams`` (the shared VAE and critic, this controller's params).
      xs: scenarios [S, H, W, C] float in [0, 1]; goals: [G, 5, 2]; cfg: ``SearchConfig``.
    Returns:
      ``SweepResult`` with leading axes [S, G]; the paper's per-controller number is the mean
      of ``l_cgen``.
    """
    from cgen_jax import search  # the search module imports nothing from here

    s, g = len(xs), len(goals)
    idx, pair_goals = search.pairs(s, goals)
    keys = jax.random.split(key, s * g)
    out = search.batch_search(decode, critic, predict, params, np.asarray(xs)[idx],
                              pair_goals, keys, cfg=cfg, encode=encode, chunk_size=chunk_size,
                              shard=shard)
    grid = lambda a: jnp.reshape(a, (s, g) + a.shape[1:])  # noqa: E731
    return SweepResult(grid(out.parts.l_cgen), grid(out.parts.l_g), grid(out.parts.l_c),
                       grid(out.parts.l_p), grid(out.x_cf), grid(out.prediction),
                       grid(out.prediction0), grid(out.converged), grid(out.diverged))
