"""Shared fixtures: a PRNG key, the shared real-data folders (skip when absent)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

# No persistent XLA compilation cache: with one shared by the xdist workers (it made the suite
# 27 -> 17 min), full runs of 2026-12-21 and 22 lost a worker to a segfault four times, each
# in jaxlib 0.10.2's compile_or_get_cached (three compiling an entry to write, one
# deserialising one), each in a test that passes alone. Without it, the fifth (CI, 2026-12-22)
# crashed a worker too; so a test whose worker crashes runs once more (tests/crash_rerun.py).
# The tiny test programs spend far longer being compiled than run, so the test run compiles
# for speed of compiling (a flag the user's own XLA_FLAGS sets wins):
# - LLVM at -O1 instead of -O2 (a tiny CelebA run from nothing: 163 s -> 108 s on two cores);
# - XLA:CPU's older loop emitters instead of its fusion emitters (the Husky scene's MJX step:
#   11 s -> 5.4 s to compile, the same 2.5 ms to run; the tiny CelebA run 87 s -> 72 s).
# An XLA build that does not know a flag aborts the process, so the controller tries them once
# in a subprocess first (about 2 s); the xdist workers inherit the result.
# (XLA:CPU's "ynn" fusion is turned off by `import cgen_jax` itself, on the jaxlib versions
# whose fusion segfaults; every test module imports it before any test runs.)
_SPEED = [f"--{f}={v}" for f, v in (("xla_backend_optimization_level", "1"),
                                    ("xla_cpu_use_fusion_emitters", "false"))
          if f not in os.environ.get("XLA_FLAGS", "")]


_WITH_SPEED = " ".join([os.environ.get("XLA_FLAGS", ""), *_SPEED]).strip()


def _xla_takes(xla_flags: str) -> bool:
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "XLA_FLAGS": xla_flags}
    probe = "import jax.numpy as jnp; jnp.zeros(2).block_until_ready()"
    try:
        return subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True,
                              timeout=300).returncode == 0
    except subprocess.TimeoutExpired:
        return False


if _SPEED and "CGEN_XLA_PROBED" not in os.environ and _xla_takes(_WITH_SPEED):
    os.environ["XLA_FLAGS"] = _WITH_SPEED
os.environ["CGEN_XLA_PROBED"] = "1"  # once per test run, whatever the answer

import jax  # noqa: E402  (after the XLA flags)
import pytest  # noqa: E402

from tests.crash_rerun import *  # noqa: E402,F403  (a crashed xdist worker's test reruns once)


REPO = Path(__file__).resolve().parents[1]


def shared_data_root() -> Path | None:
    """``$CGEN_DATA_DIR`` if set, else ``../shared/data`` next to the repository."""
    env = os.environ.get("CGEN_DATA_DIR")
    for cand in ([Path(env)] if env else []) + [REPO.parent / "shared" / "data"]:
        if cand.is_dir():
            return cand
    return None


@pytest.fixture
def key():
    return jax.random.key(0)


@pytest.fixture(scope="session")
def mnist_dir() -> Path:
    root = shared_data_root()
    d = root / "mnist" if root else None
    if d is None or not (d / "t10k-images-idx3-ubyte.gz").is_file():
        pytest.skip("real MNIST folder not found (set CGEN_DATA_DIR)")
    return d


@pytest.fixture(scope="session")
def celeba_dir() -> Path:
    root = shared_data_root()
    for name in ("celeba", "celeba_subset"):
        d = root / name if root else None
        if d is not None and (d / "list_attr_celeba.txt").is_file():
            return d
    pytest.skip("real CelebA folder not found (set CGEN_DATA_DIR)")


@pytest.fixture(autouse=True)
def _isolated_cache(tmp_path_factory, monkeypatch):
    """Keep every test's cache writes out of the user's ~/.cache."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path_factory.getbasetemp() / "xdg_cache"))


@pytest.fixture(scope="session")
def tiny_data(tmp_path_factory):
    """The ``tiny`` simulated datasets, generated once per test session: (folder, summary)."""
    from cgen_jax.pipelines import make_data

    out = tmp_path_factory.mktemp("data_tiny")
    return out, make_data.run(make_data.get_config("tiny"), out, seed=1, preset="tiny",
                              progress=False)
