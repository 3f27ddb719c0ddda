"""Moved to ``cgen_jax.scenes``: its modules are deprecated aliases (``cgen_jax._moved``)."""

import warnings

from cgen_jax._moved import package_getattr

warnings.warn("cgen_jax.sim moved to cgen_jax.scenes (cgen_jax.scenes.husky.sim, ...); import "
              "that instead", DeprecationWarning, stacklevel=2)


def __getattr__(name):
    return package_getattr(__name__, name)
