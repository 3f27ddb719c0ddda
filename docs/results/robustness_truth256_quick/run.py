"""The ground truth at 256 fresh layouts a regime for the rank study's six controllers, and
every measure's rank agreement with it (the rank study's measures and the failure study's):
python docs/results/robustness_truth256_quick/run.py CKPT_DIR LAYOUTS OUT_JSON
(CKPT_DIR: the rank study's --out, `robustness.py --variants --truth-layouts 64`)."""
import json
import sys
from pathlib import Path

from cgen_jax.io import write_json
from cgen_jax.pipelines import husky, robustness
from cgen_jax.pipelines.common import Stages, provenance

ckpt, n_layouts, out = sys.argv[1], int(sys.argv[2]), sys.argv[3]
res_dir = Path(__file__).parent.parent
cfg = robustness.get_config("quick", variants=tuple(husky.VARIANTS)[:3])
stages = Stages("truth", print)
prep = husky.prepare(cfg.husky, ckpt, seed=0, progress=False, log=print, stages=stages)
prep = husky.train_variants(cfg.husky, prep, ckpt, cfg.variants, seed=0, progress=False,
                            stages=stages)
rank = json.loads((res_dir / "robustness_rank_quick" / "results.json").read_text())
fail = json.loads((res_dir / "robustness_failure_quick" / "results.json").read_text())
for n, row in rank["controllers"].items():
    row["failure"] = fail["controllers"][n]["failure"]
with stages("ground_truth", f"ground truth: {len(prep.controllers)} controllers x 3 regimes x "
            f"{n_layouts} fresh layouts, toured in MJX"):
    rank["ground_truth"] = robustness.ground_truth(prep.scene, prep.predict, prep.controllers,
                                                   husky.key_of(0, "truth"), n_layouts)
res = {"preset": "quick", "seed": 0, "provenance": provenance(), "truth_layouts": n_layouts,
       "ground_truth": rank["ground_truth"],
       "rank_agreement": robustness.rank_agreement(rank, cfg.husky.verify.horizon_s),
       "measures_from": ["docs/results/robustness_rank_quick/results.json",
                         "docs/results/robustness_failure_quick/results.json"],
       "timings_s": stages.timings_s}
write_json(out, res)
print({n: round(r["completion_rate"], 3) for n, r in res["ground_truth"]["overall"].items()})
print({m: r["kendall_tau"] for m, r in res["rank_agreement"]["measures"].items()})
