"""The paper's robustness analysis end to end: python experiments/robustness.py.

Generates the demonstrations of the three regimes in MJX, trains the controllers a / b / c,
the shared VAE and the critic (or reuses them, and each scene sweep whose inputs and code are
unchanged, from an earlier run into the same folder, unless --fresh), then compares the controllers by the noise baseline (the critical gain η*) and by
the counterfactuals they need to reach goals: per scenario × goal, a search over the deck
itself (--space scene, the default; the paper's VAE latent with --space latent or both), each
counterfactual deck driven in MJX with the controller in the loop. Writes DIR/results.json,
noise.png, cf_heatmap.png, counterfactuals.png, scene_*.png, counterfactuals.npz, data/ and
checkpoints/ (DIR: --out, default runs/robustness_<preset>). --truth-layouts N tours every
controller on N fresh layouts per regime (the ground truth); --failure-decks N finds each
controller's smallest failure-inducing deck edit on N fresh decks per regime; --variants adds controllers made
to differ on purpose, and with the ground truth each measure's rank agreement with it.
--augment adds the counterfactual data augmentation of controller b (or c), as KING did it
(its failure-inducing decks, toured by the demonstrator; --augment-decks goal: its
goal-reaching ones): augment.png, augment_decks.png and results.json's "augment" block.
"""

from __future__ import annotations

import sys

from cgen_jax.pipelines import robustness
from cgen_jax.pipelines.common import main_guard, mean_ci


def _ci(d: dict, fmt: str) -> str:
    """``mean [lo, hi]``, the interval left out where there is none (a single seed)."""
    return mean_ci(d, fmt, missing=f"{float('nan'):{fmt}}")


def main(argv=None) -> int:
    p = robustness.parser(__doc__.splitlines()[0])
    args = p.parse_args(argv)

    def run():
        try:
            cfg = robustness.config_from_args(args)
        except ValueError as e:  # flags that would do nothing: argparse's usage error
            p.error(str(e))
        out = args.out or f"runs/robustness_{args.preset}"
        kw = dict(fresh=args.fresh, progress=not args.no_progress, preset=args.preset,
                  augment=args.augment, space=args.space)
        if args.seeds:
            summary = robustness.run_seeds(cfg, out, args.seeds, **kw)
            for m, rows in summary.get("scene", {}).items():
                print(f"pooled verified, {m}: " + ", ".join(
                    f"{n} {_ci(r['pooled_verified_rate'], '.3f')}" for n, r in rows.items()))
            for where, what in (("paired_progress", "held-out layouts"),
                                ("paired_progress_failure_decks", "fresh failure decks")):
                for k, r in summary.get("augment", {}).get(where, {}).items():
                    print(f"augment progress on {what}, {k}: {_ci(r, '+.3f')} over seeds, "
                          f"{r['verdict']}")
            for f, r in summary["findings"].items():
                ci = ", ".join(_ci(d, "+.3g") for d in r["differences"])
                print(f"{f:24s} {r['verdict']:12s} (holds in {r['holds_in']} of {r['of']} "
                      f"seeds; differences {ci})")
        else:
            robustness.run(cfg, out, seed=args.seed, **kw)

    return main_guard(run)


if __name__ == "__main__":
    sys.exit(main())
