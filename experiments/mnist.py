"""MNIST counterfactuals (0 -> 8 by default): python experiments/mnist.py --preset improved.

Writes DIR/results.json, counterfactuals.png, counterfactuals.npz, alpha_tradeoff.png and
checkpoints/ (DIR: --out, default runs/mnist_<preset>).
"""

from __future__ import annotations

import sys

from cgen_jax.pipelines import classification
from cgen_jax.pipelines.common import base_parser, main_guard


def main(argv=None) -> int:
    p = base_parser(__doc__.splitlines()[0], classification.PRESETS["mnist"],
                    default="improved")
    classification.add_alpha_arguments(p)
    p.add_argument("--original", type=int, default=None, help="original digit (default 0)")
    p.add_argument("--target", type=int, default=None, help="target digit (default 8)")
    p.add_argument("--no-download", dest="download", action="store_false",
                   help="do not download MNIST when it is not found (by default it is "
                        "fetched into the cache folder, checksums verified)")
    args = p.parse_args(argv)

    def run():
        cfg = classification.get_config("mnist", args.preset,
                                        **classification.alpha_overrides(args),
                                        original=args.original, target=args.target)
        classification.run(cfg, args.out or f"runs/mnist_{args.preset}", seed=args.seed,
                           data_dir=args.data_dir, download=args.download,
                           progress=not args.no_progress)

    return main_guard(run)


if __name__ == "__main__":
    sys.exit(main())
