"""Orbax checkpoints of parameter pytrees: save, restore, with one-line errors."""

from __future__ import annotations

import os
from pathlib import Path

import jax
import orbax.checkpoint as ocp

from cgen_jax.io import DataError


def save(path: str | os.PathLike, tree) -> Path:
    """Save a pytree of arrays to ``path`` (a folder, replaced if present); waits until written.
    Orbax writes into a temporary folder and renames it when complete."""
    path = Path(path).absolute()
    ckptr = ocp.StandardCheckpointer()
    ckptr.save(path, tree, force=True)
    ckptr.wait_until_finished()
    return path


def restore(path: str | os.PathLike, like=None):
    """Restore a pytree saved by ``save``; ``like`` (a pytree of the same structure) fixes
    dtypes, shapes and the container types of the result.

    Raises:
      FileNotFoundError: no checkpoint folder at ``path``.
      DataError: the checkpoint is unreadable, or its tree or shapes differ from ``like`` (saved
        for another architecture or config).
    """
    path = Path(path).absolute()
    if not path.is_dir():
        raise FileNotFoundError(f"no checkpoint at {path}; train first or pass the right folder")
    ckptr = ocp.StandardCheckpointer()
    try:
        if like is None:
            return ckptr.restore(path)
        return ckptr.restore(path, jax.tree.map(ocp.utils.to_shape_dtype_struct, like))
    except (ValueError, KeyError, TypeError, OSError) as e:
        first = (str(e).strip().splitlines() or [type(e).__name__])[0][:120]
        raise DataError(f"{path}: checkpoint does not match the expected parameters or cannot "
                        f"be read ({first}); it was saved for another architecture or config: "
                        "retrain, or pass the folder of a matching run") from None
