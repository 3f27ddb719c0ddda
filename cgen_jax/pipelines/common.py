"""What every pipeline shares: the preset mechanism, the command-line plumbing, stage timing."""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import hashlib
import json
import os
import pickle
import shutil
import sys
import time
from pathlib import Path
from typing import Callable, Mapping, Sequence, TypeVar

import jax
import numpy as np

from cgen_jax import checkpoint, train
from cgen_jax.io import DataError, as_written, atomic_write, write_json

C = TypeVar("C")


def pick(presets: Mapping[str, C], name: str, **overrides) -> C:
    """The preset ``name`` with fields overridden (``None`` values are ignored).

    Raises:
      ValueError: one line, for an unknown preset or field.
    """
    if name not in presets:
        raise ValueError(f"unknown preset {name!r}; choose one of {', '.join(presets)}")
    cfg = presets[name]
    fields = {f.name for f in dataclasses.fields(cfg)}
    unknown = sorted(set(overrides) - fields)
    if unknown:
        raise ValueError(f"unknown config field(s) {', '.join(unknown)}; "
                         f"fields are {', '.join(sorted(fields))}")
    return dataclasses.replace(cfg, **{k: v for k, v in overrides.items() if v is not None})


def device_kind() -> str:
    """The first device's kind (``cpu``, ``NVIDIA H100 80GB HBM3``, ...), for results files."""
    return str(jax.devices()[0].device_kind)


PACKAGES = ("jax", "jaxlib", "flax", "optax", "orbax-checkpoint", "chex", "mujoco",
            "mujoco-mjx", "numpy")


def provenance() -> dict:
    """What made a result: the package versions, the device and its count, the host's CPU,
    ``XLA_FLAGS``, and the git commit of this checkout with whether its tree was clean (None
    where it is no repository, e.g. a copy without .git).

    A copy of a checkout whose .git is not the source's (a remote machine's copy of the work
    tree) names the source's commit in ``CGEN_COMMIT`` and, when the source's tree was clean,
    ``CGEN_CLEAN=1``: they are recorded instead of the copy's git state, with
    ``"commit_from": "CGEN_COMMIT"``.

    In a script (``main_guard``) the git state is the one its process started from
    (``fixed_source``), so a commit or an edit while a long run goes on is not taken for its
    source."""
    import importlib.metadata as md

    versions = {}
    for name in PACKAGES:
        try:
            versions[name] = md.version(name)
        except md.PackageNotFoundError:
            versions[name] = None
    commit, clean, given = _SOURCE_AT_START or _source()
    return {"versions": versions, "device": device_kind(), "backend": jax.default_backend(),
            "device_count": jax.device_count(), "host_cpu": host_cpu(),
            "commit": commit, "clean": clean, "xla_flags": os.environ.get("XLA_FLAGS", ""),
            **given}


def _source() -> tuple[str | None, bool | None, dict]:
    """(commit, clean, how it was given) of this checkout now (see ``provenance``)."""
    import subprocess

    root = Path(__file__).resolve().parents[2]
    commit = clean = None
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True,
                                text=True, timeout=10, check=True).stdout.strip() or None
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               cwd=root, capture_output=True, text=True, timeout=10,
                               check=True).stdout.strip()
        clean = not dirty
    except (OSError, subprocess.SubprocessError):
        pass
    if os.environ.get("CGEN_COMMIT"):
        return os.environ["CGEN_COMMIT"], os.environ.get("CGEN_CLEAN") == "1", {
            "commit_from": "CGEN_COMMIT"}
    return commit, clean, {}


_SOURCE_AT_START: tuple | None = None


@contextlib.contextmanager
def fixed_source():
    """Within it, ``provenance`` reports the git state of the moment it was entered
    (``main_guard`` enters it as a script starts)."""
    global _SOURCE_AT_START
    before, _SOURCE_AT_START = _SOURCE_AT_START, _source()
    try:
        yield
    finally:
        _SOURCE_AT_START = before


DETERMINISTIC_GPU = "--xla_gpu_deterministic_ops=true"


def deterministic_gpu(environ=None, *, started: bool | None = None) -> bool:
    """Ask XLA for deterministic GPU kernels: append ``DETERMINISTIC_GPU`` to ``XLA_FLAGS``
    unless it already names ``xla_gpu_deterministic_ops`` (set it ``=false`` to opt out). With
    it, two processes (and two H100 machines on two days) trained the robustness GPU preset's
    demos, controllers, VAE and critic bit for bit alike, in the same time as without it
    (docs/results/gpu_determinism at d6bda9f). No effect on the CPU.

    XLA reads the flag when JAX starts its backends, so this does nothing once they have
    started (``started``: whether they have; None asks JAX) and returns whether the flag is in
    force, so ``provenance``'s record of ``XLA_FLAGS`` stays true. The experiments call it
    first (``main_guard``)."""
    env = os.environ if environ is None else environ
    flags = env.get("XLA_FLAGS", "")
    if "xla_gpu_deterministic_ops" in flags:
        return DETERMINISTIC_GPU in flags.split()
    if started is None:
        from jax._src import xla_bridge
        started = xla_bridge.backends_are_initialized()
    if started:
        return False
    env["XLA_FLAGS"] = f"{flags} {DETERMINISTIC_GPU}".strip()
    return True


def host_cpu() -> str:
    """The host's CPU model and core count (XLA:CPU's code, so its float rounding, follows the
    CPU: a CPU result names the machine it came from)."""
    import os
    import platform

    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{model}, {os.cpu_count()} cores"


def finished_results(path, *, seed: int, config=None) -> dict | None:
    """The ``results.json`` at ``path`` when it is readable, of ``seed`` and, with ``config``
    (a config dataclass), of that config; else None. The check every ``--seeds`` read-back
    starts from (the config compared by ``same_config``)."""
    try:
        r = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None
    if r.get("seed") != seed or (config is not None and not same_config(r.get("config"),
                                                                         config)):
        return None
    return r


def same_config(saved, config, ignore: tuple[str, ...] = ()) -> bool:
    """Whether ``saved`` (a run's JSON config) is ``config`` (a config dataclass), the fields
    ``ignore`` aside. A field ``saved`` lacks (added to the dataclass since) counts as equal
    when ``config`` holds that field's default, which keeps the old behaviour."""
    if not isinstance(saved, dict):
        return False
    saved = {k: v for k, v in saved.items() if k not in ignore}
    want = {k: v for k, v in as_written(dataclasses.asdict(config)).items() if k not in ignore}
    defaults = {f.name: as_written(f.default) for f in dataclasses.fields(config)
                if f.default is not dataclasses.MISSING}
    new = {k for k in set(want) - set(saved) if k in defaults and want[k] == defaults[k]}
    return {k: v for k, v in want.items() if k not in new} == saved


def mean_ci(d: dict, fmt: str = ".3f", missing: str = "–") -> str:
    """A summary entry (``metrics.over_seeds``, ``paired_difference``) as ``mean [lo, hi]``
    in ``fmt``: the interval left out where there is none (one seed), ``missing`` where there
    is no mean."""
    if d.get("mean") is None:
        return missing
    ci = d.get("ci")
    return f"{d['mean']:{fmt}}" + (f" [{ci[0]:{fmt}}, {ci[1]:{fmt}}]" if ci else "")


def run_record(r: dict) -> dict:
    """What a summary over seeds keeps of each run's ``results.json``: its seed, device,
    commit, clean flag, versions and host CPU (``provenance``; None where the run predates it)."""
    prov = r.get("provenance") or {}
    return {"seed": r.get("seed"), "device": r.get("device"),
            **{k: prov.get(k) for k in ("commit", "clean", "versions", "host_cpu")}}


def runs_line(summary: dict) -> str:
    """One line naming the seeds, devices, jax versions and commits of a summary's runs
    (``run_record``s), "+dirty" after a commit whose tree was not clean."""
    runs = summary.get("runs", [])
    devices = sorted({str(r.get("device")) for r in runs})
    commits = sorted({"unrecorded" if not r.get("commit") else r["commit"][:7] + {
        True: "", False: "+dirty"}.get(r.get("clean"), "?") for r in runs})
    jax_v = sorted({str((r.get("versions") or {}).get("jax") or "unrecorded") for r in runs})
    return (f"seeds {', '.join(map(str, summary['seeds']))}; {' / '.join(devices)}; "
            f"jax {' / '.join(jax_v)}; commit {' / '.join(commits)}")


class Stages:
    """Named stages of a run: prints each as it starts and records its wall time.

    Example:
      >>> stages = Stages("mnist")
      >>> with stages("pretrain_generator", "pre-training G"):
      ...     ...
      >>> stages.timings_s  # {"pretrain_generator_s": 12.3}
    """

    def __init__(self, name: str, log: Callable[[str], object] = print):
        self.name, self.log, self.timings_s = name, log, {}

    @contextlib.contextmanager
    def __call__(self, key: str, message: str | None = None):
        self.log(f"[{self.name}] {message or key.replace('_', ' ')}")
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.timings_s[f"{key}_s"] = round(time.perf_counter() - t0, 3)


def cached(path: Path, spec: dict, train_fn: Callable[[], tuple[object, dict]]):
    """``train_fn() -> (params, report)``, or both restored from ``path`` when a run with the
    same ``spec`` saved them there (``path.json`` holds the spec and the report)."""
    path = Path(path)
    meta = path.parent / f"{path.name}.json"
    spec = as_written(spec)
    if path.is_dir() and meta.is_file():
        saved = json.loads(meta.read_text())
        if saved.get("spec") == spec:
            return checkpoint.restore(path), {**saved["report"], "reused_checkpoint": True}
    # Training checkpoints (every fit inside train_fn, each epoch) go to path.partial/, keyed
    # by the spec: a run killed mid-way resumes there; a finished one removes it.
    with resumable(path.parent / f"{path.name}.partial", spec):
        params, report = train_fn()
        checkpoint.save(path, params)
        write_json(meta, {"spec": spec, "report": report})
    return params, report


def digest(*trees) -> str:
    """SHA-256 of the arrays (their dtypes, shapes and bytes) and other leaves of ``trees``:
    what a cached result was computed from."""
    h = hashlib.sha256()
    for leaf in jax.tree.leaves(trees):
        if jax.dtypes.issubdtype(getattr(leaf, "dtype", None), jax.dtypes.prng_key):
            leaf = jax.random.key_data(leaf)
        a = np.asarray(leaf)
        h.update(f"{a.dtype}{a.shape}".encode())
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def source_digest() -> str:
    """SHA-256 of the package's Python sources: a cached result is stale once the code moves."""
    h = hashlib.sha256()
    root = Path(__file__).resolve().parents[1]
    for f in sorted(root.rglob("*.py")):
        h.update(str(f.relative_to(root)).encode())
        h.update(f.read_bytes())
    return h.hexdigest()


def cached_result(path: Path, spec: dict, compute: Callable[[], object]):
    """``compute()``, or what an earlier call with the same ``spec`` (JSON-able; include the
    inputs' ``digest`` and the ``source_digest``) pickled at ``path``. Returns (value, reused).
    The file is written atomically, after ``compute`` returns."""
    path = Path(path)
    spec = as_written(spec)
    if path.is_file():
        try:
            with open(path, "rb") as f:
                saved_spec, value = pickle.load(f)
            if saved_spec == spec:
                return value, True
        except Exception:  # noqa: BLE001  (a truncated or foreign file: compute again)
            pass
    value = compute()
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(path) as f:
        pickle.dump((spec, value), f, protocol=pickle.HIGHEST_PROTOCOL)
    return value, False


@contextlib.contextmanager
def resumable(directory: Path, spec: dict):
    """A block whose ``train.fit`` calls checkpoint into ``directory`` (``train.resume_scope``)
    and resume from it when a run with the same ``spec`` was killed there before; a stale
    folder (another spec) is removed first, and the folder is removed when the block
    completes."""
    directory = Path(directory)
    spec = as_written(spec)
    spec_file = directory / "spec.json"
    if directory.is_dir() and (not spec_file.is_file()
                               or json.loads(spec_file.read_text()) != spec):
        shutil.rmtree(directory)

    def first():  # written when a training starts: a run refused earlier leaves nothing
        directory.mkdir(parents=True, exist_ok=True)
        if not spec_file.is_file():
            write_json(spec_file, spec)

    with train.resume_scope(directory, first):
        yield directory
    shutil.rmtree(directory, ignore_errors=True)


def base_parser(description: str, presets: Sequence[str], *, data_dir: bool = True,
                default: str = "quick") -> argparse.ArgumentParser:
    """A parser with the flags every experiment takes: --preset (``default`` when not given),
    --seed, --out, --no-progress, and --data-dir for those that read a dataset."""
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--preset", choices=list(presets), default=default,
                   help=f"configuration preset (default: {default})")
    p.add_argument("--seed", type=int, default=0, help="PRNG seed (default: 0)")
    p.add_argument("--out", default=None, help="output folder (default: runs/<experiment>)")
    if data_dir:
        p.add_argument("--data-dir", default=None,
                       help="dataset folder (default: $CGEN_DATA_DIR/<dataset>, then the cache)")
    p.add_argument("--no-progress", action="store_true", help="hide progress bars")
    return p


def main_guard(fn: Callable[[], object]) -> int:
    """Run ``fn`` with deterministic GPU kernels (``deterministic_gpu``); a data or
    configuration error prints one line on stderr and exits 2. The results' provenance names
    the git state the script started from (``fixed_source``)."""
    deterministic_gpu()
    try:
        with fixed_source():
            fn()
    except (DataError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


TIMING_WORDS = ("time", "timing", "_s", "ms_per", "memory", "rss", "reused")


def without_timings(obj):
    """``obj`` (a results dict) without the fields that are measurements of the machine rather
    than results: names containing "time" / "timing" / "memory" / "rss" / "ms_per",
    ending in "_s", and "reused" / "reused_checkpoint". Two runs with the same seed must agree on the
    rest exactly."""
    if isinstance(obj, dict):
        return {k: without_timings(v) for k, v in obj.items()
                if not (any(w in k for w in TIMING_WORDS if w != "_s") or k.endswith("_s"))}
    if isinstance(obj, list):
        return [without_timings(v) for v in obj]
    return obj
