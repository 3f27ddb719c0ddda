"""cgen_jax: counterfactual generation (cGen) for robustness in robot control, in JAX / Flax."""

import importlib

from cgen_jax import cgen, checkpoint, data, io, losses, metrics, nets, train
from cgen_jax.cgen import CGenSteps, make_cgen_steps, train_cgen
from cgen_jax.losses import LossParts, Weights, classification_weights, d_c, d_g, d_p, \
    regression_weights
from cgen_jax.train import fit

# Loaded on first use: the MuJoCo-backed parts (``cgen_jax.sim``, ``cgen_jax.control``), so
# that importing the package does not start MuJoCo / MJX, and the experiment pipelines and
# figures (``cgen_jax.pipelines``, ``cgen_jax.plots``), which import matplotlib.
_LAZY = ("control", "pipelines", "plots", "sim")


def __getattr__(name):
    if name in _LAZY:
        return importlib.import_module(f"cgen_jax.{name}")
    raise AttributeError(f"module 'cgen_jax' has no attribute {name!r}")


__all__ = ["CGenSteps", "LossParts", "Weights", "cgen", "checkpoint", "classification_weights",
           "control", "d_c", "d_g", "d_p", "data", "fit", "io", "losses", "make_cgen_steps",
           "metrics", "nets", "pipelines", "plots", "regression_weights", "sim", "train",
           "train_cgen"]
__version__ = "0.3.0"
