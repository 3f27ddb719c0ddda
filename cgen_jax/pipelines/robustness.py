"""The robustness analysis of the paper, end to end: controllers a / b / c compared by the noise
baseline and by the counterfactual loss they need to reach goals, counterfactuals verified in
closed loop in MJX.

``run(cfg, out_dir, *, seed)`` builds (or reuses from ``out_dir``) what the Husky latent search
needs (``pipelines.husky.prepare``: demonstrations, controllers, the shared VAE and critic),
chooses the scenarios by a fixed rule (``scenarios``), and per controller
1. the noise baseline: the critical gain η* over the scenarios × noise draws
   (``robustness.noise_baseline``);
2. the counterfactual sweep: a latent search per scenario × goal (``robustness.cf_sweep``),
   each counterfactual verified by rebuilding its deck and driving the controller
   (``verify_husky``);
then writes ``results.json`` (last), ``noise.png``, ``cf_heatmap.png``, ``counterfactuals.png``
and ``counterfactuals.npz``.
"""

from __future__ import annotations

import dataclasses
import os
import resource
import shutil
import time
from pathlib import Path

import jax
import numpy as np

from cgen_jax import plots
from cgen_jax import robustness as rb
from cgen_jax import verify_husky as vh
from cgen_jax.control import goals as gl
from cgen_jax.io import write_json, write_npz
from cgen_jax.pipelines import husky
from cgen_jax.pipelines.common import Stages, device_kind, pick
from cgen_jax.sim import datasets as ds
from cgen_jax.sim import husky as hk


@dataclasses.dataclass(frozen=True)
class Config:
    """The robustness analysis (presets in ``PRESETS``)."""

    husky: husky.Config  # what is trained and how each counterfactual is searched
    noise: rb.NoiseConfig = rb.NoiseConfig()
    n_none: int = 2  # scenarios by regime (the rule in `scenarios`)
    n_cones: int = 4
    n_barriers: int = 4
    n_goals: int = 19  # goal rays evenly over [-45°, 45°]

    def __post_init__(self):
        if min(self.n_none, self.n_cones, self.n_barriers) < 0 or self.n_none < 1:
            raise ValueError("need at least one obstacle-free scenario and no negative counts")
        if self.n_barriers < 2:
            raise ValueError("the rule asks for at least two scenarios with barriers")
        if self.n_goals < 1:
            raise ValueError("n_goals must be positive")


PRESETS = {
    "quick": Config(husky.PRESETS["quick"]),
    "gpu": Config(husky.PRESETS["gpu"], rb.NoiseConfig(draws=32)),
    "tiny": Config(husky.PRESETS["tiny"], rb.NoiseConfig(draws=2, n_etas=11), 1, 1, 2, 3),
}


def get_config(preset: str, **overrides) -> Config:
    return pick(PRESETS, preset, **overrides)


def scenarios(cfg: Config, prep: husky.Prepared) -> dict:
    """The scenarios, by a fixed, written rule, from held-out frames at least
    ``husky.corner_clear_m`` from every corner: first ``n_none`` frames of the obstacle-free
    regime, then ``n_cones`` cones frames with a cone in view, then ``n_barriers``
    cones + barriers frames with a barrier in view; each group evenly spaced in recording
    order. Scenario 0 is therefore obstacle-free and at least two show a barrier.

    Returns the same dict as ``husky.scenarios`` plus ``"group"`` [S] (none / cones /
    barriers)."""
    groups = []
    for regime, group, n, kind in (("none", "none", cfg.n_none, None),
                                   ("cones", "cones", cfg.n_cones, "cone"),
                                   ("cones+barriers", "barriers", cfg.n_barriers, "barrier")):
        if n == 0:
            continue
        want = None
        if kind is not None:
            a = prep.data[regime]
            lay = ds.stored_layouts(hk.Layout, a, a["demo"])
            xy, mask = ((lay.cone_xy, lay.cone_mask) if kind == "cone"
                        else (lay.barrier_xy, lay.barrier_mask))
            want = np.array([np.any(vh._in_view(cfg.husky.scene, a["pose"][i], xy[i])
                                    & mask[i]) for i in range(len(a["pose"]))])
        rows = husky.held_out_frames(cfg.husky, prep, regime, n, want, what=group)
        groups.append({**rows, "group": np.asarray([group] * n)})
    return husky.stack_frames(groups)


def _peak_rss_gb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024 ** 2


def run(cfg: Config, out_dir: str | os.PathLike, *, seed: int = 0, fresh: bool = False,
        progress: bool = True, log=print, preset: str | None = None) -> dict:
    """The whole analysis; writes ``out_dir/results.json`` (last) and returns it.

    Args:
      fresh: retrain everything (the checkpoints and demonstrations under ``out_dir`` are
        removed first); otherwise what a run of the same settings left there is reused.
    """
    out = Path(out_dir)
    if fresh:
        for sub in ("checkpoints", "data"):
            shutil.rmtree(out / sub, ignore_errors=True)
    t_start = time.perf_counter()
    stages = Stages("robustness", log)
    memory = {}
    prep = husky.prepare(cfg.husky, out, seed=seed, progress=progress, log=log, stages=stages)
    memory["prepare_peak_rss_gb"] = _peak_rss_gb()
    sc = scenarios(cfg, prep)
    thetas, goals = gl.goal_grid(cfg.n_goals, prep.speed)
    goals = np.asarray(goals)
    n_s, n_g = len(sc["images"]), cfg.n_goals
    k_noise, k_search, k_verify = jax.random.split(husky.key_of(seed, "search"), 3)
    fns = husky.search_fns(prep)
    results = {"preset": preset, "seed": seed, "device": device_kind(),
               "n_scenarios": n_s, "n_goals": n_g,
               "goals_deg": [float(t) for t in np.asarray(thetas)],
               "scenario_groups": sc["group"].tolist(),
               "noise_choices": {**dataclasses.asdict(cfg.noise), "law": "N(0, I) per pixel",
                                 "norm": "sum of squares over the 10 outputs (m²)",
                                 "controllers_noise_augmentation_std":
                                     cfg.husky.controller.noise_std},
               "controllers": {}, "training": prep.reports}
    arrays = {"originals": sc["images"], "goals": goals, "theta_deg": np.asarray(thetas)}
    noise_rows, heat, cf_examples = {}, [], {}
    lay = jax.tree.map(lambda a: np.repeat(a, n_g, 0), sc["layout"])
    poses = np.repeat(sc["pose"], n_g, 0)
    flat_goals = np.tile(goals, (n_s, 1, 1))
    for name in husky.CONTROLLERS:
        params = prep.controllers[name]
        with stages(f"noise_{name}", f"controller {name}: noise baseline, {n_s} scenarios x "
                    f"{cfg.noise.draws} draws x {cfg.noise.n_etas} gains"):
            noise = rb.noise_baseline(prep.predict, params, sc["images"], k_noise, cfg.noise)
            eta = np.asarray(noise.eta_star)
        with stages(f"cf_{name}", f"controller {name}: {n_s * n_g} latent searches"):
            k_search, k = jax.random.split(k_search)
            sw = jax.device_get(rb.cf_sweep(fns["decode"], fns["critic"], prep.predict,
                                            husky.search_params(prep, name), sc["images"],
                                            goals, k, cfg=cfg.husky.search,
                                            encode=fns["encode"],
                                            chunk_size=cfg.husky.chunk_size))
        with stages(f"verify_{name}", f"controller {name}: verifying {n_s * n_g} decks in MJX"):
            k_verify, k = jax.random.split(k_verify)
            x_cf = np.asarray(sw.x_cf).reshape(n_s * n_g, *sc["images"].shape[1:])
            v = vh.verify_husky(prep.scene, prep.predict, params, x_cf, lay, poses, flat_goals,
                                cfg.husky.verify, key=k)
        mods = (v["added"] + v["removed"] + v["moved"]).reshape(n_s, n_g)
        improved = v["improved"].reshape(n_s, n_g)
        realisable = v["realisable"].reshape(n_s, n_g)
        finite = np.isfinite(eta)
        per_scenario = [{
            "scenario": i, "group": str(sc["group"][i]), "regime": str(sc["regime"][i]),
            "cf_loss": float(np.mean(sw.l_cgen[i])), "cf_loss_g": float(np.mean(sw.l_g[i])),
            "cf_loss_p": float(np.mean(sw.l_p[i])), "cf_loss_c": float(np.mean(sw.l_c[i])),
            "modifications_mean": float(np.mean(mods[i])),
            "verified_improvement_rate": float(np.mean(improved[i])),
            "unrealisable_rate": float(1.0 - np.mean(realisable[i])),
            "noise_eta_star_mean": float(np.mean(eta[i][finite[i]])) if finite[i].any() else None,
        } for i in range(n_s)]
        row = {"trained_on": husky.CONTROLLERS[name],
               "noise_eta_star_mean": float(np.mean(eta[finite])) if finite.any() else None,
               "noise_eta_star_std": float(np.std(eta[finite])) if finite.any() else None,
               "noise_never_exceeded": float(np.mean(~finite)),
               "cf_loss": float(np.mean(sw.l_cgen)), "cf_loss_g": float(np.mean(sw.l_g)),
               "cf_loss_p": float(np.mean(sw.l_p)), "cf_loss_c": float(np.mean(sw.l_c)),
               "modifications_mean": float(np.mean(mods)),
               "modifications": {k: float(np.mean(v[k])) for k in ("added", "removed",
                                                                     "moved")},
               "verified_improvement_rate": float(np.mean(improved)),
               "unrealisable_rate": float(1.0 - np.mean(realisable)),
               "converged_rate": float(np.mean(sw.converged)),
               "diverged_rate": float(np.mean(sw.diverged)),
               "per_scenario": per_scenario}
        results["controllers"][name] = row
        noise_rows[name] = (eta, np.asarray(noise.delta))
        heat.append([r["cf_loss"] for r in per_scenario])
        cf_examples[name] = np.asarray(sw.x_cf)
        arrays.update({f"{name}_counterfactuals": np.asarray(sw.x_cf),
                       f"{name}_l_cgen": np.asarray(sw.l_cgen), f"{name}_eta_star": eta,
                       f"{name}_improved": improved, f"{name}_realisable": realisable})
        log(f"[robustness] {name}: η* {row['noise_eta_star_mean']}, cf loss "
            f"{row['cf_loss']:.4f} (L_g {row['cf_loss_g']:.4f}, L_p {row['cf_loss_p']:.4f}), "
            f"verified {row['verified_improvement_rate']:.2f}, unrealisable "
            f"{row['unrealisable_rate']:.2f}")
    memory["peak_rss_gb"] = _peak_rss_gb()
    results["timings_s"] = {**stages.timings_s,
                            "total_s": round(time.perf_counter() - t_start, 3)}
    results["memory"] = memory
    results["config"] = dataclasses.asdict(cfg)
    labels = [f"{i}: {g}" for i, g in enumerate(sc["group"])]
    plots.noise_baseline({n: r[0] for n, r in noise_rows.items()},
                         {n: r[1] for n, r in noise_rows.items()}, cfg.noise.etas,
                         cfg.noise.epsilon, out / "noise.png")
    plots.heatmap(np.asarray(heat).T, labels, list(husky.CONTROLLERS), out / "cf_heatmap.png",
                  title="mean counterfactual loss L_cgen over the goals (stronger red = higher)")
    mid = n_g // 2 + n_g // 4  # a goal to the left of straight ahead
    plots.counterfactual_rows(sc["images"], {f"controller {n}": x[:, mid] for n, x in
                                             cf_examples.items()}, out / "counterfactuals.png",
                              title=f"scenarios (top) and their counterfactuals per controller, "
                                    f"goal {float(np.asarray(thetas)[mid]):+.0f}°",
                              col_titles=labels)
    write_npz(out / "counterfactuals.npz", **arrays)
    write_json(out / "results.json", results)
    return results
