"""The arm reaching scene: ``sim`` (the MJX scene and its images), ``controller`` (the
classical vision controller, the scene's demonstrator), ``verify`` (a counterfactual image
parsed back into a scene and executed in MJX)."""

import importlib

__all__ = ["controller", "sim", "verify"]


def __getattr__(name):  # the modules load on first use: one of them does not pull in the rest
    if name in __all__:
        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
