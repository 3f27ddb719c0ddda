"""Orbax checkpoints of parameter pytrees: save, restore, and a check for existing ones."""

from __future__ import annotations

import os
from pathlib import Path

import jax
import orbax.checkpoint as ocp


def save(path: str | os.PathLike, tree) -> Path:
    """Save a pytree of arrays to ``path`` (a folder, replaced if present); waits until written."""
    path = Path(path).absolute()
    ckptr = ocp.StandardCheckpointer()
    ckptr.save(path, tree, force=True)
    ckptr.wait_until_finished()
    return path


def restore(path: str | os.PathLike, like=None):
    """Restore a pytree saved by ``save``; ``like`` (a pytree of the same structure) fixes
    dtypes, shapes and the container types of the result."""
    path = Path(path).absolute()
    if not path.is_dir():
        raise FileNotFoundError(f"no checkpoint at {path}; train first or pass the right folder")
    ckptr = ocp.StandardCheckpointer()
    if like is None:
        return ckptr.restore(path)
    abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, like)
    return ckptr.restore(path, abstract)
