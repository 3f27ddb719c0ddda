"""Simulated scenes in MuJoCo MJX, the top-down renderer, the scripted demonstrator, datasets."""

from cgen_jax.sim import demos, husky, render

__all__ = ["demos", "husky", "render"]
