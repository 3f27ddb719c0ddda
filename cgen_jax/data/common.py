"""Shared helpers of the dataset loaders: the data-folder search order, the error type, and the
uint8 <-> float32 image conversions."""

from __future__ import annotations

import os
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from cgen_jax.io import DataError  # noqa: F401  (re-exported: the loaders raise it)


def cache_root() -> Path:
    """``$XDG_CACHE_HOME/cgen_jax`` (default ``~/.cache/cgen_jax``)."""
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "cgen_jax"


def candidate_dirs(data_dir: str | os.PathLike | None, names: tuple[str, ...]) -> list[Path]:
    """Folders to look in, in order: ``data_dir`` alone when given; else
    ``$CGEN_DATA_DIR/<name>`` for each name, then ``<cache>/<name>``."""
    if data_dir is not None:
        return [Path(data_dir).expanduser()]
    dirs = []
    env = os.environ.get("CGEN_DATA_DIR")
    if env:
        dirs += [Path(env).expanduser() / n for n in names]
    dirs += [cache_root() / n for n in names]
    return dirs


def to_uint8(images):
    """float images in [0, 1] -> uint8 0..255 (rounded), as the datasets store them; jnp or np."""
    return (jnp.clip(images, 0.0, 1.0) * 255.0 + 0.5).astype(jnp.uint8)


def as_float(images):
    """Images as floats in [0, 1]: uint8 ones are divided by 255 (float32), float ones are
    cast to float32, except bfloat16 / float16 ones, which stay as they are (so a network fed
    them computes in that precision, ``SearchConfig.precision``).

    Datasets stay uint8 on the host (4x less memory and transfer); call this on the device,
    inside the jitted step or predict function. The dtype is static under ``jit``.
    """
    images = jnp.asarray(images)
    if images.dtype == jnp.uint8:
        return images.astype(jnp.float32) / 255.0
    if images.dtype in (jnp.bfloat16, jnp.float16):
        return images
    return images.astype(jnp.float32)


def check_images(x, what: str = "images", *, allow_uint8: bool = False) -> None:
    """One-line ``ValueError`` unless ``x`` is a batch [B, H, W, C] of finite float images in
    [0, 1] (or uint8 with ``allow_uint8``), naming ``what`` and the fix."""
    a = np.asarray(x)
    if a.ndim != 4:
        raise ValueError(f"{what} must be [B, H, W, C] (NHWC), got shape {a.shape}")
    if a.dtype == np.uint8 and allow_uint8:
        return
    if not np.issubdtype(a.dtype, np.floating):
        raise ValueError(f"{what} must be float in [0, 1]" + (" or uint8" if allow_uint8 else "")
                         + f", got dtype {a.dtype}; divide uint8 images by 255")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{what} contain NaN or inf; drop or repair those inputs")
    if a.size and (a.min() < 0.0 or a.max() > 1.0):
        raise ValueError(f"{what} must lie in [0, 1], got [{a.min():.3g}, {a.max():.3g}]")
