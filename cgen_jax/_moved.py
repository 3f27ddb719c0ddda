"""The old module paths of the scene code (before 2026-12-25), kept as aliases for a while.

``cgen_jax.sim.husky`` is now ``cgen_jax.scenes.husky.sim``, and so on (``MOVED``). Importing
an old path warns once (``DeprecationWarning``) and gives the new module itself, so that
attributes and monkeypatches are shared.
"""

from __future__ import annotations

import importlib
import sys
import warnings

MOVED = {
    "cgen_jax.sim.arm": "cgen_jax.scenes.arm.sim",
    "cgen_jax.sim.husky": "cgen_jax.scenes.husky.sim",
    "cgen_jax.sim.demos": "cgen_jax.scenes.husky.demos",
    "cgen_jax.sim.husky_space": "cgen_jax.scenes.husky.space",
    "cgen_jax.sim.render": "cgen_jax.scenes.render",
    "cgen_jax.sim.datasets": "cgen_jax.scenes.datasets",
    "cgen_jax.control.classical": "cgen_jax.scenes.arm.controller",
    "cgen_jax.control.mpc": "cgen_jax.scenes.husky.controller",
    "cgen_jax.control.goals": "cgen_jax.scenes.husky.goals",
    "cgen_jax.verify": "cgen_jax.scenes.arm.verify",
    "cgen_jax.verify_husky": "cgen_jax.scenes.husky.verify",
}


def package_getattr(package: str, name: str):
    """``package.name`` for an old package (``cgen_jax.sim``): its moved module, imported."""
    if f"{package}.{name}" in MOVED:
        return importlib.import_module(f"{package}.{name}")
    raise AttributeError(f"module {package!r} has no attribute {name!r}")


def alias(old: str):
    """Make the module being imported as ``old`` the module ``MOVED[old]``; returns it."""
    new = MOVED[old]
    warnings.warn(f"{old} moved to {new}; import that instead", DeprecationWarning,
                  stacklevel=3)
    module = importlib.import_module(new)
    sys.modules[old] = module
    return module
