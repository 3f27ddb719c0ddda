"""MNIST counterfactuals (0 -> 8 by default): python experiments/mnist.py --preset quick."""

from __future__ import annotations

import sys

import jax

from cgen_jax import classification
from cgen_jax.cli import base_parser, main_guard
from cgen_jax.data import load_mnist


def main(argv=None) -> int:
    p = base_parser(__doc__, classification.PRESETS["mnist"])
    p.add_argument("--alpha", type=float, default=None, help="classifier weight α (default 0.8)")
    p.add_argument("--original", type=int, default=0, help="original digit (default 0)")
    p.add_argument("--target", type=int, default=8, help="target digit (default 8)")
    p.add_argument("--no-download", dest="download", action="store_false",
                   help="do not download MNIST when it is not found (by default it is "
                        "fetched into the cache folder, checksums verified)")
    args = p.parse_args(argv)

    def run():
        cfg = classification.get_config("mnist", args.preset, alpha=args.alpha)
        data = load_mnist(args.data_dir, download=args.download, seed=args.seed)
        task = classification.mnist_task(data, args.original, args.target)
        out = args.out or f"runs/mnist_{args.preset}"
        classification.run(task, cfg, jax.random.key(args.seed), out,
                           progress=not args.no_progress)

    return main_guard(run)


if __name__ == "__main__":
    sys.exit(main())
