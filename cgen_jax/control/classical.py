"""Moved: see ``cgen_jax._moved``."""
from cgen_jax._moved import alias

alias(__name__)
