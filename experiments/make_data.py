"""Generate the simulated datasets in MJX: python experiments/make_data.py --preset quick.

Writes DIR/husky_<regime>.npz (demonstrations for none, cones, cones+barriers), DIR/arm.npz,
DIR/summary.json (demo completion and collisions per regime, arm statistics) and the galleries
DIR/gallery_husky.png and DIR/gallery_arm.png (DIR: --out, default runs/data_<preset>).
"""

from __future__ import annotations

import json
import sys

from cgen_jax.pipelines import make_data
from cgen_jax.pipelines.common import base_parser, main_guard


def main(argv=None) -> int:
    p = base_parser(__doc__.splitlines()[0], make_data.PRESETS, data_dir=False)
    args = p.parse_args(argv)

    def run():
        out = args.out or f"runs/data_{args.preset}"
        summary = make_data.run(make_data.get_config(args.preset), out, seed=args.seed,
                                preset=args.preset, progress=not args.no_progress)
        print(json.dumps(summary, indent=2))
        print(f"wrote {out}/summary.json, husky_*.npz, arm.npz, gallery_husky.png, gallery_arm.png")

    return main_guard(run)


if __name__ == "__main__":
    sys.exit(main())
