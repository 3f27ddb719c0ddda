"""The arm reaching scene: ``sim`` (the MJX scene and its images), ``controller`` (the
classical vision controller, the scene's demonstrator), ``verify`` (a counterfactual image
parsed back into a scene and executed in MJX)."""

from cgen_jax.scenes.arm import controller, sim, verify

__all__ = ["controller", "sim", "verify"]
