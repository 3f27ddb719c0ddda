"""Husky counterfactual decks by latent search, verified in closed loop: python experiments/husky.py.

Generates demonstrations of the three regimes in MJX, trains the controllers a / b / c, the
shared VAE and the critic (or reuses them from an earlier run into the same folder), searches a
VAE latent per held-out (scenario, goal) in one vmapped batch, and verifies each counterfactual
by rebuilding its deck in MJX and driving the controller. Writes DIR/results.json,
counterfactuals_<controller>.png, counterfactuals.npz, data/ and checkpoints/ (DIR: --out,
default runs/husky_<preset>).
"""

from __future__ import annotations

import sys

from cgen_jax.pipelines import husky
from cgen_jax.pipelines.common import base_parser, main_guard


def main(argv=None) -> int:
    p = base_parser(__doc__.splitlines()[0], husky.PRESETS, data_dir=False)
    p.add_argument("--controller", choices=[*husky.CONTROLLERS, "all"], default="all",
                   help="the controller whose counterfactuals are searched (default: all)")
    p.add_argument("--steps", type=int, default=None, help="search steps K, both spaces (default: preset)")
    p.add_argument("--space", choices=list(husky.SPACES), default="scene",
                   help="search the deck itself (scene, the default: every counterfactual a "
                        "deck driven in MJX), the paper's VAE latent (latent), or both on the "
                        "same pairs")
    args = p.parse_args(argv)

    def run():
        cfg = husky.get_config(args.preset)
        if args.steps is not None:
            import dataclasses
            ss = cfg.scene_search
            cfg = dataclasses.replace(
                cfg, search=dataclasses.replace(cfg.search, steps=args.steps),
                scene_search=dataclasses.replace(ss, search=dataclasses.replace(
                    ss.search, steps=args.steps)))
        names = tuple(husky.CONTROLLERS) if args.controller == "all" else (args.controller,)
        husky.run(cfg, args.out or f"runs/husky_{args.preset}", seed=args.seed,
                  controllers=names, progress=not args.no_progress, preset=args.preset,
                  space=args.space)

    return main_guard(run)


if __name__ == "__main__":
    sys.exit(main())
