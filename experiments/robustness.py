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

from cgen_jax.pipelines import husky, robustness
from cgen_jax.pipelines.common import base_parser, main_guard, mean_ci


def _ci(d: dict, fmt: str) -> str:
    """``mean [lo, hi]``, the interval left out where there is none (a single seed)."""
    return mean_ci(d, fmt, missing=f"{float('nan'):{fmt}}")


def main(argv=None) -> int:
    p = base_parser(__doc__.splitlines()[0], robustness.PRESETS, data_dir=False)
    p.add_argument("--fresh", action="store_true",
                   help="retrain everything instead of reusing the checkpoints in --out")
    p.add_argument("--augment", nargs="?", const="b", choices=["a", "b", "c"], default=None,
                   help="also run the counterfactual data augmentation of controller b (or "
                        "the one named; a with the failure decks only): retrain it on demos of "
                        "its counterfactual decks and compare tours on held-out cones+barriers "
                        "layouts")
    p.add_argument("--augment-decks", choices=["failure", "goal"], default=None,
                   help="with --augment: its failure-inducing deck edits on fresh layouts "
                        "(failure, the default) or its goal-reaching counterfactual decks on "
                        "training frames (goal)")
    p.add_argument("--augment-layouts", type=int, default=None, metavar="N",
                   help="with --augment (failure decks): fresh cones+barriers layouts the "
                        "failure edits are searched on (the preset's failure_layouts: 96)")
    p.add_argument("--augment-eval-layouts", type=int, default=None, metavar="N",
                   help="with --augment (failure decks): fresh cones+barriers layouts of the "
                        "second draw whose failure decks every model tours (the preset's "
                        "eval_layouts: 256)")
    p.add_argument("--augment-tours", type=int, default=None, metavar="N",
                   help="with --augment: held-out cones+barriers layouts every model tours "
                        "(the preset's tour_layouts: 64 quick, 128 gpu)")
    p.add_argument("--augment-frames", type=int, default=None, metavar="N",
                   help="with --augment-decks goal or --space latent: training frames the "
                        "counterfactuals are searched on (the preset's pool_frames: 24 quick, "
                        "96 gpu)")
    p.add_argument("--seeds", type=int, nargs="+", default=None,
                   help="run once per seed into DIR/seed_<s> and summarise them in "
                        "DIR/seeds.json and seeds.png (overrides --seed)")
    p.add_argument("--space", choices=list(robustness.SPACES), default="scene",
                   help="search the deck itself (scene, the default: every counterfactual a "
                        "deck driven in MJX), the paper's VAE latent (latent), or both on the "
                        "same pairs")
    p.add_argument("--second-draw", type=int, default=None, metavar="N",
                   help="also search a second draw of N scenarios per group (none / cones / "
                        "barriers) the first draw did not take, in scene space")
    p.add_argument("--modes", nargs="+", choices=["pose", "environment"], default=None,
                   help="scene space: search with the robot's pose offset (pose), obstacle "
                        "edits only (environment), or both (the preset's default)")
    p.add_argument("--screened", type=float, nargs="+", default=None, metavar="B",
                   help="scene space: also run the screened random baseline (random edits "
                        "scored by the controller's kinematic closed loop, the best driven in "
                        "MJX) at these multiples of the gradient search's controller passes "
                        "(1x in the quick and gpu presets; pooled with the gradient search)")
    p.add_argument("--goals", type=int, default=None, metavar="N",
                   help="goal rays per scenario, evenly over [-45°, 45°] (default 19)")
    p.add_argument("--truth-layouts", type=int, default=None, metavar="N",
                   help="ground truth: tour every controller in MJX on N fresh layouts per "
                        "regime, with no counterfactual")
    p.add_argument("--failure-decks", type=int, default=None, metavar="N",
                   help="the smallest failure-inducing edit of N fresh decks per regime for "
                        "every controller: random obstacle edits ranked by its kinematic drive, "
                        "the best driven in MJX, the expert touring each")
    p.add_argument("--variants", nargs="*", default=None, metavar="NAME",
                   choices=list(husky.VARIANTS),
                   help="also train and measure these extra controllers made to differ on "
                        f"purpose ({', '.join(husky.VARIANTS)}; all when none is named); with "
                        "--truth-layouts, each measure's rank agreement with the simulator")
    args = p.parse_args(argv)

    def run():
        cfg = robustness.get_config(
            args.preset, second_draw=args.second_draw, truth_layouts=args.truth_layouts,
            n_goals=args.goals, failure_decks=args.failure_decks,
            variants=None if args.variants is None else tuple(args.variants or husky.VARIANTS))
        import dataclasses
        scene_kw = {k: tuple(v) for k, v in (("modes", args.modes),
                                             ("screened_budgets", args.screened)) if v}
        aug_kw = {k: v for k, v in (("tour_layouts", args.augment_tours),
                                    ("pool_frames", args.augment_frames),
                                    ("decks", args.augment_decks),
                                    ("failure_layouts", args.augment_layouts),
                                    ("eval_layouts", args.augment_eval_layouts))
                  if v is not None}
        if aug_kw:
            if args.augment is None:
                p.error("--augment-tours, --augment-frames, --augment-decks, "
                        "--augment-layouts and --augment-eval-layouts need --augment")
            cfg = dataclasses.replace(cfg, augment=dataclasses.replace(cfg.augment, **aug_kw))
            failure = cfg.augment.decks == "failure" and args.space != "latent"
            if failure and args.augment_frames is not None:
                p.error("--augment-frames is for the goal-reaching decks: add --augment-decks "
                        "goal (the failure decks are searched on --augment-layouts fresh ones)")
            if not failure and (args.augment_layouts, args.augment_eval_layouts) != (None,
                                                                                      None):
                p.error("--augment-layouts and --augment-eval-layouts are for the failure "
                        "decks: drop --augment-decks goal and --space latent")
            if args.space == "latent" and args.augment_decks is not None:
                p.error("--augment-decks is for scene space: --space latent augments with "
                        "its own latent counterfactuals")
        if scene_kw:
            h = cfg.husky
            cfg = dataclasses.replace(cfg, husky=dataclasses.replace(
                h, scene_search=dataclasses.replace(h.scene_search, **scene_kw)))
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
