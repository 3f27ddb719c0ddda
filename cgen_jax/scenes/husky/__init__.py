"""The Husky navigation scene: ``sim`` (the MJX scene, its decks and images), ``demos`` (the
scripted demonstrator), ``controller`` (a learned predictor's MPC closed loop), ``goals`` (the
goals t_r), ``space`` (the scene space a counterfactual deck is searched in and decoded
from) and ``verify`` (a counterfactual deck driven in MJX)."""

from cgen_jax.scenes.husky import controller, demos, goals, sim, space, verify

__all__ = ["controller", "demos", "goals", "sim", "space", "verify"]
