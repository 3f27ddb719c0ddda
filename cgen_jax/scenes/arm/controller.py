"""The arm's classical vision controller: from the top-down image alone, not differentiable.

Colour thresholding finds the start point (white), the red target and the cubes (any other
saturated colour); a Sobel edge map confirms that each candidate region has a real boundary
(flat, low-contrast blobs are dropped); ``scipy.ndimage`` labels the connected components and
gives their coverage-weighted centroids; the hop chain runs on those centroids with the
threshold ``delta_m``. Its output is 0 when the red target is reached, else the distance from
the last reached object to the next one, in metres, exactly as the hop rule's.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from cgen_jax.scenes.arm import sim as am

EIGHT = np.ones((3, 3), bool)  # 8-connectivity


def _colours() -> tuple[np.ndarray, np.ndarray]:
    """Reference colours (start, target, palette...) and the table colour."""
    refs = np.array([am.START, am.TARGET, *am.PALETTE], np.float32)
    return refs, np.asarray(am.TABLE, np.float32)


def detect_objects(image: np.ndarray, *, min_area_px: float = 3.0, colour_tol: float = 0.15,
                   edge_tol: float = 0.5) -> dict:
    """Objects in one table image.

    Args:
      image: [H, W, 3] float in [0, 1] (uint8 is accepted and scaled).
    Returns:
      {"start": [2] or None, "target": [2] or None, "cubes": [K, 2], "cube_colors": [K] int32,
      "cube_areas": [K]}: (row, col) centroids in pixels, coverage-weighted; a cube's colour is
      the index into ``arm.PALETTE`` of the reference colour that best explains its pixels, its
      area the coverage-weighted pixel count (a rendered cube covers about 18).
    """
    raw = np.asarray(image)
    img = raw.astype(np.float32) / (255.0 if raw.dtype == np.uint8 else 1.0)
    if img.ndim != 3 or img.shape[-1] != 3:
        raise ValueError(f"detect_objects wants one [H, W, 3] image, got shape {img.shape}")
    refs, table = _colours()
    # Colour thresholding: how far each pixel is from the table, towards which reference.
    diff = img - table
    from_table = np.linalg.norm(diff, axis=-1)
    away = from_table > colour_tol
    frac = np.einsum("hwc,kc->hwk", diff, refs - table) / np.sum((refs - table) ** 2, -1)
    resid = np.linalg.norm(diff[..., None, :] - frac[..., None] * (refs - table), axis=-1)
    cls = np.argmin(resid, -1)  # the reference colour best explaining the pixel
    weight = np.clip(np.take_along_axis(frac, cls[..., None], -1)[..., 0], 0.0, 1.0)
    # Edge detection: Sobel magnitude of the luminance and of the table distance.
    grey = img.mean(-1)
    edges = (np.hypot(ndimage.sobel(grey, 0), ndimage.sobel(grey, 1))
             + np.hypot(ndimage.sobel(from_table, 0), ndimage.sobel(from_table, 1)))
    out = {"start": None, "target": None, "cubes": [], "cube_colors": [], "cube_areas": []}
    for k in range(len(refs)):
        mask = away & (cls == k)
        labels, n = ndimage.label(mask, structure=EIGHT)
        if n == 0:
            continue
        ids = np.arange(1, n + 1)
        area = ndimage.sum_labels(weight, labels, ids)
        contrast = np.asarray(ndimage.maximum(edges, labels, ids))
        keep = ids[(area >= min_area_px) & (contrast >= edge_tol)]
        cents = [np.asarray(c) for c in ndimage.center_of_mass(weight, labels, keep)]
        if k == 0:  # the start point: the largest white region
            if cents:
                out["start"] = cents[int(np.argmax(area[keep - 1]))]
        elif k == 1:  # the red target: the largest red region
            if cents:
                out["target"] = cents[int(np.argmax(area[keep - 1]))]
        else:
            out["cubes"].extend(cents)
            out["cube_colors"].extend([k - 2] * len(cents))
            out["cube_areas"].extend(area[keep - 1].tolist())
    out["cubes"] = np.asarray(out["cubes"], np.float32).reshape(-1, 2)
    out["cube_colors"] = np.asarray(out["cube_colors"], np.int32)
    out["cube_areas"] = np.asarray(out["cube_areas"], np.float32)
    return out


def pixels_to_table(rc: np.ndarray, size: int, table_half_m: float) -> np.ndarray:
    """(row, col) pixels of the table camera to table coordinates (x right, y up), metres."""
    rc = np.asarray(rc, np.float32)
    x = ((rc[..., 1] + 0.5) / size - 0.5) * 2 * table_half_m
    y = (0.5 - (rc[..., 0] + 0.5) / size) * 2 * table_half_m
    return np.stack([x, y], -1)


def hop_rule(start: np.ndarray, objects: np.ndarray, target_index: int, delta_m: float
             ) -> tuple[float, int]:
    """The hop chain on explicit points (numpy): returns (outcome m, objects reached)."""
    order = np.argsort(objects[:, 0], kind="stable")
    pos, hops = np.asarray(start, np.float64), 0
    for i in order:
        d = float(np.linalg.norm(objects[i] - pos))
        if d >= delta_m:
            return d, hops
        pos, hops = objects[i], hops + 1
        if i == target_index:
            return 0.0, hops
    return float("nan"), hops  # unreachable: the target is among the objects


def classical_controller(image: np.ndarray, delta_m: float, table_half_m: float) -> dict:
    """The controller's verdict on one table image.

    Returns {"outcome": metres (0: target reached; NaN if no start or target was seen),
    "n_hops": objects reached, "n_objects": cubes found}.
    """
    return verdict(detect_objects(image), np.asarray(image).shape[0], delta_m, table_half_m)


def verdict(det: dict, size: int, delta_m: float, table_half_m: float) -> dict:
    """`classical_controller`'s verdict from ``detect_objects``'s output on a ``size``-pixel
    image (for callers that also use the detection)."""
    if det["start"] is None or det["target"] is None:
        return {"outcome": float("nan"), "n_hops": 0, "n_objects": len(det["cubes"])}
    pts = pixels_to_table(np.concatenate([det["cubes"], det["target"][None]], 0), size,
                          table_half_m)
    start = pixels_to_table(det["start"], size, table_half_m)
    outcome, hops = hop_rule(start, pts, len(pts) - 1, delta_m)
    return {"outcome": outcome, "n_hops": hops, "n_objects": len(det["cubes"])}


def batch_classical(images: np.ndarray, delta_m: float, table_half_m: float) -> dict:
    """`classical_controller` over a batch ``[N, H, W, 3]``: arrays ``outcome``, ``n_hops``."""
    res = [classical_controller(im, delta_m, table_half_m) for im in images]
    return {k: np.asarray([r[k] for r in res]) for k in ("outcome", "n_hops", "n_objects")}
