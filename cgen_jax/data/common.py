"""Shared helpers of the dataset loaders: the data-folder search order, the error type, and the
uint8 <-> float32 image conversions."""

from __future__ import annotations

import os
from pathlib import Path

import jax.numpy as jnp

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
    """Images as float32 in [0, 1]: uint8 ones are divided by 255, float ones are cast.

    Datasets stay uint8 on the host (4x less memory and transfer); call this on the device,
    inside the jitted step or predict function. The dtype is static under ``jit``.
    """
    images = jnp.asarray(images)
    if images.dtype == jnp.uint8:
        return images.astype(jnp.float32) / 255.0
    return images.astype(jnp.float32)
