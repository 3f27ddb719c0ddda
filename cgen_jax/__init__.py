"""cgen_jax: counterfactual generation (cGen) for robustness in robot control, in JAX / Flax."""

import importlib
import importlib.metadata
import os


def _avoid_known_xla_cpu_crash() -> None:
    """jaxlib 0.10.2 to 0.11.1's XLA:CPU "ynn" fusion segfaults, on a worker thread, on some
    rank >= 7 multiply-reduce programs (jax-ml/jax#39257, #40412); the fault lands wherever the
    main thread is, e.g. compiling the next program (it killed a CI run here). XLA reads its
    flags when its CPU client starts, after this import: the flag below turns that fusion off
    on the affected versions, unless the user's own ``XLA_FLAGS`` names it."""
    try:
        v = tuple(int(x) for x in importlib.metadata.version("jaxlib").split(".")[:3])
    except (importlib.metadata.PackageNotFoundError, ValueError):
        return
    flags = os.environ.get("XLA_FLAGS", "")
    if (0, 10, 2) <= v < (0, 11, 2) and "xla_cpu_experimental_ynn_fusion_type" not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} --xla_cpu_experimental_ynn_fusion_type=".strip()


_avoid_known_xla_cpu_crash()

from cgen_jax import cgen, checkpoint, data, io, losses, metrics, nets, train
from cgen_jax.cgen import CGenSteps, make_cgen_steps, train_cgen
from cgen_jax.losses import LossParts, Weights, classification_weights, d_c, d_g, d_p, \
    regression_weights
from cgen_jax.train import fit

# Loaded on first use: the MuJoCo-backed parts (``cgen_jax.scenes``, ``cgen_jax.control``), so
# that importing the package does not start MuJoCo / MJX, and the experiment pipelines and
# figures (``cgen_jax.pipelines``, ``cgen_jax.plots``), which import matplotlib.
_LAZY = ("control", "pipelines", "plots", "scenes", "sim")


def __getattr__(name):
    if name in _LAZY:
        return importlib.import_module(f"cgen_jax.{name}")
    raise AttributeError(f"module 'cgen_jax' has no attribute {name!r}")


__all__ = ["CGenSteps", "LossParts", "Weights", "cgen", "checkpoint", "classification_weights",
           "control", "d_c", "d_g", "d_p", "data", "fit", "io", "losses", "make_cgen_steps",
           "metrics", "nets", "pipelines", "plots", "regression_weights", "scenes", "train",
           "train_cgen"]
__version__ = "0.3.0"
