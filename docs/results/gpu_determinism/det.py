"""One seed of the robustness GPU preset's first stages, for the determinism check: the demos
(MJX), controllers a / b / c, the shared VAE and the critic (``husky.prepare``), then
controller a's scene sweep of its first mode (``robustness.scene_sweep``), all from nothing in
OUT. Writes OUT/det.json: a digest of every trained network's params, of the demos, the
sweep's cf loss / verified rate / digest, and each stage's time, after each stage (a run cut
off keeps what it finished). XLA_FLAGS in the environment sets the determinism:
  python det.py OUT [--preset gpu] [--seed 0]
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import os
import time
from pathlib import Path

import jax
import numpy as np

from cgen_jax.pipelines import husky, robustness
from cgen_jax.pipelines.common import Stages, provenance
from cgen_jax.control import goals as gl


def digest(tree) -> str:
    h = hashlib.sha256()
    for leaf in jax.tree.leaves(tree):
        h.update(np.ascontiguousarray(np.asarray(leaf)).tobytes())
    return h.hexdigest()[:16]


def main():
    p = argparse.ArgumentParser()
    p.add_argument("out")
    p.add_argument("--preset", default="gpu")
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    rec = {"xla_flags": os.environ.get("XLA_FLAGS", ""), "preset": a.preset, "seed": a.seed,
           "provenance": provenance(), "times_s": {}}

    def save():
        (out / "det.json").write_text(json.dumps(rec, indent=1))

    cfg = robustness.get_config(a.preset)
    t0 = time.perf_counter()
    stages = Stages("det", print)
    prep = husky.prepare(cfg.husky, out, seed=a.seed, progress=False, stages=stages)
    rec["times_s"]["prepare"] = time.perf_counter() - t0
    rec["stage_times_s"] = stages.timings_s
    rec["digests"] = {"data": digest(prep.data), "vae": digest(prep.vae_params),
                      "critic": digest(prep.critic_params),
                      **{f"controller_{n}": digest(v) for n, v in prep.controllers.items()}}
    save()
    sc = robustness.scenarios(cfg, prep)
    thetas, goals = gl.goal_grid(cfg.n_goals, prep.speed)
    ss = dataclasses.replace(cfg.husky.scene_search, modes=cfg.husky.scene_search.modes[:1])
    cfg1 = dataclasses.replace(cfg, husky=dataclasses.replace(cfg.husky, scene_search=ss))
    t1 = time.perf_counter()
    decks = robustness.scene_sweep(cfg1, prep, prep.controllers["a"], sc, np.asarray(goals),
                                   thetas, husky.key_of(a.seed, "scene"), stages, "a")
    rec["times_s"]["scene_sweep_a"] = time.perf_counter() - t1
    rec["stage_times_s"] = stages.timings_s
    r = decks[ss.modes[0]]
    rec["sweep"] = {"mode": ss.modes[0], "cf_loss": float(np.mean(r["parts"]["l_cgen"])),
                    "verified_rate": float(np.mean(r["verified"])),
                    "digest_images": digest(r["image"]), "digest_parts": digest(r["parts"])}
    save()
    print(json.dumps(rec["digests"]), rec["sweep"], rec["times_s"])


if __name__ == "__main__":
    main()
