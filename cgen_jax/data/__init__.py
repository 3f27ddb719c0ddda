"""Real dataset loaders: MNIST (IDX) and CelebA (standard aligned layout)."""

from cgen_jax.data.celeba import CelebA, load_celeba, read_attributes
from cgen_jax.data.common import DataError
from cgen_jax.data.mnist import MNIST, download_mnist, load_mnist, read_idx

__all__ = ["CelebA", "DataError", "MNIST", "download_mnist", "load_celeba", "load_mnist",
           "read_attributes", "read_idx"]
