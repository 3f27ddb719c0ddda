"""Report, never fail: which pinned packages (constraints.txt) a plain `pip install -e .[test]`
would move today, and to what (pip's dry-run resolver; nothing is installed). It resolves a
copy of pyproject.toml in a temporary folder, so it writes nothing into the checkout and may run
beside the install and the tests."""
import json
import subprocess
import sys
import tempfile
from pathlib import Path

root = Path(__file__).resolve().parents[1]
pins = {}
for line in (root / "constraints.txt").read_text().splitlines():
    line = line.split("#", 1)[0].strip()
    if "==" in line:
        name, version = line.split("==")
        pins[name.lower().replace("_", "-")] = version
with tempfile.TemporaryDirectory() as tmp:
    report = Path(tmp) / "report.json"
    project = Path(tmp) / "project"  # the metadata files and an empty package
    (project / "cgen_jax").mkdir(parents=True)
    (project / "cgen_jax" / "__init__.py").write_text("")
    for name in ("pyproject.toml", "README.md"):
        (project / name).write_text((root / name).read_text())
    subprocess.run([sys.executable, "-m", "pip", "install", "--dry-run", "--ignore-installed",
                    "--quiet", "--report", str(report), f"{project}[test]"],
                   check=True, timeout=180, capture_output=True)
    resolved = {i["metadata"]["name"].lower().replace("_", "-"): i["metadata"]["version"]
                for i in json.loads(report.read_text())["install"]}
moved = {n: (v, resolved.get(n)) for n, v in pins.items() if resolved.get(n) != v}
print("[newest] an unconstrained install moves " + (", ".join(
    f"{n} {a} -> {b}" for n, (a, b) in moved.items()) if moved else "nothing")
      + f" (of {len(pins)} pinned)")
