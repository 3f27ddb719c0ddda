"""Atomic writes of JSON, npz and PNG files (temporary name + rename), and ``DataError``.

Every file a run produces goes through ``atomic_write``: it is written under a temporary name in
the same folder and renamed into place only once complete, so a crash never leaves a
half-written file that looks finished.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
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


def dumps(obj, levels: int = 2) -> str:
    """``obj`` (see ``to_jsonable``) as JSON text whose first ``levels`` levels of objects are
    indented, a key a line, and whose deeper values are written compactly on their key's line,
    every float to 7 significant digits (float32's precision; NaN and infinities as they
    are): readable at a glance and diffable, at a third of the size of fully indented JSON
    (what ``write_json`` writes)."""
    return _dumps(as_written(obj), levels, "")


def as_written(obj):
    """``obj`` as ``write_json`` writes it and ``json.loads`` reads it back (``to_jsonable``,
    floats to 7 significant digits): what a spec or config read back from a file is compared
    with."""
    return _round(to_jsonable(obj))


def _round(obj):
    if isinstance(obj, float):
        return float(f"{obj:.7g}")
    if isinstance(obj, dict):
        return {k: _round(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_round(v) for v in obj]
    return obj


def _dumps(obj, levels: int, indent: str) -> str:
    if levels and isinstance(obj, dict) and obj:
        inner = indent + " "
        lines = [f"{inner}{json.dumps(k)}: {_dumps(v, levels - 1, inner)}" for k, v in obj.items()]
        return "{\n" + ",\n".join(lines) + "\n" + indent + "}"
    return json.dumps(obj, separators=(",", ":"))


def write_json(path: str | os.PathLike, obj) -> Path:
    """Write ``obj`` as JSON (``dumps``), atomically (see ``to_jsonable`` for what is
    accepted)."""
    text = dumps(obj)
    with atomic_write(path, "w") as f:
        f.write(text + "\n")
    return Path(path)


def columns(rows: list) -> dict | list:
    """Rows of one table (dicts with the same keys, e.g. one a goal) as one dict of columns,
    the key names written once: ``[{"a": 1, "b": [2]}, {"a": 3, "b": [4]}] -> {"a": [1, 3],
    "b": [[2], [4]]}``. One level only, so the layout does not depend on the values (a
    column of dicts stays a list of dicts). Anything else (an empty list, rows of other keys,
    not dicts) is returned as it is."""
    if rows and all(isinstance(r, dict) and r.keys() == rows[0].keys() for r in rows):
        return {k: [r[k] for r in rows] for k in rows[0]}
    return rows


def write_npz(path: str | os.PathLike, **arrays) -> Path:
    """Write ``arrays`` to a compressed ``.npz``, atomically."""
    with atomic_write(path) as f:
        np.savez_compressed(f, **arrays)
    return Path(path)


def write_figure(fig, path: str | os.PathLike, *, dpi: int = 110) -> Path:
    """Save a matplotlib ``Figure`` as PNG, atomically, in 256 colours (``quantize_png``)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    buf.seek(0)
    with atomic_write(path) as f:
        f.write(quantize_png(buf.getvalue()))
    return Path(path)


def quantize_png(data: bytes) -> bytes:
    """A PNG's bytes re-encoded with an adaptive palette of 256 colours (median cut, no
    dithering): a third of the size of matplotlib's RGBA for plots and image grids alike, at
    no difference the eye sees in either."""
    from PIL import Image

    image = Image.open(io.BytesIO(data)).convert("RGB")
    out = io.BytesIO()
    image.quantize(256, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE).save(
        out, format="png", optimize=True)
    return out.getvalue()
