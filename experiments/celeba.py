"""CelebA counterfactuals, no-attribute -> attribute:
python experiments/celeba.py --attribute Eyeglasses --preset quick."""

from __future__ import annotations

import sys

import jax

from cgen_jax import classification
from cgen_jax.cli import base_parser, main_guard
from cgen_jax.data import load_celeba


def main(argv=None) -> int:
    p = base_parser(__doc__, classification.PRESETS["celeba"])
    p.add_argument("--attribute", default="Eyeglasses",
                   help="CelebA attribute to add, e.g. Eyeglasses or Smiling (default Eyeglasses)")
    p.add_argument("--alpha", type=float, default=None, help="classifier weight α (default 0.8)")
    args = p.parse_args(argv)

    def run():
        cfg = classification.get_config("celeba", args.preset, alpha=args.alpha)
        data = load_celeba(args.data_dir, attribute=args.attribute,
                           image_size=cfg.arch.image_shape[0], progress=not args.no_progress)
        task = classification.celeba_task(data)
        out = args.out or f"runs/celeba_{args.attribute.lower()}_{args.preset}"
        classification.run(task, cfg, jax.random.key(args.seed), out,
                           progress=not args.no_progress)

    return main_guard(run)


if __name__ == "__main__":
    sys.exit(main())
