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


class Resumable:
    """A training run's progress in an orbax ``CheckpointManager`` folder: the carried state
    (any pytree of arrays), the loop's PRNG key, and a JSON record (the history so far),
    saved at epoch ends; the last ``max_to_keep`` are kept. ``train.fit(resume_dir=...)``
    restores the latest and goes on from there, so a run killed at any point and started
    again ends with the same parameters as one never stopped.
    """

    def __init__(self, directory: str | os.PathLike, max_to_keep: int = 2):
        self.directory = Path(directory).absolute()
        self._mngr = ocp.CheckpointManager(
            self.directory, options=ocp.CheckpointManagerOptions(max_to_keep=max_to_keep,
                                                                 create=True))

    def latest(self) -> int | None:
        return self._mngr.latest_step()

    def save(self, epoch: int, state, key: jax.Array, record: dict) -> None:
        typed = jax.dtypes.issubdtype(key.dtype, jax.dtypes.prng_key)
        tree = {"state": state, "key": jax.random.key_data(key) if typed else key}
        self._mngr.save(epoch, args=ocp.args.Composite(
            tree=ocp.args.StandardSave(tree),
            record=ocp.args.JsonSave({**record, "typed_key": bool(typed)})))
        self._mngr.wait_until_finished()

    def restore(self, state, key: jax.Array) -> tuple[object, jax.Array, dict]:
        """The latest (state, key, record); ``state`` and ``key`` give the structure."""
        epoch = self.latest()
        typed = jax.dtypes.issubdtype(key.dtype, jax.dtypes.prng_key)
        like = {"state": state, "key": jax.random.key_data(key) if typed else key}
        try:
            out = self._mngr.restore(epoch, args=ocp.args.Composite(
                tree=ocp.args.StandardRestore(jax.tree.map(ocp.utils.to_shape_dtype_struct,
                                                           like)),
                record=ocp.args.JsonRestore()))
        except (ValueError, KeyError, TypeError, OSError) as e:
            first = (str(e).strip().splitlines() or [type(e).__name__])[0][:120]
            raise DataError(f"{self.directory}: the training checkpoint does not match this "
                            f"run ({first}); delete the folder to start over") from None
        k = out["tree"]["key"]
        if typed:
            k = jax.random.wrap_key_data(k, impl=jax.random.key_impl(key))
        return out["tree"]["state"], k, dict(out["record"])
