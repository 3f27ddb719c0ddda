"""The smallest failure-inducing deck edit of the rank study's six controllers, against the
rank study's ground truth (the same checkpoints, seed 0, the quick preset at 96 demos):
python docs/results/robustness_failure_quick/run.py CKPT_DIR DECKS OUT_JSON [FIG_DIR]
(CKPT_DIR: `robustness.py --variants --truth-layouts 64`'s --out; DECKS: fresh decks a regime;
FIG_DIR: also write each controller's failure_<name>.npz / .png there).
It reruns only `robustness.failures` (the keys `robustness.run` uses, "failure") on the loaded
controllers, adds each controller's "failure" row to the rank study's results.json and
recomputes `rank_agreement` with it."""
import json
import sys
from pathlib import Path

from cgen_jax.io import write_json
from cgen_jax.pipelines import husky, robustness
from cgen_jax.pipelines.common import Stages, provenance

ckpt, decks, out = sys.argv[1], int(sys.argv[2]), sys.argv[3]
here = Path(__file__).parent
cfg = robustness.get_config("quick", variants=tuple(husky.VARIANTS)[:3], failure_decks=decks)
stages = Stages("failure", print)
prep = husky.prepare(cfg.husky, ckpt, seed=0, progress=False, log=print, stages=stages)
prep = husky.train_variants(cfg.husky, prep, ckpt, cfg.variants, seed=0, progress=False,
                            stages=stages)
rank = json.loads((here.parent / "robustness_rank_quick" / "results.json").read_text())
assert list(rank["controllers"]) == list(prep.controllers), (list(rank["controllers"]),
                                                             list(prep.controllers))
robustness.failures(cfg, prep, rank, husky.key_of(0, "failure"), stages, print,
                    out=Path(sys.argv[4]) if len(sys.argv) > 4 else None)
res = {"preset": "quick", "seed": 0, "provenance": provenance(),
       "rank_study_provenance": rank["provenance"], "failure_decks": decks,
       "failure_config": {"draws": cfg.failure.draws, "keep": cfg.failure.keep,
                          "horizon_s": cfg.failure.horizon_s,
                          "start_edits": cfg.failure.space.start_edits},
       "controllers": {n: {"trained_on": r["trained_on"], "failure": r["failure"]}
                       for n, r in rank["controllers"].items()},
       "ground_truth": rank["ground_truth"],
       "rank_agreement": robustness.rank_agreement(rank, cfg.husky.verify.horizon_s),
       "timings_s": stages.timings_s}
write_json(out, res)
