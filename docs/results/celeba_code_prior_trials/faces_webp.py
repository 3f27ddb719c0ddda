"""Carry the CelebA subset to the device in under the 64 MiB a call may take (exploratory tool).

The subset's JPEGs (47 MB) and the repository (24 MB) together exceed it, so the decoded 64 px
uint8 faces (the loader's own cache array, crop 148, exactly what a run on this machine reads)
travel as lossless WebP (33 MB), and are put back bit for bit into the device's loader cache.

  here:   python faces_webp.py pack SRC_CELEBA_DIR .devdata/celeba_subset
  there:  python faces_webp.py unpack .devdata/celeba_subset
"""
import io
import pathlib
import shutil
import sys

import numpy as np
from PIL import Image

from cgen_jax.data import celeba as cd

LISTS = ("list_attr_celeba.txt", "list_eval_partition.txt")


def cache_path(folder):
    """The loader's cache file for ``folder`` at 64 px (crop 148, as load_celeba keys it)."""
    return cd.image_cache_path(folder, cd.read_attributes(folder).files, 148, 64)


def pack(src, dst):
    src = cd.find_celeba_dir(src)
    cached = cache_path(src)
    faces = (np.load(cached) if cached.is_file()
             else cd.load_images(src, cd.read_attributes(src).files, 148, 64, False))
    blobs = []
    for im in faces:
        b = io.BytesIO()
        Image.fromarray(im).save(b, "WEBP", lossless=True, quality=50, method=2)
        blobs.append(np.frombuffer(b.getvalue(), np.uint8))
    dst = pathlib.Path(dst)
    dst.mkdir(parents=True, exist_ok=True)
    for f in LISTS:
        shutil.copy(src / f, dst / f)
    np.savez(dst / "faces_webp.npz", data=np.concatenate(blobs),
             offsets=np.cumsum([0] + [len(b) for b in blobs]))
    print(f"{len(blobs)} faces, {sum(map(len, blobs)) / 1e6:.1f} MB")


def unpack(folder):
    folder = pathlib.Path(folder)
    z = np.load(folder / "faces_webp.npz")
    data, off = z["data"], z["offsets"]
    faces = np.stack([np.asarray(Image.open(io.BytesIO(data[a:b].tobytes())))
                      for a, b in zip(off[:-1], off[1:])])
    path = cache_path(folder)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.save(path, faces)
    print(f"{faces.shape} -> {path}")


if __name__ == "__main__":
    {"pack": lambda: pack(sys.argv[2], sys.argv[3]), "unpack": lambda: unpack(sys.argv[2])}[sys.argv[1]]()
