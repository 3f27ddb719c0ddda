"""MNIST from its original IDX files (gzip or raw), with checksum-verified download.

Search order for the folder: ``data_dir`` argument (``--data-dir``), else ``$CGEN_DATA_DIR/mnist``,
else ``~/.cache/cgen_jax/mnist``. With ``download=True`` missing files are fetched from
``base_url`` into the chosen folder; each one is verified against the canonical MD5 of its
**decompressed** content (robust to re-compression) before it is moved into place.

Splits: with the full set (``train-images-idx3-ubyte``) present, the official 60,000 / 10,000
train / test split is used (the test split serves as validation). With only the 10,000-image
``t10k`` files present, a seeded split of them is made: ``np.random.default_rng(seed)
.permutation(10000)``, the first ``round((1 - val_fraction) * 10000)`` indices for training and
the rest for validation (default seed 0, val_fraction 0.2: 8,000 / 2,000).
"""

from __future__ import annotations

import gzip
import hashlib
import os
import shutil
import tempfile
import urllib.error
import urllib.request
import zlib
from pathlib import Path
from typing import NamedTuple

import numpy as np

from cgen_jax.data.common import DataError, candidate_dirs

DEFAULT_BASE_URL = "https://ossci-datasets.s3.amazonaws.com/mnist/"

# name -> (IDX magic, MD5 of the decompressed file, byte size of the decompressed file)
FILES = {
    "train-images-idx3-ubyte": (2051, "6bbc9ace898e44ae57da46a324031adb", 47_040_016),
    "train-labels-idx1-ubyte": (2049, "a25bea736e30d166cdddb491f175f624", 60_008),
    "t10k-images-idx3-ubyte": (2051, "2646ac647ad5339dbf082846283269ea", 7_840_016),
    "t10k-labels-idx1-ubyte": (2049, "27ae3e4e09519cfbb04c329615203637", 10_008),
}
SPLIT_FILES = {
    "train": ("train-images-idx3-ubyte", "train-labels-idx1-ubyte"),
    "test": ("t10k-images-idx3-ubyte", "t10k-labels-idx1-ubyte"),
}


class MNIST(NamedTuple):
    """Train / validation arrays. Images float32 [N, 28, 28, 1] in [0, 1]; labels int32 [N]."""

    train_x: np.ndarray
    train_y: np.ndarray
    val_x: np.ndarray
    val_y: np.ndarray
    split: str  # "official" or "t10k-seeded"
    folder: str


def _read_bytes(path: Path) -> bytes:
    raw = path.read_bytes()
    if not path.name.endswith(".gz"):
        return raw
    try:
        return gzip.decompress(raw)
    except (EOFError, OSError, zlib.error) as e:
        raise DataError(
            f"{path} is truncated or not valid gzip ({e}); delete it and download it again"
        ) from None


def _find_file(folder: Path, name: str) -> Path | None:
    for cand in (folder / (name + ".gz"), folder / name):
        if cand.is_file():
            return cand
    return None


def parse_idx(data: bytes, name: str, expected_magic: int | None = None) -> np.ndarray:
    """Parse IDX bytes (magic 2049 = labels ``[N]`` uint8, 2051 = images ``[N, R, C]`` uint8).

    Raises ``DataError`` on a wrong magic number, a header/size mismatch or truncation.
    """
    if len(data) < 8:
        raise DataError(f"{name}: only {len(data)} bytes, too short for an IDX header; "
                        "delete it and download it again")
    magic = int.from_bytes(data[:4], "big")
    if expected_magic is not None and magic != expected_magic:
        raise DataError(f"{name}: IDX magic number {magic}, expected {expected_magic}; "
                        "the file is not MNIST or is corrupt, replace it")
    if magic == 2049:
        dims, offset = (int.from_bytes(data[4:8], "big"),), 8
    elif magic == 2051:
        if len(data) < 16:
            raise DataError(f"{name}: truncated IDX header; delete it and download it again")
        dims = tuple(int.from_bytes(data[i:i + 4], "big") for i in (4, 8, 12))
        offset = 16
    else:
        raise DataError(f"{name}: IDX magic number {magic} is neither 2049 (labels) nor 2051 "
                        "(images); replace the file")
    n_expected = int(np.prod(dims))
    if len(data) - offset != n_expected:
        raise DataError(f"{name}: header says {dims} ({n_expected} bytes of data) but the file "
                        f"holds {len(data) - offset}; it is truncated or corrupt, download it again")
    return np.frombuffer(data, np.uint8, offset=offset).reshape(dims)


def read_idx(path: str | os.PathLike, expected_magic: int | None = None) -> np.ndarray:
    """Read one IDX file, gzip-compressed (``.gz``) or raw; see ``parse_idx``."""
    path = Path(path)
    return parse_idx(_read_bytes(path), path.name, expected_magic)


def _load_pair(folder: Path, split: str) -> tuple[np.ndarray, np.ndarray]:
    img_name, lab_name = SPLIT_FILES[split]
    img_path, lab_path = _find_file(folder, img_name), _find_file(folder, lab_name)
    if img_path is None or lab_path is None:
        missing = img_name if img_path is None else lab_name
        raise DataError(f"{folder}: {missing}(.gz) is missing; add it or pass download=True")
    images = read_idx(img_path, FILES[img_name][0])
    labels = read_idx(lab_path, FILES[lab_name][0])
    if images.shape[1:] != (28, 28):
        raise DataError(f"{img_path.name}: images are {images.shape[1:]}, expected 28x28")
    if len(images) != len(labels):
        raise DataError(f"{folder}: {len(images)} images but {len(labels)} labels in the "
                        f"{split} split; the files do not belong together, replace them")
    if labels.max(initial=0) > 9:
        raise DataError(f"{lab_path.name}: label {labels.max()} is not a digit; replace the file")
    return images, labels


def _to_float(images: np.ndarray) -> np.ndarray:
    return (images.astype(np.float32) / 255.0)[..., None]


def download_mnist(
    folder: str | os.PathLike,
    *,
    base_url: str = DEFAULT_BASE_URL,
    splits: tuple[str, ...] = ("train", "test"),
    timeout_s: float = 60.0,
) -> list[Path]:
    """Download the ``.gz`` files of ``splits`` into ``folder`` and verify them.

    Each file is written to a temporary name, its decompressed MD5 and size are checked against
    the canonical values, and only then is it renamed into place, so a failed or corrupt
    download never leaves a half-written file. Files already present are kept.

    Returns:
      the paths of the files now in place.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    out = []
    for split in splits:
        for name in SPLIT_FILES[split]:
            existing = _find_file(folder, name)
            if existing is not None:
                out.append(existing)
                continue
            url = base_url.rstrip("/") + "/" + name + ".gz"
            fd, tmp = tempfile.mkstemp(dir=folder, prefix=f".{name}.", suffix=".part")
            try:
                with os.fdopen(fd, "wb") as f, urllib.request.urlopen(url, timeout=timeout_s) as r:
                    shutil.copyfileobj(r, f)
                tmp_path = Path(tmp)
                try:
                    data = gzip.decompress(tmp_path.read_bytes())
                except (EOFError, OSError, zlib.error) as e:
                    raise DataError(f"{url}: download is not valid gzip ({e}); try again later "
                                    "or use another base_url") from None
                _, md5, size = FILES[name]
                got = hashlib.md5(data).hexdigest()
                if len(data) != size or got != md5:
                    raise DataError(f"{url}: checksum mismatch (md5 {got}, expected {md5}); "
                                    "the mirror serves a different file, use another base_url")
                dest = folder / (name + ".gz")
                os.replace(tmp, dest)
                out.append(dest)
            except urllib.error.URLError as e:
                raise DataError(f"could not download {url} ({getattr(e, 'reason', e)}); "
                                "check the network or pass data_dir / CGEN_DATA_DIR") from None
            finally:
                if os.path.exists(tmp):
                    os.remove(tmp)
    return out


def find_mnist_dir(data_dir: str | os.PathLike | None = None) -> Path:
    """The first candidate folder holding the t10k files, else the first candidate."""
    dirs = candidate_dirs(data_dir, ("mnist",))
    for d in dirs:
        if _find_file(d, SPLIT_FILES["test"][0]) is not None:
            return d
    return dirs[0] if data_dir is not None else dirs[-1]


def load_mnist(
    data_dir: str | os.PathLike | None = None,
    *,
    download: bool = False,
    base_url: str = DEFAULT_BASE_URL,
    val_fraction: float = 0.2,
    seed: int = 0,
) -> MNIST:
    """Load MNIST as float32 NHWC arrays in [0, 1] (see the module docstring for the splits).

    Args:
      data_dir: folder with the IDX files; ``None`` searches ``$CGEN_DATA_DIR/mnist`` and the
        cache folder.
      download: fetch missing files from ``base_url`` (checksums verified).
      val_fraction: validation share of the seeded split when only ``t10k`` is present.
      seed: seed of that split.

    Raises:
      DataError: missing folder or files, bad magic number, truncated file, count mismatch.
    """
    if not 0.0 < val_fraction < 1.0:
        raise DataError(f"val_fraction must be in (0, 1), got {val_fraction}")
    folder = find_mnist_dir(data_dir)
    has_test = _find_file(folder, SPLIT_FILES["test"][0]) is not None
    if not has_test:
        if not download:
            where = "it" if data_dir is not None else "$CGEN_DATA_DIR/mnist or the cache"
            state = "does not exist" if not folder.is_dir() else "has no MNIST t10k files"
            raise DataError(f"MNIST folder {folder} {state}; pass --data-dir, put the files in "
                            f"{where}, or use download=True (--download)")
        download_mnist(folder, base_url=base_url)
    if _find_file(folder, SPLIT_FILES["train"][0]) is not None:
        tx, ty = _load_pair(folder, "train")
        vx, vy = _load_pair(folder, "test")
        return MNIST(_to_float(tx), ty.astype(np.int32), _to_float(vx), vy.astype(np.int32),
                     "official", str(folder))
    x, y = _load_pair(folder, "test")
    perm = np.random.default_rng(seed).permutation(len(x))
    n_train = int(round((1.0 - val_fraction) * len(x)))
    tr, va = perm[:n_train], perm[n_train:]
    return MNIST(_to_float(x[tr]), y[tr].astype(np.int32), _to_float(x[va]),
                 y[va].astype(np.int32), "t10k-seeded", str(folder))
