"""Controllers: the arm's classical vision controller, learned predictors, closed-loop MPC, goals."""

from cgen_jax.control import classical, goals, mpc, predictors

__all__ = ["classical", "goals", "mpc", "predictors"]
