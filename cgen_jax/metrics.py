"""Counterfactual quality metrics; each reduces over a batch ``[N, H, W, C]`` to a float.

Conventions: ``x`` are originals, ``x_cf`` their counterfactuals, both float32 in [0, 1].
Per-image values are averaged over the N images.
"""

from __future__ import annotations

import time
from typing import Callable

import jax
import numpy as np


def _flat(a) -> np.ndarray:
    a = np.asarray(a, np.float64)
    return a.reshape(len(a), -1)


def validity(pred_labels, target_label: int) -> float:
    """Share of counterfactuals the independent oracle assigns to the target class:
    mean_n [oracle(x'_n) == t]."""
    return float(np.mean(np.asarray(pred_labels) == target_label))


def proximity_l1(x, x_cf) -> float:
    """Per-pixel mean absolute change, averaged over images: mean_n (1/D) Σ_i |x'_ni - x_ni|."""
    return float(np.mean(np.abs(_flat(x_cf) - _flat(x))))


def proximity_l2(x, x_cf) -> float:
    """Euclidean distance per image (a sum over pixels, not a mean), averaged over images:
    mean_n sqrt(Σ_i (x'_ni - x_ni)²)."""
    return float(np.mean(np.linalg.norm(_flat(x_cf) - _flat(x), axis=1)))


def sparsity(x, x_cf, tol: float = 0.1) -> float:
    """Share of pixel values changed by more than ``tol`` (an L0 rate; lower = sparser):
    mean_n (1/D) Σ_i [|x'_ni - x_ni| > tol]."""
    return float(np.mean(np.abs(_flat(x_cf) - _flat(x)) > tol))


def im1(x_cf, recon_target, recon_original, eps: float = 1e-8) -> float:
    """IM1 of Van Looveren & Klaise (2019), lower = more like the target class:
    mean_n ||x'_n - AE_t(x'_n)||²₂ / (||x'_n - AE_o(x'_n)||²₂ + ε),
    with AE_t / AE_o autoencoders trained on the target / original class only.

    Args:
      x_cf: counterfactuals [N, ...].
      recon_target: AE_t(x_cf), same shape.
      recon_original: AE_o(x_cf), same shape.
    """
    num = np.sum((_flat(x_cf) - _flat(recon_target)) ** 2, axis=1)
    den = np.sum((_flat(x_cf) - _flat(recon_original)) ** 2, axis=1) + eps
    return float(np.mean(num / den))


def im2(x_cf, recon_target, recon_all, eps: float = 1e-8) -> float:
    """IM2 of Van Looveren & Klaise (2019), lower = more realistic for the target class:
    mean_n ||AE_t(x'_n) - AE(x'_n)||²₂ / (||x'_n||₁ + ε),
    with AE trained on all classes."""
    num = np.sum((_flat(recon_target) - _flat(recon_all)) ** 2, axis=1)
    den = np.sum(np.abs(_flat(x_cf)), axis=1) + eps
    return float(np.mean(num / den))


def mean_pairwise_l2(a, b, *, n_pairs: int = 2000, seed: int = 0) -> float:
    """Mean Euclidean distance between random pairs (a_i, b_j): the reference scale for
    ``proximity_l2`` (e.g. random zeros vs random eights)."""
    rng = np.random.default_rng(seed)
    i = rng.integers(0, len(a), n_pairs)
    j = rng.integers(0, len(b), n_pairs)
    return float(np.mean(np.linalg.norm(_flat(a)[i] - _flat(b)[j], axis=1)))


def ms_per_item(fn: Callable, x, *, repeats: int = 5) -> float:
    """Wall-clock milliseconds per item of ``fn(x)`` (x: [N, ...]), after one warm-up call
    (compilation excluded), best of ``repeats``, waiting on the result each time."""
    jax.block_until_ready(fn(x))
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(x))
        best = min(best, time.perf_counter() - t0)
    return 1000.0 * best / len(x)
