"""The Husky navigation scene: ``sim`` (the MJX scene, its decks and images), ``demos`` (the
scripted demonstrator), ``controller`` (a learned predictor's MPC closed loop), ``goals`` (the
goals t_r), ``space`` (the scene space a counterfactual deck is searched in and decoded
from) and ``verify`` (a counterfactual deck driven in MJX)."""

import importlib

__all__ = ["controller", "demos", "goals", "sim", "space", "verify"]


def __getattr__(name):  # the modules load on first use: one of them does not pull in the rest
    if name in __all__:
        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
