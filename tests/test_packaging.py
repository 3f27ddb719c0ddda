"""The install a user runs is the one CI runs, its pins sit inside the package's bounds, and it
runs around the known crash of the jaxlib it pins."""
import json
import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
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


def test_importing_the_package_avoids_the_known_xla_cpu_crash():
    # jax-ml/jax#40412's reproducer: a segfault on jaxlib 0.10.2 unless `import cgen_jax` has
    # turned XLA:CPU's ynn fusion off (the test run's own XLA_FLAGS are left out here).
    prog = ("import cgen_jax, jax, jax.numpy as jnp\n"
            "u, v = jax.random.normal(jax.random.key(0), (2, 3, 1, 2, 2, 8, 8, 8))\n"
            "print(jax.jit(lambda a, b: jnp.sum(a * b, axis=3))(u, v).shape)\n")
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    run = subprocess.run([sys.executable, "-c", prog], env={**env, "JAX_PLATFORMS": "cpu"},
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0 and "(3, 1, 2, 8, 8, 8)" in run.stdout, run.stderr[-2000:]


def _pytest_in(folder: Path, *args: str, always: bool = False) -> subprocess.CompletedProcess:
    (folder / "conftest.py").write_text(
        f"import sys\nsys.path.insert(0, {str(REPO)!r})\nfrom tests.crash_rerun import *\n")
    (folder / "test_it.py").write_text(
        "import os, pathlib\n"
        "def test_a():\n    pass\n"
        "def test_crashes(tmp_path_factory):\n"
        "    mark = pathlib.Path(os.environ['CRASH_MARK'])\n"
        "    if os.environ['CRASH_ALWAYS'] == '1' or not mark.exists():\n"
        "        mark.touch()\n        os.abort()\n")
    return subprocess.run([sys.executable, "-m", "pytest", "-p", "no:cacheprovider", "-n", "1",
                           "--dist", "loadfile", "-q", "-c", "/dev/null", "--rootdir",
                           str(folder), *args, str(folder)],
                          cwd=folder, capture_output=True, text=True, timeout=300,
                          env={**os.environ, "CRASH_MARK": str(folder / "crashed"),
                               "CRASH_ALWAYS": "1" if always else "0"})


def test_a_crashed_worker_reruns_its_test_once(tmp_path):
    # A first crash of the worker process is a rerun, decided by the test's second run; a test
    # that crashes its worker again fails the run (xdist then re-queues it until its
    # worker-restart limit), and so does a crash whose test never runs again.
    for name in ("once", "always", "no_restart"):
        (tmp_path / name).mkdir()
    run = _pytest_in(tmp_path / "once")
    assert run.returncode == 0, run.stdout[-3000:]
    assert "1 rerun" in run.stdout and "RERUN test_it.py::test_crashes" in run.stdout
    run = _pytest_in(tmp_path / "always", always=True)
    assert run.returncode == 1 and " failed" in run.stdout, run.stdout[-3000:]
    run = _pytest_in(tmp_path / "no_restart", "--max-worker-restart", "0")
    assert run.returncode == 1 and "CRASHED test_it.py::test_crashes" in run.stdout, \
        run.stdout[-3000:]


def test_the_readmes_tables_are_what_their_json_gives(tmp_path):
    import json

    from cgen_jax.pipelines import reproduce as rp
    from tests.test_experiments import _load_script
    script = _load_script("reproduce")
    assert script.main(["--check"]) == 0, "run `python experiments/reproduce.py --tables`"
    # the tables come from the JSON alone: copied elsewhere it gives the same README, and a
    # number moved in it moves the table
    readme = (REPO / "README.md").read_text()
    # (the augmentation's row also reads its seeds' runs, whose config it checks)
    for path in [*REPO.glob("docs/results/*_seeds/seeds.json"),
                 *REPO.glob("docs/results/robustness_augment_*_seeds/seed_*/results.json")]:
        (tmp_path / path.parent.relative_to(REPO)).mkdir(parents=True, exist_ok=True)
        (tmp_path / path.relative_to(REPO)).write_text(path.read_text())
    assert rp.render(readme, tmp_path) == readme
    results = (REPO / "docs" / "RESULTS.md").read_text()
    assert rp.render(results, tmp_path) == results
    for name, key, doc in (("robustness", None, readme), ("mnist", "validity_both", results)):
        path = tmp_path / rp.EXPERIMENTS[name].folder("quick") / "seeds.json"
        s = json.loads(path.read_text())
        if key is None:
            s["controllers"]["a"]["cf_loss"]["mean"] += 1.0
        else:
            s[key]["mean"] -= 0.1
        path.write_text(json.dumps(s))
        assert rp.render(doc, tmp_path) != doc
        path.write_text(json.dumps(json.loads((REPO / path.relative_to(tmp_path)).read_text())))


# The package's layers: the generic modules (the cGen game, searches, networks, metrics, I/O)
# know no scene; the library (everything but the pipelines) knows no pipeline.
SCENES = ("cgen_jax.scenes", "cgen_jax.sim", "cgen_jax.control.classical", "cgen_jax.control.mpc",
          "cgen_jax.control.goals", "cgen_jax.verify", "cgen_jax.verify_husky")
GENERIC = ("nets", "losses", "train", "cgen", "search", "metrics", "robustness", "plots", "io",
           "checkpoint", "data")


def _imports(path: Path) -> set[str]:
    """Every module ``path`` imports, at any depth of its code (``from cgen_jax import sim``
    counts as ``cgen_jax.sim``)."""
    return _imports_of(path.read_text())


def _imports_of(source: str) -> set[str]:
    import ast

    found = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            found.add(node.module)
            found |= {f"{node.module}.{a.name}" for a in node.names}
    return found


def _under(name: str, prefixes) -> bool:
    return any(name == p or name.startswith(p + ".") for p in prefixes)


def test_generic_modules_import_no_scene_and_the_library_no_pipeline():
    pkg = REPO / "cgen_jax"
    bad = []
    for f in sorted(pkg.rglob("*.py")):
        mod = ".".join(f.relative_to(REPO).with_suffix("").parts).removesuffix(".__init__")
        rel = mod.removeprefix("cgen_jax.")
        imports = _imports(f)
        if _under(rel, GENERIC):
            bad += [f"{mod} imports the scene module {i}" for i in imports if _under(i, SCENES)]
        if not _under(mod, ("cgen_jax.pipelines",)):
            bad += [f"{mod} imports the pipeline {i}" for i in imports
                    if _under(i, ("cgen_jax.pipelines",))]
    assert not bad, "; ".join(sorted(bad))
    assert _under("cgen_jax.scenes.arm.sim", SCENES) and not _under("cgen_jax.simulate", SCENES)


def test_nothing_here_imports_a_moved_path_and_each_old_path_is_its_new_module():
    """The scene code moved into ``cgen_jax.scenes`` (one room a scene); no file of the
    repository's code imports an old path, and each old path, imported, warns and is the new
    module itself."""
    from cgen_jax._moved import MOVED

    old = (*MOVED, "cgen_jax.sim")
    shims = {REPO / "cgen_jax" / "_moved.py", REPO / "cgen_jax" / "sim" / "__init__.py",
             *(REPO / f"{m.replace('.', '/')}.py" for m in MOVED)}  # each old path's file
    bad = []
    for folder in ("cgen_jax", "tests", "experiments", "benchmarks", "docs"):
        for f in sorted((REPO / folder).rglob("*.py")):
            if f not in shims:
                bad += [f"{f.relative_to(REPO)} imports {i}" for i in _imports(f)
                        if _under(i, old)]
    for nb in sorted((REPO / "notebooks").glob("*.ipynb")):
        cells = json.loads(nb.read_text())["cells"]
        code = "\n".join("".join(c["source"]) for c in cells if c["cell_type"] == "code")
        bad += [f"{nb.name} imports {i}" for i in _imports_of(code) if _under(i, old)]
    assert not bad, "; ".join(bad)
    code = ("import importlib, warnings\n"
            "from cgen_jax._moved import MOVED\n"
            "for o, n in MOVED.items():\n"
            "    with warnings.catch_warnings(record=True) as w:\n"
            "        warnings.simplefilter('always')\n"
            "        assert importlib.import_module(o) is importlib.import_module(n), o\n"
            "    assert any(issubclass(x.category, DeprecationWarning) for x in w), o\n"
            "print('ok', len(MOVED))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO)
    assert out.returncode == 0 and out.stdout.startswith("ok"), out.stderr[-2000:]


def test_the_results_tree_holds_what_the_docs_cite_and_they_cite_nothing_gone():
    """docs/results/ holds the reproduction's folders and the folders docs/RESULTS.md cites,
    nothing else; a folder the docs name exists there, unless marked † (it left the tree; git
    history keeps it)."""
    from cgen_jax.pipelines import reproduce as rp

    results = REPO / "docs" / "results"
    tracked = subprocess.run(["git", "ls-files", "docs/results"], capture_output=True, text=True,
                             cwd=REPO).stdout.split()
    if not tracked:
        pytest.skip("not a git checkout")
    folders = {f.split("/")[2] for f in tracked}
    docs = {p: p.read_text() for p in [REPO / "README.md", *(REPO / "docs").glob("*.md"),
                                       REPO / "benchmarks" / "RESULTS.md",
                                       *results.glob("*/README.md")]}
    cited_in_results = set(re.findall(r"(?<![\w/])([a-z0-9_]+(?:_seeds|_quick))(?![\w†])",
                                      docs[REPO / "docs" / "RESULTS.md"]))
    reproduce = {e.folder(p).split("/")[-1] for e in rp.EXPERIMENTS.values() for p in rp.PRESETS}
    assert folders <= reproduce | cited_in_results, \
        f"uncited folders in docs/results: {sorted(folders - reproduce - cited_in_results)}"
    functions = set(re.findall(r"^def (\w+)", "".join(
        f.read_text() for f in (REPO / "cgen_jax").rglob("*.py")), re.M))
    gone = []  # a folder named, not marked † nor followed by the commit that holds it
    for path, text in docs.items():
        for m in re.finditer(r"(?<![0-9a-f]{7}:)docs/results/([A-Za-z0-9_]+)(?![\w{<])[^`\s)]*`?"
                             r"(†| [0-9a-f]{7}\b)?", text):  # <commit>:docs/results/... is cited
            if not m.group(2) and m.group(1) not in folders:  # tracked, not merely on disk
                gone.append(f"{path.relative_to(REPO)}: {m.group(0)}")
        for m in re.finditer(r"`([a-z0-9_]+_(?:seeds|quick|trials))`(†| [0-9a-f]{7}\b)?", text):
            if not m.group(2) and m.group(1) not in functions and m.group(1) not in folders:
                gone.append(f"{path.relative_to(REPO)}: {m.group(0)}")
    assert not gone, "cited but not in the tree (mark † if it left): " + "; ".join(gone)


def test_no_function_over_60_lines_without_its_reason_beside_it():
    """A function of the package over 60 lines has a comment just above it (or above its
    decorators) that says why it is long: ``# <name> is N lines: ...``."""
    import ast

    bare = []
    for f in sorted((REPO / "cgen_jax").rglob("*.py")):
        lines = f.read_text().split("\n")
        for node in ast.walk(ast.parse("\n".join(lines))):
            if (isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef))
                    and node.end_lineno - node.lineno + 1 > 60):
                start = min([node.lineno, *(d.lineno for d in node.decorator_list)])
                above = "\n".join(lines[max(0, start - 6):start - 1])
                if not re.search(rf"^\s*# {node.name} is (long|\d+ lines|about)", above, re.M):
                    bare.append(f"{f.relative_to(REPO)}:{node.lineno} {node.name} "
                                f"({node.end_lineno - node.lineno + 1} lines)")
    assert not bare, "write why beside (or split): " + "; ".join(bare)
