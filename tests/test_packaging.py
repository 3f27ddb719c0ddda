"""The install a user runs is the one CI runs, and its pins sit inside the package's bounds."""
import re
import tomllib
from pathlib import Path

from packaging.requirements import Requirement

REPO = Path(__file__).resolve().parents[1]


def _pins() -> dict[str, str]:
    pins = {}
    for line in (REPO / "constraints.txt").read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            name, version = line.split("==")
            pins[name.lower().replace("_", "-")] = version
    return pins


def test_ci_runs_the_readmes_test_command():
    readme = (REPO / "README.md").read_text()
    block = readme.split("## The two commands", 1)[1].split("```bash", 1)[1].split("```", 1)[0]
    commands = [ln for ln in block.splitlines() if ln.strip() and not ln.startswith("#")]
    assert len(commands) == 2 and all("-c constraints.txt" in c for c in commands)
    ci = [ln for ln in (REPO / ".ci" / "run").read_text().splitlines()
          if ln and not ln.startswith("#")]
    assert commands[1] in ci


def test_every_pin_is_within_the_packages_bounds():
    deps = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["dependencies"]
    reqs = {Requirement(d).name.lower(): Requirement(d) for d in deps}
    pins = _pins()
    for name in ("jax", "flax", "optax", "orbax-checkpoint", "chex", "mujoco", "mujoco-mjx"):
        assert name in pins, f"{name} is not pinned in constraints.txt"
        assert reqs[name].specifier.contains(pins[name]), (name, pins[name], reqs[name])
        assert re.search(r"<", str(reqs[name].specifier)), f"{name} has no upper bound"
