"""Shared command-line plumbing of the experiment scripts: common flags and clean errors."""

from __future__ import annotations

import argparse
import sys
from typing import Callable, Sequence

from cgen_jax.data.common import DataError


def base_parser(description: str, presets: Sequence[str], *, data_dir: bool = True
                ) -> argparse.ArgumentParser:
    """A parser with the flags every experiment takes: --preset, --seed, --out, --no-progress,
    and --data-dir for those that read a dataset."""
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--preset", choices=list(presets), default="quick",
                   help="configuration preset (default: quick)")
    p.add_argument("--seed", type=int, default=0, help="PRNG seed (default: 0)")
    p.add_argument("--out", default=None, help="output folder (default: runs/<experiment>)")
    if data_dir:
        p.add_argument("--data-dir", default=None,
                       help="dataset folder (default: $CGEN_DATA_DIR/<dataset>, then the cache)")
    p.add_argument("--no-progress", action="store_true", help="hide progress bars")
    return p


def main_guard(fn: Callable[[], object]) -> int:
    """Run ``fn``; a data or configuration error prints one line on stderr and exits 2."""
    try:
        fn()
    except (DataError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0
