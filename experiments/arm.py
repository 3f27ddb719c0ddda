"""Arm counterfactual scenes (regression cGen, MJX-verified): python experiments/arm.py.

Generates arm scenes, trains the classical controller's CNN surrogate and the generator (or
reuses their checkpoints from an earlier run into the same folder), trains cGen, and verifies
each counterfactual by rebuilding its scene in MJX and executing the hop chain. Writes
DIR/results.json, counterfactuals.png, counterfactuals.npz and checkpoints/ (DIR: --out,
default runs/arm_<preset>); with --seeds, one such folder a seed and DIR/seeds.json.
"""

from __future__ import annotations

import sys

from cgen_jax.pipelines import regression
from cgen_jax.pipelines.common import base_parser, main_guard


def main(argv=None) -> int:
    p = base_parser(__doc__.splitlines()[0], regression.PRESETS, data_dir=False)
    for w, d in (("alpha", 0.8), ("beta", 0.1), ("gamma", 0.1)):
        p.add_argument(f"--{w}", type=float, default=None, help=f"weight {w} (default {d})")
    p.add_argument("--presence-grad", choices=["straight_through", "local_expectation"],
                   default=None, help="how the cube slots' presences learn (the preset's: "
                   "straight_through on the CPU, local_expectation on the GPU)")
    p.add_argument("--seeds", type=int, nargs="+", default=None,
                   help="run each seed into DIR/seed_<s> (finished ones are read back), then "
                        "DIR/seeds.json and seeds.png: mean and 95 %% interval (overrides --seed)")
    args = p.parse_args(argv)

    def run():
        cfg = regression.get_config(args.preset, alpha=args.alpha, beta=args.beta,
                                    gamma=args.gamma, presence_grad=args.presence_grad)
        out = args.out or f"runs/arm_{args.preset}"
        if args.seeds:
            regression.run_seeds(cfg, out, args.seeds, progress=not args.no_progress)
        else:
            regression.run(cfg, out, seed=args.seed, progress=not args.no_progress)

    return main_guard(run)


if __name__ == "__main__":
    sys.exit(main())
