"""Rewrite the README's headline table from the seeds.json files it cites: python experiments/headline.py

The table sits between the README's two ``headline`` markers; nothing inside them is typed by
hand. ``--check`` changes nothing and exits 1 when the README's table is not the one its JSON
gives (the tests run it).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from cgen_jax.pipelines import robustness

ROOT = Path(__file__).resolve().parents[1]
# label -> the folder of a `robustness.py --seeds ...` run (its seeds.json)
SOURCES = {"CPU default": "docs/results/robustness_cpu_seeds",
           "GPU preset": "docs/results/robustness_gpu_seeds"}
START, END = "<!-- headline: experiments/headline.py writes this table; do not edit -->", \
    "<!-- /headline -->"


def table(root: Path = ROOT) -> str:
    summaries = {}
    for label, folder in SOURCES.items():
        path = root / folder / "seeds.json"
        if not path.is_file():
            raise SystemExit(f"{path} is missing: run `python experiments/robustness.py "
                             f"--seeds ... --out {folder}` first")
        summaries[label] = (f"{folder}/seeds.json", json.loads(path.read_text()))
    return robustness.headline_table(summaries)


def render(readme: str, root: Path = ROOT) -> str:
    """``readme`` with the text between the markers replaced by ``table``."""
    if readme.count(START) != 1 or readme.count(END) != 1:
        raise SystemExit(f"README.md needs one {START!r} and one {END!r} line")
    head, rest = readme.split(START)
    _, tail = rest.split(END)
    return f"{head}{START}\n{table(root)}{END}{tail}"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--check", action="store_true",
                   help="exit 1 if the README's table differs from what its JSON gives")
    args = p.parse_args(argv)
    path = ROOT / "README.md"
    old = path.read_text()
    new = render(old)
    if args.check:
        if new != old:
            print("README.md's headline table is not what its JSON gives: run "
                  "`python experiments/headline.py`", file=sys.stderr)
            return 1
        return 0
    path.write_text(new)
    print(f"wrote the headline table of {path} from " + ", ".join(SOURCES.values()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
