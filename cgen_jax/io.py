"""Atomic writes of JSON, npz and PNG files (temporary name + rename), and ``DataError``.

Every file a run produces goes through ``atomic_write``: it is written under a temporary name in
the same folder and renamed into place only once complete, so a crash never leaves a
half-written file that looks finished.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
from pathlib import Path
from typing import Iterator

import numpy as np


class DataError(ValueError):
    """A dataset or checkpoint problem, with a one-line message naming the problem and the fix."""


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike, mode: str = "wb") -> Iterator:
    """Open a temporary file next to ``path``; on success rename it to ``path``, on an exception
    remove it (``path`` itself is never touched then).

    Example:
      >>> with atomic_write("out/results.json", "w") as f:
      ...     f.write("{}")
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, mode) as f:
            yield f
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


OMIT_DEFAULT = {"omit_default": True}  # dataclass field metadata, see ``_asdict``


def _asdict(obj):
    """``dataclasses.asdict``, except that fields marked ``metadata=OMIT_DEFAULT`` are left
    out while they hold their default: a field added later with a default that changes
    nothing (``ConvArch.conv``, ``SearchConfig.precision``) keeps the JSON, and so the
    checkpoint specs saved before it, as they were."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: _asdict(getattr(obj, f.name)) for f in dataclasses.fields(obj)
                if not (f.metadata.get("omit_default") and getattr(obj, f.name) == f.default)}
    if isinstance(obj, (list, tuple)):
        return [_asdict(v) for v in obj]
    if isinstance(obj, dict):
        return {k: _asdict(v) for k, v in obj.items()}
    return obj


def _jsonable(obj):
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return _asdict(obj)
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray) or hasattr(obj, "__array__"):
        return np.asarray(obj).tolist()
    return str(obj)


def to_jsonable(obj):
    """``obj`` with dataclasses, NumPy / JAX scalars and arrays turned into plain JSON values
    (anything else unknown becomes its ``str``)."""
    return json.loads(json.dumps(obj, default=_jsonable))


def write_json(path: str | os.PathLike, obj) -> Path:
    """Write ``obj`` as indented JSON, atomically (see ``to_jsonable`` for what is accepted)."""
    text = json.dumps(obj, indent=2, default=_jsonable)
    with atomic_write(path, "w") as f:
        f.write(text)
    return Path(path)


def write_npz(path: str | os.PathLike, **arrays) -> Path:
    """Write ``arrays`` to a compressed ``.npz``, atomically."""
    with atomic_write(path) as f:
        np.savez_compressed(f, **arrays)
    return Path(path)


def write_figure(fig, path: str | os.PathLike, *, dpi: int = 110) -> Path:
    """Save a matplotlib ``Figure`` as PNG, atomically."""
    with atomic_write(path) as f:
        fig.savefig(f, format="png", dpi=dpi, bbox_inches="tight")
    return Path(path)
