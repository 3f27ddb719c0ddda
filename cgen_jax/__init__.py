"""cgen_jax: counterfactual generation (cGen) for robustness in robot control, in JAX / Flax."""

from cgen_jax import checkpoint, classification, data, losses, metrics, nets, train
from cgen_jax.classification import ClassTask, Config, get_config, run
from cgen_jax.losses import LossParts, d_c, d_g, d_p

__all__ = ["ClassTask", "Config", "LossParts", "checkpoint", "classification", "d_c", "d_g",
           "d_p", "data", "get_config", "losses", "metrics", "nets", "run", "train"]
__version__ = "0.1.0"
