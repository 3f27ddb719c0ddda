"""Learned predictors (``predictors``: the CNN controllers and surrogates of both scenes).

The scene-specific controllers moved into their scene's room: the arm's classical vision
controller to ``cgen_jax.scenes.arm.controller``, the Husky's closed-loop MPC and goals to
``cgen_jax.scenes.husky.controller`` / ``goals``; ``cgen_jax.control.classical``, ``mpc`` and
``goals`` are deprecated aliases of them (``cgen_jax._moved``).
"""

from cgen_jax._moved import package_getattr
from cgen_jax.control import predictors

__all__ = ["predictors"]


def __getattr__(name):  # cgen_jax.control.mpc etc.: the deprecated aliases
    return package_getattr(__name__, name)
