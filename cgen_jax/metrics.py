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
    return float(np.mean(im1_per_image(x_cf, recon_target, recon_original, eps)))


def im2(x_cf, recon_target, recon_all, eps: float = 1e-8) -> float:
    """IM2 of Van Looveren & Klaise (2019), lower = more realistic for the target class:
    mean_n ||AE_t(x'_n) - AE(x'_n)||²₂ / (||x'_n||₁ + ε),
    with AE trained on all classes."""
    return float(np.mean(im2_per_image(x_cf, recon_target, recon_all, eps)))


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


# ----------------------------------------------------------------------------- identity, collapse


def _pairwise_sq(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Squared Euclidean distances [len(a), len(b)] of flattened rows."""
    a, b = _flat(a), _flat(b)
    return np.maximum((a**2).sum(1)[:, None] + (b**2).sum(1)[None] - 2.0 * a @ b.T, 0.0)


def identity_retrieval(x, x_cf) -> float:
    """Retrieval@1 of identity: the share of counterfactuals whose nearest original (Euclidean,
    among all ``x`` evaluated) is their own, mean_n [argmin_m ||x'_n - x_m|| == n].

    Pass pixels, or latents / features of both (e.g. an autoencoder's encoder) for the same
    measure in that space. 1.0: every edit keeps who it was; 1/N: no identity left.
    """
    hits, chunk = 0, 1024  # rows at a time: memory chunk x N, not N x N
    for i in range(0, len(x_cf), chunk):
        d = _pairwise_sq(x_cf[i:i + chunk], x)
        hits += int(np.sum(np.argmin(d, axis=1) == np.arange(i, i + len(d))))
    return hits / len(x_cf)


def residual_universality(x_cf, x_recon) -> float:
    """How much every counterfactual carries one and the same edit:
    ||mean_n Δ_n||² / mean_n ||Δ_n||², Δ_n = x'_n - G₀(x_n) (``x_recon`` = G₀(x), the
    pre-trained autoencoder's reconstruction, so that its blur is not counted as an edit).

    1.0: one pattern pasted on every input (collapse); near 0: edits that differ per input.
    """
    delta = _flat(x_cf) - _flat(x_recon)
    den = float(np.mean(np.sum(delta**2, axis=1)))
    return float(np.sum(delta.mean(0) ** 2) / den) if den > 0 else 0.0


def core_universality(x_cf, x_recon, share: float = 0.25) -> float:
    """``residual_universality`` within the ``share`` of the image's values (pixels x channels)
    where the mean edit is strongest: how much one pattern the edit is where it edits most.

    The whole-image number can be brought under its line by edits that differ per input away
    from the attribute (hair, background) while the attribute itself is one pattern; this one
    cannot (a glasses run measured 0.50 over the image, 0.72 here)."""
    if not 0 < share <= 1:
        raise ValueError(f"share must be in (0, 1], got {share}")
    x_cf, x_recon = _flat(x_cf), _flat(x_recon)
    mean = (x_cf - x_recon).mean(0)
    core = np.argsort(-(mean**2), kind="stable")[: max(1, int(round(share * mean.size)))]
    return residual_universality(x_cf[:, core], x_recon[:, core])


def mean_residual(x_cf, x_recon) -> np.ndarray:
    """mean_n (x'_n - G₀(x_n)), the shared part of the edits, shaped like one image."""
    return (np.asarray(x_cf, np.float64) - np.asarray(x_recon, np.float64)).mean(0)


def diversity(x, x_cf, *, n_pairs: int = 2000, seed: int = 0) -> float:
    """Mean pairwise distance among counterfactuals over that among their originals (same
    random pairs): near 1 keeps the inputs' variety, near 0 maps them all to one image."""
    rng = np.random.default_rng(seed)
    i, j = rng.integers(0, len(x), n_pairs), rng.integers(0, len(x), n_pairs)
    keep = i != j
    i, j = i[keep], j[keep]
    num = np.linalg.norm(_flat(x_cf)[i] - _flat(x_cf)[j], axis=1).mean()
    den = np.linalg.norm(_flat(x)[i] - _flat(x)[j], axis=1).mean()
    return float(num / den) if den > 0 else 0.0


def hole_counts(x, *, threshold: float = 0.5, min_area: int = 2) -> np.ndarray:
    """Holes of each grey-level image [N, H, W, 1], a judge of stroke shape that learns nothing:
    the image thresholded at ``threshold``, the background's 4-connected components that touch
    no border and cover at least ``min_area`` pixels. A drawn 0 has one, an 8 two; a filled
    blob none. Returns int [N]."""
    from scipy import ndimage  # noqa: PLC0415 (only the MNIST runs need it)
    x = np.asarray(x)
    if x.ndim != 4 or x.shape[-1] != 1:
        raise ValueError(f"hole_counts takes grey images [N, H, W, 1], got shape {x.shape}")
    out = np.zeros(len(x), np.int64)
    for n, img in enumerate(x[..., 0] < threshold):
        lab, k = ndimage.label(img)
        hole = np.bincount(lab.ravel(), minlength=k + 1) >= min_area  # by label; 0: stroke
        hole[0] = False
        hole[np.concatenate([lab[0], lab[-1], lab[:, 0], lab[:, -1]])] = False
        out[n] = hole.sum()
    return out


def hole_shares(x, **kw) -> dict:
    """The share of images with 0, 1, 2 and 3 or more holes (``hole_counts``)."""
    h = hole_counts(x, **kw)
    return {"0": float(np.mean(h == 0)), "1": float(np.mean(h == 1)),
            "2": float(np.mean(h == 2)), "3+": float(np.mean(h >= 3))}


def stroke_kept(x, x_cf, *, threshold: float = 0.5) -> float:
    """mean_n |S(x_n) ∩ S(x'_n)| / |S(x_n)|, S the pixels above ``threshold``: how much of each
    original's stroke (a zero's outline) the counterfactual still draws; 1 where nothing was
    erased, whatever was added (0 for an original with no stroke): ``outline_kept`` with no
    tolerance, averaged. Images [N, H, W, 1]."""
    return float(outline_kept(x, x_cf, tol_px=0, threshold=threshold).mean())


def outline_kept(x, x_cf, *, tol_px: int = 1, threshold: float = 0.5) -> np.ndarray:
    """Per image [N]: the share of the original's stroke pixels (above ``threshold``) that lie
    within ``tol_px`` pixels (8-neighbourhood) of a stroke pixel of the counterfactual: is the
    zero's outline still drawn where it was, up to the 1-px moves and thinning that
    ``stroke_kept`` counts as erased (a boundary match with a tolerance); 0 for an original with
    no stroke, as ``stroke_kept``. Images [N, H, W, 1]."""
    from scipy import ndimage  # noqa: PLC0415 (only the MNIST runs need it)
    x, x_cf = np.asarray(x), np.asarray(x_cf)
    if x.shape != x_cf.shape or x.ndim != 4 or x.shape[-1] != 1:
        raise ValueError(f"outline_kept takes two grey batches [N, H, W, 1] of one shape, got "
                         f"{x.shape} and {x_cf.shape}")
    s, s_cf = x[..., 0] > threshold, x_cf[..., 0] > threshold
    if tol_px:
        near = ndimage.generate_binary_structure(2, 2)[None]  # 3x3 within each image
        s_cf = ndimage.binary_dilation(s_cf, near, iterations=tol_px)
    return (s & s_cf).sum((1, 2)) / np.maximum(s.sum((1, 2)), 1)


# A run is called collapsed when its counterfactuals share one edit, lost their identity or
# lost their variety; each threshold is far from what a per-input edit gives (tests/test_metrics).
COLLAPSE_THRESHOLDS = {"residual_universality_max": 0.6, "identity_retrieval_min": 0.5,
                       "diversity_min": 0.5}


def collapsed(universality: float, retrieval: float, diversity_ratio: float,
              thresholds: dict = COLLAPSE_THRESHOLDS) -> bool:
    """True if universality > 0.6, or pixel retrieval@1 < 0.5, or diversity < 0.5."""
    return bool(universality > thresholds["residual_universality_max"]
                or retrieval < thresholds["identity_retrieval_min"]
                or diversity_ratio < thresholds["diversity_min"])


def choose_candidate(candidates: list[dict], min_retrieval: float = 0.9) -> int:
    """The index of the candidate counterfactual set to keep (e.g. one per α, each a dict with
    ``validity_both``, ``identity_retrieval_pixel`` and ``collapsed``): the highest
    ``validity_both`` among those with ``identity_retrieval_pixel >= min_retrieval`` and not
    collapsed; else among those not collapsed; else among those with that retrieval; else among
    all. Ties go to the first."""
    if not candidates:
        raise ValueError("choose_candidate: no candidates to choose from")
    keeps = [c["identity_retrieval_pixel"] >= min_retrieval for c in candidates]
    pools = ([i for i, c in enumerate(candidates) if keeps[i] and not c["collapsed"]],
             [i for i, c in enumerate(candidates) if not c["collapsed"]],
             [i for i in range(len(candidates)) if keeps[i]],
             list(range(len(candidates))))
    pool = next(p for p in pools if p)
    return max(pool, key=lambda i: (candidates[i]["validity_both"], -i))


def im1_per_image(x_cf, recon_target, recon_original, eps: float = 1e-8) -> np.ndarray:
    """Per-image IM1 values [N] (``im1`` is their mean)."""
    num = np.sum((_flat(x_cf) - _flat(recon_target)) ** 2, axis=1)
    return num / (np.sum((_flat(x_cf) - _flat(recon_original)) ** 2, axis=1) + eps)


def im2_per_image(x_cf, recon_target, recon_all, eps: float = 1e-8) -> np.ndarray:
    """Per-image IM2 values [N] (``im2`` is their mean)."""
    num = np.sum((_flat(recon_target) - _flat(recon_all)) ** 2, axis=1)
    return num / (np.sum(np.abs(_flat(x_cf)), axis=1) + eps)


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The Wilson score interval (95 % by default) of a rate ``successes / n``: how far one
    tour more or less moves a completion rate over ``n`` layouts."""
    if n < 1:
        raise ValueError("n must be positive")
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return float(max(0.0, centre - half)), float(min(1.0, centre + half))


def kendall_tau(x, y) -> float:
    """Kendall's τ-b rank agreement of ``x`` and ``y`` (1: the same order, -1: reversed; ties
    count half, as in ``scipy.stats.kendalltau``). Needs at least two items; NaN where one of
    them is constant."""
    x, y = np.asarray(x, np.float64).ravel(), np.asarray(y, np.float64).ravel()
    if x.shape != y.shape or x.size < 2:
        raise ValueError(f"kendall_tau needs two equal-length sequences of >= 2 items, got "
                         f"{x.size} and {y.size}")
    i, j = np.triu_indices(x.size, 1)
    sx, sy = np.sign(x[i] - x[j]), np.sign(y[i] - y[j])
    n_x, n_y = np.sum(sx != 0), np.sum(sy != 0)
    if n_x == 0 or n_y == 0:
        return float("nan")
    return float(np.sum(sx * sy) / np.sqrt(n_x * n_y))


def bootstrap_mean_ci(d, *, n_boot: int = 2000, seed: int = 0, level: float = 0.95
                      ) -> tuple[float, float, float]:
    """(mean, low, high): the mean of ``d`` (non-finite values dropped) and its percentile
    bootstrap interval (``n_boot`` resamples, NumPy generator ``seed``). NaNs when empty."""
    d = np.asarray(d, np.float64).ravel()
    d = d[np.isfinite(d)]
    if d.size == 0:
        return float("nan"), float("nan"), float("nan")
    boot = d[np.random.default_rng(seed).integers(0, d.size, (n_boot, d.size))].mean(1)
    q = (1.0 - level) / 2
    return float(d.mean()), float(np.quantile(boot, q)), float(np.quantile(boot, 1 - q))


def t_mean_ci(d, level: float = 0.95) -> tuple[float, float, float]:
    """Mean of the finite values of ``d`` and its Student-t interval (ddof 1); NaN where fewer
    than two values are finite."""
    import scipy.stats
    d = np.asarray(d, np.float64).ravel()
    d = d[np.isfinite(d)]
    if len(d) < 2:
        m = float(d.mean()) if len(d) else float("nan")
        return m, float("nan"), float("nan")
    m, sd = float(d.mean()), float(d.std(ddof=1))
    h = float(scipy.stats.t.ppf(0.5 + level / 2, len(d) - 1)) * sd / np.sqrt(len(d))
    return m, m - h, m + h


def over_seeds(vals, bounds=(-np.inf, np.inf)) -> dict:
    """Mean, std (ddof 1), per-seed values and the 95 % Student-t interval of the mean of one
    number over seeds (None where fewer than two seeds have a finite value), clipped to
    ``bounds`` (a rate's [0, 1])."""
    ok = np.asarray([v for v in vals if v is not None], np.float64)
    ok = ok[np.isfinite(ok)]
    out = {"mean": float(ok.mean()) if len(ok) else None, "per_seed": list(vals)}
    if len(ok) < 2:
        return out | {"std": None, "ci": None}
    _, lo, hi = t_mean_ci(ok)
    return out | {"std": float(ok.std(ddof=1)), "ci": [max(lo, bounds[0]), min(hi, bounds[1])]}


def verdict(diffs, *, tol: float | None = None, min_n: int = 3) -> dict:
    """A claim tested over paired samples (seeds): ``diffs`` [S, K], one column per
    inequality of the claim, each oriented so that the claim says it is positive (e.g. for
    "a < b < c" the columns b - a and c - b), or, with ``tol``, a similarity claim whose
    columns must lie within ± ``tol``.

    Each column's mean gets a 95 % Student-t interval over its finite samples (a bootstrap of
    a few seeds is only their span: with three, its percentile interval is [min, max]). The
    verdict is "holds" when every interval lies on the claim's side (above 0; inside ± tol),
    "reversed" when some interval lies wholly on the other side (below 0; beyond ± tol), else
    "not resolved" (also with fewer than ``min_n`` finite samples in a column)."""
    d = np.asarray(diffs, np.float64)
    d = d.reshape(len(d), -1)
    cols = [t_mean_ci(d[:, k]) for k in range(d.shape[1])]
    enough = all(np.sum(np.isfinite(d[:, k])) >= min_n for k in range(d.shape[1]))
    if tol is None:
        ok = [lo > 0 for _, lo, _ in cols]
        bad = [hi < 0 for _, _, hi in cols]
    else:
        ok = [-tol <= lo and hi <= tol for _, lo, hi in cols]
        bad = [lo > tol or hi < -tol for _, lo, hi in cols]
    v = ("not resolved" if not enough else "holds" if all(ok) else
         "reversed" if any(bad) else "not resolved")
    return {"verdict": v, "n": int(np.min(np.sum(np.isfinite(d), 0))),
            "interval": "95 % Student-t over the samples",
            "differences": [{"mean": m, "ci": [lo, hi]} for m, lo, hi in cols],
            **({"tol": tol} if tol is not None else {})}
