"""Shared helpers of the dataset loaders: the data-folder search order and the error type."""

from __future__ import annotations

import os
from pathlib import Path


class DataError(ValueError):
    """A dataset problem, with a one-line message naming the problem and the fix."""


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
