"""Redraw failure_<name>.png from failure_<name>.npz (written by run.py's FIG_DIR, i.e.
``robustness.failures(out=)``; they left the tree after d6bda9f, ``git checkout d6bda9f --
docs/results/robustness_failure_quick/'*.npz'`` puts them back):
python docs/results/robustness_failure_quick/figures.py"""
from pathlib import Path

import numpy as np

from cgen_jax.pipelines import husky, husky_failure
from cgen_jax.scenes.husky import sim as hk

here = Path(__file__).parent
scene = hk.HuskyScene(husky.get_config("quick").scene)
regime = hk.REGIMES[-1]
for f in sorted(here.glob("failure_*.npz")):
    z = np.load(f)
    res = {k.split("/", 1)[1]: z[k] for k in z.files if k.startswith(regime + "/")
           and k.count("/") == 1}
    for which in ("layout_before", "layout_chosen"):
        res[which] = hk.Layout(**{k.rsplit("/", 1)[1]: z[k] for k in z.files
                                  if k.startswith(f"{regime}/{which}/")})
    name = f.stem.removeprefix("failure_")
    husky_failure.figure(scene, res, f.with_suffix(".png"),
                         title=f"controller {name}: the smallest verified failing edits "
                               f"({regime} decks)")
    print(f.with_suffix(".png"))
