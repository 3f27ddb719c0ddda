"""What ``SearchConfig.precision="bfloat16"`` does to the counterfactuals, on trained models.

    python benchmarks/precision.py [--preset quick|gpu] [--run runs/robustness_quick] [--out F]

Loads (or, when absent, trains) the robustness run's models under ``--run`` (the same cache
``experiments/robustness.py`` writes), then for each controller runs the counterfactual sweep
of its scenarios × goals twice with the same keys, once with the networks in float32 and once
in bfloat16, and verifies every counterfactual in MJX. Reports per controller the mean loss
parts of both, their relative change, how far the counterfactual images moved, the verified
and realisable rates of both and the share of (scenario, goal) pairs whose verdicts agree, and
the sweep's time. Prints a table and writes JSON to ``--out`` (default
``benchmarks/results/precision_<platform>.json``).
"""

from __future__ import annotations

import argparse
import dataclasses
import platform
import sys
import time

import jax
import numpy as np

from cgen_jax.io import write_json
from cgen_jax.pipelines import husky
from cgen_jax.pipelines import robustness as rp
from cgen_jax.pipelines.common import Stages
from cgen_jax.scenes.husky import goals as gl


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="quick", choices=list(rp.PRESETS))
    p.add_argument("--run", default=None,
                   help="the robustness run folder whose models are used (default: "
                        "runs/robustness_<preset>)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=None)
    args = p.parse_args(argv)
    cfg = rp.get_config(args.preset)
    run_dir = args.run or f"runs/robustness_{args.preset}"
    stages = Stages("precision", print)
    prep = husky.prepare(cfg.husky, run_dir, seed=args.seed, progress=False, stages=stages)
    sc = rp.scenarios(cfg, prep)
    _, goals = gl.goal_grid(cfg.n_goals, prep.speed)
    goals = np.asarray(goals)
    fns = husky.search_fns(prep)
    k_search, k_verify = jax.random.split(husky.key_of(args.seed, "search"), 2)
    res = {"device": str(jax.devices()[0].device_kind), "platform": jax.default_backend(),
           "host": platform.processor() or platform.machine(), "jax": jax.__version__,
           "preset": args.preset, "run": str(run_dir), "n_pairs": len(sc["images"]) * len(goals),
           "date": time.strftime("%Y-%m-%d"),
           "command": "python benchmarks/precision.py " + " ".join(argv or sys.argv[1:]),
           "controllers": {}}
    print(f"{'ctrl':>4} {'prec':>8} {'L_cgen':>8} {'L_g':>8} {'L_p':>8} {'L_c':>7} "
          f"{'verified':>8} {'realis.':>8} {'time s':>7}")
    for name in husky.CONTROLLERS:
        per = {}
        for prec in ("float32", "bfloat16"):
            c = dataclasses.replace(cfg, husky=dataclasses.replace(
                cfg.husky, search=dataclasses.replace(cfg.husky.search, precision=prec)))
            t0 = time.perf_counter()
            sw, v = rp.sweep_and_verify(c, prep, fns, prep.controllers[name], sc, goals,
                                        k_search, k_verify, stages, f"{name}_{prec}")
            per[prec] = (sw, v, time.perf_counter() - t0)
            row = {k: float(np.mean(getattr(sw, k))) for k in ("l_cgen", "l_g", "l_p", "l_c")}
            row.update(verified_improvement_rate=float(np.mean(v["improved"])),
                       realisable_rate=float(np.mean(v["realisable"])),
                       sweep_and_verify_s=per[prec][2])
            res["controllers"].setdefault(name, {})[prec] = row
            print(f"{name:>4} {prec:>8} {row['l_cgen']:>8.5f} {row['l_g']:>8.5f} "
                  f"{row['l_p']:>8.4f} {row['l_c']:>7.4f} {row['verified_improvement_rate']:>8.3f}"
                  f" {row['realisable_rate']:>8.3f} {row['sweep_and_verify_s']:>7.1f}",
                  flush=True)
        (s32, v32, _), (s16, v16, _) = per["float32"], per["bfloat16"]
        rel = lambda k: float(np.mean(np.abs(getattr(s16, k) - getattr(s32, k)))  # noqa: E731
                              / max(np.mean(np.abs(getattr(s32, k))), 1e-12))
        dx = np.abs(np.asarray(s16.x_cf) - np.asarray(s32.x_cf))
        res["controllers"][name]["change"] = {
            **{f"{k}_mean_relative_change": rel(k) for k in ("l_cgen", "l_g", "l_p")},
            "x_cf_mean_abs_change": float(dx.mean()), "x_cf_max_abs_change": float(dx.max()),
            "verdict_agreement": float(np.mean(v16["improved"] == v32["improved"])),
            "realisable_agreement": float(np.mean(v16["realisable"] == v32["realisable"]))}
        print(f"     change: {res['controllers'][name]['change']}", flush=True)
        write_json(args.out or f"benchmarks/results/precision_{res['platform']}.json", res)
    return res


if __name__ == "__main__":
    main()
