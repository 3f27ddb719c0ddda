"""CelebA (aligned and cropped) in its standard layout, one binary attribute at a time.

Layout of the folder (the official release, or any subset of it)::

    img_align_celeba/000001.jpg ...   178 x 218 RGB JPEGs
    list_attr_celeba.txt              count line, 40 names, then "<file> <40 values in {-1, 1}>"
    list_eval_partition.txt           "<file> <0 = train, 1 = val, 2 = test>"

Search order for the folder: ``data_dir`` (``--data-dir``), else ``$CGEN_DATA_DIR/celeba`` or
``$CGEN_DATA_DIR/celeba_subset``, else the same names under ``~/.cache/cgen_jax``. Images are
centre-cropped to ``crop x crop`` pixels and resized to ``image_size`` (default 148 -> 64).
CelebA is distributed under a non-commercial research agreement and is not downloaded here:
point the loader at your own copy.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import NamedTuple

import numpy as np
from PIL import Image
from tqdm.auto import tqdm

from cgen_jax.data.common import DataError, cache_root, candidate_dirs
from cgen_jax.io import atomic_write

ATTR_FILE = "list_attr_celeba.txt"
PARTITION_FILE = "list_eval_partition.txt"
IMAGE_DIR = "img_align_celeba"
PARTITIONS = {"train": 0, "val": 1, "test": 2}


class CelebAttributes(NamedTuple):
    files: list[str]  # image file names, in attribute-file order
    names: list[str]  # the 40 attribute names
    values: np.ndarray  # int8 [N, 40] in {-1, 1}
    partition: np.ndarray  # int8 [N] in {0, 1, 2}


class CelebA(NamedTuple):
    """Images float32 [N, S, S, 3] in [0, 1]; labels int32 [N] (1 = attribute present)."""

    train_x: np.ndarray
    train_y: np.ndarray
    val_x: np.ndarray
    val_y: np.ndarray
    test_x: np.ndarray
    test_y: np.ndarray
    attribute: str
    folder: str


def find_celeba_dir(data_dir: str | os.PathLike | None = None) -> Path:
    """The first candidate folder that has the attribute file (else the first candidate)."""
    dirs = candidate_dirs(data_dir, ("celeba", "celeba_subset"))
    for d in dirs:
        if (d / ATTR_FILE).is_file():
            return d
    return dirs[0]


def read_attributes(folder: str | os.PathLike) -> CelebAttributes:
    """Parse ``list_attr_celeba.txt`` and ``list_eval_partition.txt`` of ``folder``."""
    folder = Path(folder)
    if not folder.is_dir():
        raise DataError(f"CelebA folder {folder} does not exist; pass --data-dir or set "
                        "CGEN_DATA_DIR to a folder holding img_align_celeba/ and the list files")
    for name in (ATTR_FILE, PARTITION_FILE):
        if not (folder / name).is_file():
            raise DataError(f"{folder}: {name} is missing; copy it from the CelebA release")
    lines = (folder / ATTR_FILE).read_text().splitlines()
    try:
        count = int(lines[0].strip())
    except (IndexError, ValueError):
        raise DataError(f"{folder / ATTR_FILE}: first line is not the image count; "
                        "the file is corrupt, replace it") from None
    names = lines[1].split()
    rows = [ln.split() for ln in lines[2:] if ln.strip()]
    if len(rows) != count:
        raise DataError(f"{folder / ATTR_FILE}: header says {count} images but {len(rows)} rows "
                        "follow; the file is truncated, replace it")
    bad = next((r for r in rows if len(r) != len(names) + 1), None)
    if bad is not None:
        raise DataError(f"{folder / ATTR_FILE}: row for {bad[0]} has {len(bad) - 1} values, "
                        f"expected {len(names)}; replace the file")
    files = [r[0] for r in rows]
    values = np.array([r[1:] for r in rows], dtype=np.int8)
    part_map = {}
    for ln in (folder / PARTITION_FILE).read_text().splitlines():
        if ln.strip():
            f, p = ln.split()
            part_map[f] = int(p)
    missing = [f for f in files if f not in part_map]
    if missing:
        raise DataError(f"{folder / PARTITION_FILE}: no partition for {missing[0]} "
                        f"({len(missing)} files); use the partition file of the same release")
    partition = np.array([part_map[f] for f in files], dtype=np.int8)
    return CelebAttributes(files, names, values, partition)


def load_image(path: Path, crop: int, size: int) -> np.ndarray:
    """One aligned CelebA JPEG -> uint8 [size, size, 3]: centre crop, then resize."""
    with Image.open(path) as im:
        w, h = im.size
        if min(w, h) < crop:
            raise DataError(f"{path}: image is {w}x{h}, smaller than the {crop}px crop; "
                            "use the aligned CelebA images or a smaller crop")
        scale = max(1, crop // size)  # JPEG DCT-domain downscale: much faster decoding
        im.draft("RGB", (w // scale, h // scale))
        sw, sh = im.size
        c = crop * sw // w
        left, top = (sw - c) // 2, (sh - c) // 2
        im = im.convert("RGB").crop((left, top, left + c, top + c))
        return np.asarray(im.resize((size, size), Image.Resampling.LANCZOS), dtype=np.uint8)


def load_images(folder: Path, files: list[str], crop: int, size: int, progress: bool) -> np.ndarray:
    img_dir = folder / IMAGE_DIR
    if not img_dir.is_dir():
        raise DataError(f"{folder}: {IMAGE_DIR}/ is missing; extract the aligned images there")
    out = np.empty((len(files), size, size, 3), np.uint8)
    for i, f in enumerate(tqdm(files, desc="CelebA images", disable=not progress, leave=False)):
        p = img_dir / f
        if not p.is_file():
            raise DataError(f"{p} is listed in {ATTR_FILE} but missing; restore it or use the "
                            "list files of your subset")
        try:
            out[i] = load_image(p, crop, size)
        except OSError as e:
            raise DataError(f"{p} cannot be decoded ({e}); replace the file") from None
    return out


def image_cache_path(folder: Path, files: list[str], crop: int, image_size: int) -> Path:
    """Where ``load_celeba`` keeps the decoded uint8 images of ``folder`` (keyed by the folder,
    its file list, the crop and the size)."""
    key = hashlib.sha1(
        f"{folder.resolve()}|{crop}|{image_size}|{'|'.join(files)}".encode()).hexdigest()[:16]
    return cache_root() / f"celeba_{image_size}px_{key}.npy"


def load_celeba(
    data_dir: str | os.PathLike | None = None,
    *,
    attribute: str = "Eyeglasses",
    image_size: int = 64,
    crop: int = 148,
    cache: bool = True,
    progress: bool = True,
) -> CelebA:
    """Load CelebA images with one binary attribute as labels, split by the official partition.

    Args:
      data_dir: CelebA folder (standard layout); ``None`` searches as in the module docstring.
      attribute: one of the 40 attribute names, e.g. ``"Eyeglasses"``, ``"Smiling"``.
      image_size: output side length (64 for the paper).
      crop: side of the centre crop taken before resizing.
      cache: keep the decoded uint8 array in ``~/.cache/cgen_jax`` (keyed by folder, file list,
        crop and size) so later loads skip JPEG decoding.
      progress: show a progress bar while decoding.

    Raises:
      DataError: missing folder / files, unknown attribute, corrupt list files or images.
    """
    folder = find_celeba_dir(data_dir)
    attrs = read_attributes(folder)
    if attribute not in attrs.names:
        raise DataError(f"unknown CelebA attribute {attribute!r}; choose one of "
                        f"{', '.join(attrs.names)}")
    cache_path = image_cache_path(folder, attrs.files, crop, image_size)
    images = None
    if cache and cache_path.is_file():
        try:
            images = np.load(cache_path)
            if images.shape != (len(attrs.files), image_size, image_size, 3):
                images = None
        except (OSError, ValueError):
            images = None
    if images is None:
        images = load_images(folder, attrs.files, crop, image_size, progress)
        if cache:
            with atomic_write(cache_path) as f:
                np.save(f, images)
    labels = (attrs.values[:, attrs.names.index(attribute)] > 0).astype(np.int32)
    x = images.astype(np.float32) / 255.0
    parts = [attrs.partition == PARTITIONS[p] for p in ("train", "val", "test")]
    (trx, try_), (vx, vy), (tex, tey) = [(x[m], labels[m]) for m in parts]
    return CelebA(trx, try_, vx, vy, tex, tey, attribute, str(folder))
