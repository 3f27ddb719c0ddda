"""cgen_jax: counterfactual generation (cGen) for robustness in robot control, in JAX / Flax."""

import importlib

from cgen_jax import checkpoint, classification, data, losses, metrics, nets, train
from cgen_jax.classification import ClassTask, Config, get_config, run
from cgen_jax.losses import LossParts, d_c, d_g, d_p

# The MuJoCo-backed parts load on first use (``cgen_jax.sim``, ``cgen_jax.control``,
# ``cgen_jax.controllers``), so that importing the package does not start MuJoCo / MJX.
_LAZY = ("control", "controllers", "sim")


def __getattr__(name):
    if name in _LAZY:
        return importlib.import_module(f"cgen_jax.{name}")
    raise AttributeError(f"module 'cgen_jax' has no attribute {name!r}")


__all__ = ["ClassTask", "Config", "LossParts", "checkpoint", "classification", "control",
           "controllers", "d_c", "d_g", "d_p", "data", "get_config", "losses", "metrics", "nets",
           "run", "sim", "train"]
__version__ = "0.2.0"
