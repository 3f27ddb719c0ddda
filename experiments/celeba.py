"""CelebA counterfactuals, no-attribute -> attribute:
python experiments/celeba.py --attribute Eyeglasses [--preset cpu|improved|improved_gpu].

Writes DIR/results.json, counterfactuals.png, counterfactuals.npz, alpha_tradeoff.png and
checkpoints/ (DIR: --out, default runs/celeba_<attribute>_<preset>).
"""

from __future__ import annotations

import sys

from cgen_jax.pipelines import classification
from cgen_jax.pipelines.common import base_parser, main_guard


def main(argv=None) -> int:
    p = base_parser(__doc__.split("\n\n")[0], classification.PRESETS["celeba"],
                    default="cpu")
    p.add_argument("--attribute", default="Eyeglasses",
                   help="CelebA attribute to add, e.g. Eyeglasses or Smiling (default Eyeglasses)")
    classification.add_alpha_arguments(p)
    args = p.parse_args(argv)

    def run():
        cfg = classification.get_config("celeba", args.preset,
                                        **classification.alpha_overrides(args),
                                        attribute=args.attribute)
        out = args.out or f"runs/celeba_{args.attribute.lower()}_{args.preset}"
        classification.run(cfg, out, seed=args.seed, data_dir=args.data_dir,
                           progress=not args.no_progress)

    return main_guard(run)


if __name__ == "__main__":
    sys.exit(main())
