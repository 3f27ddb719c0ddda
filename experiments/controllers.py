"""Train and measure the controllers: python experiments/controllers.py --preset quick.

Reads the datasets of experiments/make_data.py from --data (generated there first when absent)
and writes DIR/results.json (classical-vs-ground-truth agreement, surrogate MAE and
success/failure accuracy, per-controller held-out error per regime, closed-loop completion and
collisions per controller per regime), DIR/waypoints.png, DIR/closed_loop.png,
DIR/surrogate_scatter.png and DIR/checkpoints/ (DIR: --out, default runs/controllers_<preset>).
"""

from __future__ import annotations

import json
import sys

from cgen_jax.pipelines import controllers
from cgen_jax.pipelines.common import base_parser, main_guard


def main(argv=None) -> int:
    p = base_parser(__doc__.splitlines()[0], controllers.PRESETS, data_dir=False)
    p.add_argument("--data", default=None,
                   help="folder of make_data.py's datasets (default: runs/data_<preset>)")
    args = p.parse_args(argv)

    def run():
        cfg = controllers.get_config(args.preset)
        out = args.out or f"runs/controllers_{args.preset}"
        res = controllers.run(cfg, out, seed=args.seed, data_dir=args.data,
                              progress=not args.no_progress)
        summary = {"arm": {k: v for k, v in res["arm"].items() if k != "surrogate_history"},
                   "closed_loop": res["husky"]["closed_loop"]}
        print(json.dumps(summary, indent=2))
        print(f"wrote {out}/results.json, waypoints.png, closed_loop.png, surrogate_scatter.png")

    return main_guard(run)


if __name__ == "__main__":
    sys.exit(main())
