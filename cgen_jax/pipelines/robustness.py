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

import argparse
import dataclasses
import os
import resource
import shutil
import time
from pathlib import Path
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from cgen_jax import metrics, nets, plots, search
from cgen_jax import robustness as rb
from cgen_jax.data.common import as_float
from cgen_jax.io import write_json, write_npz
from cgen_jax.metrics import over_seeds
from cgen_jax.pipelines import husky, husky_failure, husky_scene
from cgen_jax.pipelines.common import (Stages, base_parser, cached, device_kind,
                                       finished_results, pick, provenance, run_record,
                                       runs_line, same_config)
from cgen_jax.scenes import datasets as ds
from cgen_jax.scenes.husky import verify as vh
from cgen_jax.scenes.husky import goals as gl
from cgen_jax.scenes.husky import controller as mpc
from cgen_jax.scenes.husky import sim as hk


@dataclasses.dataclass(frozen=True)
class AugmentConfig:
    """Counterfactual data augmentation (``run(augment=...)``; the paper proposes it, never
    shows it; every choice here is ours). Which counterfactual decks are added (``decks``):

    - "failure" (``augment_failure``, KING's scheme): the controller's smallest verified
      failure-inducing edits (``husky_failure``, the run's ``failure`` settings) of
      ``failure_layouts`` fresh cones + barriers layouts, drawn for this and never used to
      measure it. The controls are as many fresh random layouts and the source decks the
      edits were made on. Beside the held-out tours, every model tours the controller's
      failure decks of a second fresh draw of ``eval_layouts`` layouts.
    - "goal" (``augment_scene``): goal-reaching counterfactual decks searched on training-side
      cones + barriers frames with a barrier in view (``pool_frames`` × ``pool_goals`` goal
      rays), kept when verified, edited by at least ``min_modifications`` obstacles, failed by
      the controller on the original (driven error above ``fail_m``), one per source deck.

    The demonstrator drives a tour on each deck; the controller is retrained with the same
    key on its demos plus those. Every model tours the same ``tour_layouts`` fresh
    cones + barriers layouts."""

    decks: str = "failure"
    failure_layouts: int = 96
    # 256 fresh layouts give about 60 failure decks a seed at the quick preset (64 gave 12 to
    # 17: the cf - random difference there was not resolved over 62 decks of four seeds)
    eval_layouts: int = 256
    pool_frames: int = 24
    pool_goals: int = 5
    fail_m: float = 0.5
    min_modifications: int = 1
    tour_layouts: int = 64

    def __post_init__(self):
        if self.decks not in ("failure", "goal"):
            raise ValueError(f"decks must be 'failure' or 'goal', got {self.decks!r}")
        if min(self.pool_frames, self.pool_goals, self.tour_layouts, self.failure_layouts,
               self.eval_layouts) < 1:
            raise ValueError("pool_frames, pool_goals, tour_layouts, failure_layouts and "
                             "eval_layouts must be positive")
        if self.fail_m < 0 or self.min_modifications < 0:
            raise ValueError("fail_m and min_modifications must be >= 0")


@dataclasses.dataclass(frozen=True)
class Config:
    """The robustness analysis (presets in ``PRESETS``)."""

    husky: husky.Config  # what is trained and how each counterfactual is searched
    noise: rb.NoiseConfig = rb.NoiseConfig()
    augment: AugmentConfig = AugmentConfig()
    n_none: int = 2  # scenarios by regime (the rule in `scenarios`)
    n_cones: int = 4
    n_barriers: int = 4
    n_goals: int = 19  # goal rays evenly over [-45°, 45°]
    # A second draw of scenarios (this many per group, none / cones / barriers, at random
    # among the held-out frames the first draw did not take), searched in scene space (and in the
    # latent beside it with space "both"): pairs no setting was tuned on. 0: none.
    second_draw: int = 0
    # Ground truth (``ground_truth``): each controller toured in MJX on this many fresh
    # layouts per regime, no counterfactual. 0: not measured.
    truth_layouts: int = 0
    # The smallest failure-inducing deck edit (``husky_failure``): searched and confirmed in
    # MJX on this many fresh layouts per regime (the same decks for every controller). 0: not
    # measured.
    failure_decks: int = 0
    failure: husky_failure.FailureConfig = husky_failure.FailureConfig()
    # Extra controllers made to differ on purpose (``husky.VARIANTS`` names), measured like
    # a / b / c; with ground truth, ``rank_agreement`` tests each measure's ranking of all of
    # them against the simulator's.
    variants: tuple[str, ...] = ()

    def __post_init__(self):
        if min(self.n_none, self.n_cones, self.n_barriers) < 0 or self.n_none < 1:
            raise ValueError("need at least one obstacle-free scenario and no negative counts")
        if self.n_barriers < 2:
            raise ValueError("the rule asks for at least two scenarios with barriers")
        if self.n_goals < 1:
            raise ValueError("n_goals must be positive")
        if self.truth_layouts < 0 or self.failure_decks < 0:
            raise ValueError(f"truth_layouts and failure_decks must be >= 0, got "
                             f"{self.truth_layouts}, {self.failure_decks}")
        if unknown := sorted(set(self.variants) - set(husky.VARIANTS)):
            raise ValueError(f"unknown controller variants {unknown}: choose from "
                             f"{', '.join(husky.VARIANTS)}")


PRESETS = {
    "quick": Config(husky.PRESETS["quick"]),
    "gpu": Config(husky.PRESETS["gpu"], rb.NoiseConfig(draws=32),
                  AugmentConfig(pool_frames=96, pool_goals=9, tour_layouts=128)),
    "tiny": Config(husky.PRESETS["tiny"], rb.NoiseConfig(draws=2, n_etas=11),
                   AugmentConfig(failure_layouts=4, eval_layouts=4, pool_frames=2, pool_goals=2,
                                 fail_m=0.0, min_modifications=0, tour_layouts=2),
                   1, 1, 2, 3, truth_layouts=2,
                   failure=husky_failure.FailureConfig(draws=4, keep=2, horizon_s=4.0)),
}


def get_config(preset: str, **overrides) -> Config:
    return pick(PRESETS, preset, **overrides)


# parser is 63 lines: one add_argument a flag, with its help; argparse boilerplate.
def parser(description: str = "The paper's robustness analysis end to end."
           ) -> argparse.ArgumentParser:
    """``experiments/robustness.py``'s flags: ``common.base_parser``'s and its own. Parse them
    and pass the result to ``config_from_args`` for the config the script runs."""
    p = base_parser(description, PRESETS, data_dir=False)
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
    p.add_argument("--space", choices=list(SPACES), default="scene",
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
    return p


def config_from_args(args: argparse.Namespace) -> Config:
    """The config ``experiments/robustness.py`` runs with the flags ``args`` (``parser``):
    the preset with the flags' overrides. A combination of flags that would do nothing is a
    ValueError naming the flag to drop or add."""
    cfg = get_config(
        args.preset, second_draw=args.second_draw, truth_layouts=args.truth_layouts,
        n_goals=args.goals, failure_decks=args.failure_decks,
        variants=None if args.variants is None else tuple(args.variants or husky.VARIANTS))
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
            raise ValueError("--augment-tours, --augment-frames, --augment-decks, "
                             "--augment-layouts and --augment-eval-layouts need --augment")
        cfg = dataclasses.replace(cfg, augment=dataclasses.replace(cfg.augment, **aug_kw))
        failure = cfg.augment.decks == "failure" and args.space != "latent"
        if failure and args.augment_frames is not None:
            raise ValueError("--augment-frames is for the goal-reaching decks: add "
                             "--augment-decks goal (the failure decks are searched on "
                             "--augment-layouts fresh ones)")
        if not failure and (args.augment_layouts, args.augment_eval_layouts) != (None, None):
            raise ValueError("--augment-layouts and --augment-eval-layouts are for the failure "
                             "decks: drop --augment-decks goal and --space latent")
        if args.space == "latent" and args.augment_decks is not None:
            raise ValueError("--augment-decks is for scene space: --space latent augments "
                             "with its own latent counterfactuals")
    if scene_kw:
        h = cfg.husky
        cfg = dataclasses.replace(cfg, husky=dataclasses.replace(
            h, scene_search=dataclasses.replace(h.scene_search, **scene_kw)))
    return cfg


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
        want = None if kind is None else _in_view(cfg, prep.data[regime], kind)
        rows = husky.held_out_frames(cfg.husky, prep, regime, n, want, what=group)
        groups.append({**rows, "group": np.asarray([group] * n)})
    return husky.stack_frames(groups)


def second_scenarios(cfg: Config, prep: husky.Prepared, first: dict, key) -> dict:
    """``cfg.second_draw`` scenarios per group by the first draw's rule (away from the
    corners; a cone / a barrier in view) but drawn at random (``key``) among the held-out
    frames the first draw (``scenarios``) did not take."""
    groups = []
    for (regime, group, kind), k in zip((("none", "none", None), ("cones", "cones", "cone"),
                                         ("cones+barriers", "barriers", "barrier")),
                                        jax.random.split(key, 3)):
        a = prep.data[regime]
        far = np.linalg.norm(a["pose"][:, None, :2] - hk.corners(cfg.husky.scene)[None],
                             axis=-1).min(1) >= cfg.husky.corner_clear_m
        want = far & prep.held_out[regime]
        if kind is not None:
            want &= _in_view(cfg, a, kind)
        taken = first["index"][first["group"] == group]
        want[taken] = False
        idx = np.nonzero(want)[0]
        if len(idx) < cfg.second_draw:
            raise ValueError(f"second draw, {group}: {len(idx)} held-out frames qualify, "
                             f"{cfg.second_draw} wanted; raise demos or lower second_draw")
        pick_ = np.sort(np.asarray(jax.random.choice(k, idx, (cfg.second_draw,),
                                                     replace=False)))
        rows = {"images": np.asarray(as_float(a["images"][pick_])),
                "pose": a["pose"][pick_],
                "layout": ds.stored_layouts(hk.Layout, a, a["demo"][pick_]),
                "regime": np.asarray([regime] * len(pick_)), "index": pick_}
        groups.append({**rows, "group": np.asarray([group] * len(pick_))})
    return husky.stack_frames(groups)


def _in_view(cfg: Config, a: dict, kind: str) -> np.ndarray:
    """bool [N]: whether a ``kind`` ("cone" / "barrier") is in view in each frame of ``a``."""
    lay = ds.stored_layouts(hk.Layout, a, a["demo"])
    xy, mask = ((lay.cone_xy, lay.cone_mask) if kind == "cone"
                else (lay.barrier_xy, lay.barrier_mask))
    return np.array([np.any(vh._in_view(cfg.husky.scene, a["pose"][i], xy[i]) & mask[i])
                     for i in range(len(a["pose"]))])


def _peak_rss_gb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024 ** 2


def sweep_and_verify(cfg: Config, prep: husky.Prepared, fns: dict, params, sc: dict, goals,
                     k_search, k_verify, stages: Stages, name: str) -> tuple:
    """The counterfactual sweep of one controller (``params``) over the scenarios ``sc`` ×
    ``goals`` [G, 5, 2], each counterfactual verified in MJX. Returns (``SweepResult`` as
    NumPy, ``verify_husky``'s result over the S·G pairs, scenario-major)."""
    n_s, n_g = len(sc["images"]), len(goals)
    with stages(f"cf_{name}", f"controller {name}: {n_s * n_g} latent searches"):
        sp = search.SearchParams(prep.vae_params, prep.critic_params, params)
        sw = jax.device_get(rb.cf_sweep(fns["decode"], fns["critic"], prep.predict, sp,
                                        sc["images"], goals, k_search, cfg=cfg.husky.search,
                                        encode=fns["encode"], chunk_size=cfg.husky.chunk_size))
    with stages(f"verify_{name}", f"controller {name}: verifying {n_s * n_g} decks in MJX"):
        x_cf = np.asarray(sw.x_cf).reshape(n_s * n_g, *sc["images"].shape[1:])
        v = vh.verify_husky(prep.scene, prep.predict, params, x_cf,
                            jax.tree.map(lambda a: np.repeat(a, n_g, 0), sc["layout"]),
                            np.repeat(sc["pose"], n_g, 0), np.tile(goals, (n_s, 1, 1)),
                            cfg.husky.verify, key=k_verify)
    return sw, v


def _regime(name: str) -> str:
    """The demonstrations' regime of controller ``name`` (a paper controller or a variant)."""
    return husky.CONTROLLERS[husky.VARIANTS[name][0] if name in husky.VARIANTS else name]


def _latent_summary(sw, v: dict) -> dict:
    """One controller's latent sweep (``sweep_and_verify``'s pair) over all its pairs."""
    return {"cf_loss": float(np.mean(sw.l_cgen)), "cf_loss_g": float(np.mean(sw.l_g)),
            "cf_loss_p": float(np.mean(sw.l_p)), "cf_loss_c": float(np.mean(sw.l_c)),
            "modifications_mean": float(np.mean(v["added"] + v["removed"] + v["moved"])),
            "modifications": {k: float(np.mean(v[k])) for k in ("added", "removed", "moved")},
            "verified_improvement_rate": float(np.mean(v["improved"])),
            "verified_rate": float(np.mean(v["verified"])),
            "unrealisable_rate": float(1.0 - np.mean(v["realisable"])),
            "converged_rate": float(np.mean(sw.converged)),
            "diverged_rate": float(np.mean(sw.diverged))}


SPACES = ("scene", "latent", "both")


def scene_sweep(cfg: Config, prep: husky.Prepared, params, sc: dict, goals, thetas, key,
                stages: Stages, name: str, cache_dir=None) -> dict:
    """The scene-space counterfactuals of one controller over the scenarios ``sc`` ×
    ``goals`` [G, 5, 2] (scenario-major pairs), every mode of ``cfg.husky.scene_search``:
    mode -> ``husky_scene.counterfactual_decks`` result (kept in and read back from
    ``cache_dir``: ``husky_scene.by_mode``)."""
    n_s, n_g = len(sc["images"]), len(goals)
    return husky_scene.by_mode(
        cfg.husky.scene_search, prep.scene, prep.predict, prep.critic,
        search.SearchParams(None, prep.critic_params, params),
        jax.tree.map(lambda a: np.repeat(a, n_g, 0), sc["layout"]),
        np.repeat(sc["pose"], n_g, 0), np.tile(goals, (n_s, 1, 1)), key,
        verify=cfg.husky.verify, thetas=np.tile(np.asarray(thetas), n_s), stages=stages,
        name=name, cache_dir=cache_dir)


def _scene_row(res: dict, n_s: int, n_g: int, sc: dict) -> dict:
    """The per-controller numbers the findings and the heatmap read, from a scene sweep."""
    grid = lambda a: np.asarray(a, np.float64).reshape(n_s, n_g)  # noqa: E731
    parts = {k: grid(v) for k, v in res["parts"].items()}
    added = grid(res["cones_added"] + res["barriers_added"])
    removed = grid(res["cones_removed"] + res["barriers_removed"])
    moved = grid(res["moved"])
    verified, ok = grid(res["verified"]), grid(res["realisable"])
    per_scenario = [{
        "scenario": i, "group": str(sc["group"][i]), "regime": str(sc["regime"][i]),
        "cf_loss": float(parts["l_cgen"][i].mean()), "cf_loss_g": float(parts["l_g"][i].mean()),
        "cf_loss_p": float(parts["l_p"][i].mean()), "cf_loss_c": float(parts["l_c"][i].mean()),
        "modifications_mean": float((added + removed + moved)[i].mean()),
        "verified_rate": float(verified[i].mean()),
        "unrealisable_rate": float(1.0 - ok[i].mean())} for i in range(n_s)]
    return {"cf_loss": float(parts["l_cgen"].mean()), "cf_loss_g": float(parts["l_g"].mean()),
            "cf_loss_p": float(parts["l_p"].mean()), "cf_loss_c": float(parts["l_c"].mean()),
            "modifications_mean": float((added + removed + moved).mean()),
            "modifications": {"added": float(added.mean()), "removed": float(removed.mean()),
                              "moved": float(moved.mean())},
            "verified_rate": float(verified.mean()),
            # the latent path's meaning: the drive's error fell by more than 0.1 m
            "verified_improvement_rate": float(np.mean(res["improved"])),
            "unrealisable_rate": float(1.0 - ok.mean()), "per_scenario": per_scenario}


# _measure_controller is 80 lines: one controller's measures in the order results.json lists
# them (noise, latent sweep, scene modes, failure edits), each a call.
def _measure_controller(cfg: Config, prep: husky.Prepared, name: str, sc: dict, goals, thetas,
                        fns: dict, stages, log, *, space: str, out: Path, k_noise, k_s, k_v,
                        k_sc) -> dict:
    """One controller's measures in ``run``: the noise baseline (key ``k_noise``, the same for
    every controller), the scene sweep (``k_sc``; cached under ``out/sweeps``) unless
    ``space`` is "latent", and the latent search and its verification (``k_s``, ``k_v``)
    unless it is "scene". Returns {"row": its results.json row, "noise": (η*, δ), "arrays":
    its counterfactuals.npz arrays, and, for the heatmap and the figures, "heat",
    "cf_example" and (scene space) "decks"}."""
    params = prep.controllers[name]
    n_s, n_g = len(sc["images"]), cfg.n_goals
    with stages(f"noise_{name}", f"controller {name}: noise baseline, {n_s} scenarios x "
                f"{cfg.noise.draws} draws x {cfg.noise.n_etas} gains"):
        noise = rb.noise_baseline(prep.predict, params, sc["images"], k_noise, cfg.noise)
        eta = np.asarray(noise.eta_star)
    finite = np.isfinite(eta)
    row = {"trained_on": _regime(name),
           "noise_eta_star_mean": float(np.mean(eta[finite])) if finite.any() else None,
           "noise_eta_star_std": float(np.std(eta[finite])) if finite.any() else None,
           "noise_never_exceeded": float(np.mean(~finite))}
    out_ = {"row": row, "noise": (eta, np.asarray(noise.delta)), "arrays": {}}
    if space != "latent":
        decks = scene_sweep(cfg, prep, params, sc, goals, thetas, k_sc, stages, name,
                            cache_dir=out / "sweeps")
        th = np.tile(np.asarray(thetas), n_s)
        row["scene"] = {m: husky_scene.summarise(r, th) | {"reused": bool(r.get("reused"))}
                        for m, r in decks.items()}
        first = decks[cfg.husky.scene_search.modes[0]]
        row.update(_scene_row(first, n_s, n_g, sc))
        out_["heat"] = [r["cf_loss"] for r in row["per_scenario"]]
        out_["cf_example"] = first["image"].reshape(n_s, n_g, *first["image"].shape[1:])
        out_["decks"] = decks
        for m, r in decks.items():
            out_["arrays"].update({f"{name}_{m}_counterfactuals": r["image"],
                                   f"{name}_{m}_verified": r["verified"],
                                   f"{name}_{m}_realisable": r["realisable"],
                                   f"{name}_{m}_pose": r["pose"],
                                   **{f"{name}_{m}_layout_{k}": np.asarray(v) for k, v in
                                      dataclasses.asdict(r["layout"]).items()}})
            log(f"[robustness] {name} scene/{m}"
                + (" (read back from sweeps/)" if r.get("reused") else "") + ": verified "
                f"{row['scene'][m]['verified_rate']:.2f}, unrealisable "
                f"{row['scene'][m]['unrealisable_rate']:.3f}, random at 1x "
                + str({b: round(x['verified_rate'], 2) for b, x in
                       row['scene'][m].get('random', {}).items()})
                + (", screened " + str({b: round(x['verified_rate'], 2) for b, x in
                                       row['scene'][m]['screened'].items()})
                   if 'screened' in row['scene'][m] else "")
                + (f", pooled {row['scene'][m]['pooled']['verified_rate']:.2f}"
                   if 'pooled' in row['scene'][m] else ""))
    if space == "scene":
        return out_
    sw, v = sweep_and_verify(cfg, prep, fns, params, sc, goals, k_s, k_v, stages, name)
    mods = (v["added"] + v["removed"] + v["moved"]).reshape(n_s, n_g)
    improved = v["improved"].reshape(n_s, n_g)
    realisable = v["realisable"].reshape(n_s, n_g)
    per_scenario = [{
        "scenario": i, "group": str(sc["group"][i]), "regime": str(sc["regime"][i]),
        "cf_loss": float(np.mean(sw.l_cgen[i])), "cf_loss_g": float(np.mean(sw.l_g[i])),
        "cf_loss_p": float(np.mean(sw.l_p[i])), "cf_loss_c": float(np.mean(sw.l_c[i])),
        "modifications_mean": float(np.mean(mods[i])),
        "verified_improvement_rate": float(np.mean(improved[i])),
        "unrealisable_rate": float(1.0 - np.mean(realisable[i])),
        "noise_eta_star_mean": float(np.mean(eta[i][finite[i]])) if finite[i].any() else None,
    } for i in range(n_s)]
    latent = _latent_summary(sw, v) | {"per_scenario": per_scenario}
    if space == "latent":
        row.update(latent)
        out_["heat"] = [r["cf_loss"] for r in per_scenario]
        out_["cf_example"] = np.asarray(sw.x_cf)
    else:
        row["latent"] = latent
    out_["arrays"].update({f"{name}_counterfactuals": np.asarray(sw.x_cf),
                           f"{name}_l_cgen": np.asarray(sw.l_cgen), f"{name}_eta_star": eta,
                           f"{name}_improved": improved, f"{name}_realisable": realisable})
    log(f"[robustness] {name} latent: η* {row['noise_eta_star_mean']}, cf loss "
        f"{latent['cf_loss']:.4f} (L_g {latent['cf_loss_g']:.4f}, L_p "
        f"{latent['cf_loss_p']:.4f}), verified {latent['verified_rate']:.2f}, "
        f"unrealisable {latent['unrealisable_rate']:.2f}")
    return out_


def _second_draw(cfg: Config, prep: husky.Prepared, sc: dict, goals, thetas, fns: dict,
                 stages, log, *, seed: int, space: str, out: Path) -> dict:
    """``run``'s held-out second draw (``cfg.second_draw`` scenarios per group the first draw
    ``sc`` did not take): each controller's scene sweep, and with ``space`` "both" the latent
    path beside it on the same pairs. Returns results.json's "second_draw" block."""
    n_g = cfg.n_goals
    sc2 = second_scenarios(cfg, prep, sc, husky.key_of(seed, "draw2"))
    n2 = len(sc2["images"])
    block = {"n_scenarios": n2, "n_goals": n_g, "scenario_groups": sc2["group"].tolist(),
             "rule": "random held-out frames the first draw did not take", "controllers": {}}
    k2, k2_latent = husky.key_of(seed, "scene2"), husky.key_of(seed, "latent2")
    for name in husky.CONTROLLERS:
        k2, k_n = jax.random.split(k2)
        decks = scene_sweep(cfg, prep, prep.controllers[name], sc2, goals, thetas, k_n,
                            stages, f"{name}_draw2", cache_dir=out / "sweeps")
        th2 = np.tile(np.asarray(thetas), n2)
        row2 = block["controllers"][name] = {
            m: husky_scene.summarise(r, th2) for m, r in decks.items()}
        for m, r in decks.items():
            log(f"[robustness] second draw {name} scene/{m}: verified "
                f"{row2[m]['verified_rate']:.2f}")
        if space == "both":  # the latent path beside, on the same held-out pairs
            k2_latent, k_s, k_v = jax.random.split(k2_latent, 3)
            sw, v = sweep_and_verify(cfg, prep, fns, prep.controllers[name], sc2, goals,
                                     k_s, k_v, stages, f"{name}_draw2")
            row2["latent"] = _latent_summary(sw, v)
            log(f"[robustness] second draw {name} latent: verified "
                f"{row2['latent']['verified_rate']:.2f}, unrealisable "
                f"{row2['latent']['unrealisable_rate']:.2f}")
    return block


def _truth_and_ranks(cfg: Config, prep: husky.Prepared, results: dict, stages, log, *,
                     seed: int) -> None:
    """``run``'s ground truth (every controller toured in MJX on ``cfg.truth_layouts`` fresh
    layouts a regime) and each measure's rank agreement with it, into ``results``."""
    with stages("ground_truth", f"ground truth: {len(prep.controllers)} controllers x "
                f"{len(hk.REGIMES)} regimes x {cfg.truth_layouts} fresh layouts, toured "
                f"in MJX"):
        results["ground_truth"] = ground_truth(prep.scene, prep.predict, prep.controllers,
                                               husky.key_of(seed, "truth"),
                                               cfg.truth_layouts)
    log("[robustness] ground truth (completion over all regimes): " + ", ".join(
        f"{n} {r['completion_rate']:.2f}" for n, r in
        results["ground_truth"]["overall"].items()))
    results["rank_agreement"] = rank_agreement(results, cfg.husky.verify.horizon_s)
    log("[robustness] rank agreement with the ground truth (Kendall τ over "
        f"{len(prep.controllers)} controllers): " + ", ".join(
            f"{m} {r['kendall_tau']:+.2f}" for m, r in
            results["rank_agreement"]["measures"].items() if r["kendall_tau"] is not None))


def _figures(cfg: Config, prep: husky.Prepared, out: Path, results: dict, sc: dict, thetas,
             names, noise_rows: dict, heat: list, cf_examples: dict,
             scene_results: dict) -> None:
    """``run``'s figures: noise.png, cf_heatmap.png, counterfactuals.png, each scene sweep's
    scene_<name>_<mode>.png and soft_hard_gap.png, and rank_agreement.png with the truth."""
    n_s, n_g = len(sc["images"]), cfg.n_goals
    labels = [f"{i}: {g}" for i, g in enumerate(sc["group"])]
    plots.noise_baseline({n: r[0] for n, r in noise_rows.items()},
                         {n: r[1] for n, r in noise_rows.items()}, cfg.noise.etas,
                         cfg.noise.epsilon, out / "noise.png")
    plots.heatmap(np.asarray(heat).T, labels, names, out / "cf_heatmap.png",
                  title="mean counterfactual loss L_cgen over the goals (stronger red = higher)")
    mid = n_g // 2 + n_g // 4  # a goal to the left of straight ahead
    plots.counterfactual_rows(sc["images"], {f"controller {n}": x[:, mid] for n, x in
                                             cf_examples.items()}, out / "counterfactuals.png",
                              title=f"scenarios (top) and their counterfactuals per controller, "
                                    f"goal {float(np.asarray(thetas)[mid]):+.0f}°",
                              col_titles=labels)
    for name, decks in scene_results.items():
        for m, r in decks.items():
            th = np.tile(np.asarray(thetas), n_s)
            husky_scene.figure(prep.scene, r, husky_scene.pick_examples(r, th),
                               out / f"scene_{name}_{m}.png",
                               title=f"controller {name} ({_regime(name)}), scene "
                                     f"counterfactuals, {m}: original (rows 1, 3) and "
                                     f"counterfactual (rows 2, 4); driven in MJX")
    if "rank_agreement" in results:
        plots.rank_agreement(results["rank_agreement"], out / "rank_agreement.png")
    if scene_results:
        husky_scene.soft_hard_figure({f"{n} {m}": r for n, d in scene_results.items()
                                      for m, r in d.items()}, out / "soft_hard_gap.png",
                                     title="P's goal error on the relaxed deck at the end of "
                                           "the search vs on the projected deck")


def _check_run(cfg: Config, augment: str | None, space: str) -> None:
    """``run``'s arguments: a ValueError naming the bad one."""
    if augment is not None and augment not in ("a", "b", "c"):
        raise ValueError(f"augment is for controller a, b or c, got {augment!r}")
    if augment == "a" and (space == "latent" or cfg.augment.decks != "failure"):
        raise ValueError("augment 'a' is for the failure decks in scene space (a's goal-reaching "
                         "and latent augmentations are not built): use decks='failure' and "
                         "space 'scene' or 'both'")
    if space not in SPACES:
        raise ValueError(f"space must be one of {', '.join(SPACES)}, got {space!r}")


def _augment(cfg: Config, prep: husky.Prepared, out: Path, results: dict, name: str,
             space: str, sc: dict, goals, fns: dict, search_keys, stages, log, *, seed: int,
             progress: bool) -> dict:
    """``run``'s augmentation block of controller ``name``: its failure decks
    (``augment_failure``) or goal-reaching decks (``augment_scene``) in scene space, or its
    latent counterfactuals (``augment_controller``) with ``space`` "latent"."""
    if space != "latent":
        return (augment_failure if cfg.augment.decks == "failure" else
                augment_scene)(cfg, prep, out, seed=seed, name=name, stages=stages, log=log,
                               progress=progress)
    return augment_controller(cfg, prep, out, seed=seed, name=name, sc=sc, goals=goals,
                              fns=fns, search_keys=search_keys,
                              before=results["controllers"][name], stages=stages, log=log,
                              progress=progress)


# run is 93 lines, 16 of them its docstring: the analysis's stages top to bottom, each a helper
# call (_check_run, _measure_controller, _second_draw, _truth_and_ranks, _augment, _figures).
def run(cfg: Config, out_dir: str | os.PathLike, *, seed: int = 0, fresh: bool = False,
        progress: bool = True, log=print, preset: str | None = None,
        augment: str | None = None, space: str = "scene") -> dict:
    """The whole analysis; writes ``out_dir/results.json`` (last) and returns it.

    Args:
      fresh: retrain everything (the checkpoints, demonstrations and scene sweeps under
        ``out_dir`` are removed first); otherwise what a run of the same settings left there
        is reused: the trained networks (``checkpoints/``) and each scene sweep
        (``sweeps/``, while its inputs and the package's sources are unchanged).
      augment: "b" or "c" (or "a", with the failure decks): also run the counterfactual data
        augmentation of that controller (``augment``; results under ``"augment"``, figure
        ``augment.png``).
      space: where the counterfactuals are searched: "scene" (the deck itself, every one
        built and driven in MJX), "latent" (the paper's VAE latent, the frame parsed back into
        a deck) or "both" (the latent path reported beside the scene's on the same pairs).
        The per-controller headline numbers (and the findings) come from the scene's first
        mode unless ``space`` is "latent".
    """
    _check_run(cfg, augment, space)
    out = Path(out_dir)
    if fresh:
        for sub in ("checkpoints", "data", "sweeps"):
            shutil.rmtree(out / sub, ignore_errors=True)
    t_start = time.perf_counter()
    stages = Stages("robustness", log)
    memory = {}
    prep = husky.prepare(cfg.husky, out, seed=seed, progress=progress, log=log, stages=stages)
    if cfg.variants:
        prep = husky.train_variants(cfg.husky, prep, out, cfg.variants, seed=seed,
                                    progress=progress, stages=stages)
    names = [*husky.CONTROLLERS, *cfg.variants]
    memory["prepare_peak_rss_gb"] = _peak_rss_gb()
    sc = scenarios(cfg, prep)
    thetas, goals = gl.goal_grid(cfg.n_goals, prep.speed)
    goals = np.asarray(goals)
    n_s, n_g = len(sc["images"]), cfg.n_goals
    k_noise, k_search, k_verify = jax.random.split(husky.key_of(seed, "search"), 3)
    fns = husky.search_fns(prep)
    k_scene = husky.key_of(seed, "scene")
    results = {"preset": preset, "seed": seed, "device": device_kind(), "space": space,
               "provenance": provenance(),
               "n_scenarios": n_s, "n_goals": n_g,
               "goals_deg": [float(t) for t in np.asarray(thetas)],
               "scenario_groups": sc["group"].tolist(),
               "noise_choices": {**dataclasses.asdict(cfg.noise), "law": "N(0, I) per pixel",
                                 "norm": "sum of squares over the 10 outputs (m²)",
                                 "controllers_noise_augmentation_std":
                                     cfg.husky.controller.noise_std},
               "controllers": {}, "training": prep.reports}
    arrays = {"originals": sc["images"], "goals": goals, "theta_deg": np.asarray(thetas)}
    noise_rows, heat, cf_examples, search_keys, scene_results = {}, [], {}, {}, {}
    for name in names:
        k_search, k_s = jax.random.split(k_search)
        k_verify, k_v = jax.random.split(k_verify)
        k_scene, k_sc = jax.random.split(k_scene)
        search_keys[name] = (k_s, k_v)
        m = _measure_controller(cfg, prep, name, sc, goals, thetas, fns, stages, log,
                                space=space, out=out, k_noise=k_noise, k_s=k_s, k_v=k_v,
                                k_sc=k_sc)
        results["controllers"][name] = m["row"]
        noise_rows[name] = m["noise"]
        arrays.update(m["arrays"])
        if "heat" in m:
            heat.append(m["heat"])
            cf_examples[name] = m["cf_example"]
        if "decks" in m:
            scene_results[name] = m["decks"]
    if cfg.second_draw and space != "latent":
        results["second_draw"] = _second_draw(cfg, prep, sc, goals, thetas, fns, stages, log,
                                              seed=seed, space=space, out=out)
    if cfg.failure_decks:
        failures(cfg, prep, results, husky.key_of(seed, "failure"), stages, log, out=out)
    if cfg.truth_layouts:
        _truth_and_ranks(cfg, prep, results, stages, log, seed=seed)
    results["noise_paired"] = {  # the same scenarios and draws for every controller
        f"{u}-{v}": paired_difference(noise_rows[u][0], noise_rows[v][0])
        for u, v in (("a", "b"), ("a", "c"), ("b", "c"))}
    results["findings"] = findings(results)
    if augment is not None:
        results["augment"] = _augment(cfg, prep, out, results, augment, space, sc, goals, fns,
                                      search_keys[augment], stages, log, seed=seed,
                                      progress=progress)
    memory["peak_rss_gb"] = _peak_rss_gb()
    results["timings_s"] = {**stages.timings_s,
                            "total_s": round(time.perf_counter() - t_start, 3)}
    results["memory"] = memory
    results["config"] = dataclasses.asdict(cfg)
    _figures(cfg, prep, out, results, sc, thetas, names, noise_rows, heat, cf_examples,
             scene_results)
    write_npz(out / "counterfactuals.npz", **arrays)
    write_json(out / "results.json", results)
    return results


# ----------------------------------------------------------------------------- failure edits
def failures(cfg: Config, prep: husky.Prepared, results: dict, key, stages, log, *,
             out: Path | None = None) -> None:
    """The smallest verified failure-inducing edit (``husky_failure.failure_edits``) of every
    controller of ``prep`` on ``cfg.failure_decks`` fresh layouts per regime (the same decks and
    world keys for each), into ``results["controllers"][name]["failure"]``: over all regimes
    (``husky_failure.summarise``) and per regime. With ``out``: each controller's decks, the
    chosen failing edits and the MJX paths in ``failure_<name>.npz`` and its smallest failures
    of the cones + barriers decks in ``failure_<name>.png``."""
    decks = {}
    for regime, k in zip(hk.REGIMES, jax.random.split(key, len(hk.REGIMES))):
        k_lay, k_run = jax.random.split(k)
        decks[regime] = (hk.sample_layouts(prep.scene, jax.random.split(
            k_lay, cfg.failure_decks), regime), k_run)
    for name, params in prep.controllers.items():
        with stages(f"failure_{name}", f"controller {name}: the smallest failure-inducing "
                    f"edit of {cfg.failure_decks} fresh decks a regime ({cfg.failure.draws} "
                    f"random edits each, the best {cfg.failure.keep} driven in MJX)"):
            per = {r: husky_failure.failure_edits(cfg.failure, prep.scene, prep.predict, params,
                                                  lay, k) for r, (lay, k) in decks.items()}
        every = {k_: np.concatenate([np.atleast_1d(p[k_]) for p in per.values()]) for k_ in
                 ("min_edits", "failed_before", "found", "candidates_unrealisable",
                  "candidates_expert_failed", "mjx_rollouts", "simulated_s")}
        first = next(iter(per.values()))
        every.update({k_: first[k_] for k_ in ("censored_at", "evaluations_per_deck")},
                     search_s=sum(p["search_s"] for p in per.values()),
                     verify_s=sum(p["verify_s"] for p in per.values()))
        row = results["controllers"][name]["failure"] = {
            **husky_failure.summarise(every),
            "regimes": {r: husky_failure.summarise(p) for r, p in per.items()}}
        if out is not None:
            keep = ("min_edits", "failed_before", "found", "pose_before", "path_before",
                    "chosen", "path_chosen", "edits_chosen")
            write_npz(out / f"failure_{name}.npz", **{
                f"{r}/{k_}": np.asarray(p[k_]) for r, p in per.items() for k_ in keep}, **{
                f"{r}/{which}/{f}": np.asarray(v) for r, p in per.items()
                for which in ("layout_before", "layout_chosen")
                for f, v in dataclasses.asdict(p[which]).items()})
            husky_failure.figure(prep.scene, per[hk.REGIMES[-1]], out / f"failure_{name}.png",
                                 title=f"controller {name}: the smallest verified failing "
                                       f"edits ({hk.REGIMES[-1]} decks)")
        log(f"[robustness] {name} failure: smallest edit {row['min_edits_mean']:.2f} "
            f"[{row['min_edits_ci'][0]:.2f}, {row['min_edits_ci'][1]:.2f}] obstacles "
            f"(already failing {row['failed_before_rate']:.2f}, broken "
            f"{row['broken_rate']:.2f}, held past {row['censored_at'] - 1} edits "
            f"{row['held_rate']:.2f})")


# ----------------------------------------------------------------------------- ground truth
def _tour(scene: hk.HuskyScene, predict, mpc_cfg: mpc.MPCConfig, params, keys, layouts
          ) -> tuple[dict, dict]:
    """One model's closed-loop tours on a batch of layouts (``mpc.batch_rollout``): its
    ``mpc.summarize`` numbers with the tours completed and their Wilson interval, and the
    per-tour arrays ``completed`` / ``progress`` / ``collided``."""
    r = jax.device_get(mpc.batch_rollout(scene, predict, mpc_cfg, params, keys, layouts))
    done = np.asarray(r["completed"], bool)
    row = {**mpc.summarize(r), "completed": int(done.sum()),
           "completion_ci": metrics.wilson_interval(int(done.sum()), done.size)}
    return row, {"completed": done, "progress": np.asarray(r["progress"], np.float64),
                 "collided": np.asarray(r["collisions"]) > 0}


def ground_truth(scene: hk.HuskyScene, predict, params: dict, key, n_layouts: int, *,
                 regimes=hk.REGIMES, mpc_cfg: mpc.MPCConfig = mpc.MPCConfig()) -> dict:
    """Each controller's robustness measured in MJX with no counterfactual: per regime,
    ``n_layouts`` fresh layouts (a key of their own, never trained on; the same layouts and
    world keys for every controller), one closed-loop tour each from the start corner.

    ``predict(params, image [H, W, 3]) -> [10]`` waypoints, any JAX function (pass the same
    object each call: it is a static argument of the compiled tour); ``params``: name ->
    that controller's params. Returns per regime and controller the completion
    rate with its Wilson interval, the share of tours with a collision (interval too), mean
    progress and collision steps; per regime and pair of controllers the paired difference
    in progress over the same layouts (bootstrap interval); and ``overall`` per controller
    over all regimes, with ``rank`` (best first: completion, then progress)."""
    if n_layouts < 1:
        raise ValueError(f"n_layouts must be positive, got {n_layouts}")
    names = list(params)
    per = {n: {"completed": [], "progress": [], "collided": []} for n in names}
    out = {"n_layouts": n_layouts, "horizon_s": mpc_cfg.horizon_s, "regimes": {}}
    for regime, k in zip(regimes, jax.random.split(key, len(regimes))):
        k_lay, k_run = jax.random.split(k)
        layouts = hk.sample_layouts(scene, jax.random.split(k_lay, n_layouts), regime)
        keys = jax.random.split(k_run, n_layouts)
        rows, prog = {}, {}
        for name in names:
            row, tours = _tour(scene, predict, mpc_cfg, params[name], keys, layouts)
            prog[name] = tours["progress"]
            for k_, v in tours.items():
                per[name][k_].append(v)
            rows[name] = {**row, "completion_ci": list(row["completion_ci"]),
                          "collision_ci": list(metrics.wilson_interval(
                              int(tours["collided"].sum()), n_layouts))}
        out["regimes"][regime] = {
            "controllers": rows,
            "paired_progress": {f"{u}-{v}": paired_difference(prog[u], prog[v])
                                for i, u in enumerate(names) for v in names[i + 1:]}}
    overall = {}
    for name in names:
        done, prog_, hit = (np.concatenate(per[name][k_]) for k_ in
                            ("completed", "progress", "collided"))
        overall[name] = {"completion_rate": float(done.mean()),
                         "completion_ci": list(metrics.wilson_interval(int(done.sum()),
                                                                       done.size)),
                         "mean_progress": float(prog_.mean()),
                         "tours_with_collision": float(hit.mean()), "tours": int(done.size)}
    out["overall"] = overall
    out["rank"] = sorted(names, key=lambda n: (-overall[n]["completion_rate"],
                                               -overall[n]["mean_progress"]))
    return out


def _measures(row: dict, n_pairs: int, drive_s: float) -> dict:
    """One controller's robustness measures from its ``results.json`` row: name -> (value,
    +1 where a larger value means a more robust controller, -1 where a smaller does, the MJX
    rollouts it cost and the seconds they simulated; a pair's drives last ``drive_s``)."""
    out = {"noise_eta_star": (row.get("noise_eta_star_mean"), 1, 0, 0.0)}
    for k in ("cf_loss", "cf_loss_g", "cf_loss_p"):  # the paper's, in the headline space
        out[k] = (row.get(k), -1, 0, 0.0)
    for mode, r in row.get("scene", {}).items():
        head = r.get("pooled", r)  # the default's decks: pooled where the baseline ran
        rollouts = (head["mjx_rollouts_per_pair"] + 1) * n_pairs  # and the original's drive
        edits = head.get("verified_edits") or {}
        cost = (rollouts, rollouts * drive_s)
        out[f"{mode}_verified_rate"] = (head["verified_rate"], 1, *cost)
        out[f"{mode}_obstacles_to_goal"] = (edits.get("obstacles"), -1, *cost)
        if mode == "pose":
            out["pose_turn_to_goal_deg"] = (edits.get("robot_turn_abs_deg"), -1, *cost)
    if "latent" in row:
        out["latent_cf_loss"] = (row["latent"]["cf_loss"], -1, 0, 0.0)
    if "failure" in row:  # per deck: the controller's drives and the expert's tours
        f = row["failure"]
        out["failure_min_edits"] = (f["min_edits_mean"], 1, f["mjx_rollouts"],
                                    f["simulated_s"])
    return out


def rank_agreement(results: dict, drive_s: float = 5.0) -> dict:
    """Does each robustness measure rank the controllers as the simulator does? For every
    measure of ``_measures`` (each oriented so that larger is more robust), Kendall's τ-b
    between it and the ground truth's completion rate (and mean progress) over every
    controller of ``results`` with both, and the simulation each cost: MJX rollouts and
    simulated seconds per controller (the ground truth: its tours; a verified measure: its
    ``drive_s`` drives)."""
    gt = results["ground_truth"]
    names = [n for n in results["controllers"] if n in gt["overall"]]
    n_pairs = results["n_scenarios"] * results["n_goals"]
    truth = {k: [gt["overall"][n][k] for n in names] for k in ("completion_rate",
                                                                 "mean_progress")}
    tours = gt["overall"][names[0]]["tours"] if names else 0
    out = {"controllers": names, "ground_truth": truth,
           "ground_truth_cost": {"mjx_rollouts": tours, "simulated_s": tours * gt["horizon_s"]},
           "measures": {}}
    per = {n: _measures(results["controllers"][n], n_pairs, drive_s) for n in names}
    for m in per[names[0]] if names else ():
        vals = [per[n].get(m, (None,))[0] for n in names]
        _, sign, rollouts, simulated = per[names[0]][m]
        ok = [v is not None and np.isfinite(v) for v in vals]
        row = {"values": vals, "larger_is_more_robust": sign > 0,
               "mjx_rollouts": rollouts, "simulated_s": simulated,
               "kendall_tau": None, "kendall_tau_progress": None, "n_controllers": sum(ok)}
        if sum(ok) >= 2:
            x = sign * np.asarray([v for v, o in zip(vals, ok) if o], np.float64)
            for key, t in (("kendall_tau", "completion_rate"),
                           ("kendall_tau_progress", "mean_progress")):
                tau = metrics.kendall_tau(x, np.asarray(truth[t], np.float64)[ok])
                row[key] = None if np.isnan(tau) else tau
        out["measures"][m] = row
    return out


def measures_table(ra: dict) -> str:
    """``rank_agreement``'s measures as a Markdown table: Kendall τ against completion and
    progress, and the MJX rollouts and simulated seconds each cost, the ground truth's last."""
    fmt = lambda v: "n/a" if v is None else f"{v:+.2f}"  # noqa: E731
    rows = ["| measure | Kendall τ vs completion | vs progress | MJX rollouts a controller | "
            "simulated s |", "|---|---|---|---|---|"]
    rows += [f"| {m} | {fmt(x['kendall_tau'])} | {fmt(x['kendall_tau_progress'])} | "
             f"{x['mjx_rollouts']:,} | {x['simulated_s']:,.0f} |"
             for m, x in ra["measures"].items()]
    c = ra["ground_truth_cost"]
    rows.append(f"| ground truth (the tours) | | | {c['mjx_rollouts']:,} | "
                f"{c['simulated_s']:,.0f} |")
    return "\n".join(rows)


# ----------------------------------------------------------------------------- your controller
@dataclasses.dataclass(frozen=True)
class Batched:
    """A predictor written for batches, ``[B, H, W, 3] -> [B, 10]``, that also takes one frame
    ``[H, W, 3] -> [10]`` (the closed loop's call). Hashable, equal for the same function."""

    predict: Callable

    def __call__(self, params, images):
        if images.ndim == 3:
            return self.predict(params, images[None])[0]
        return self.predict(params, images)


def fresh_scenarios(scene: hk.HuskyScene, key, per_regime: int, regimes=hk.REGIMES, *,
                    corner_clear_m: float = 2.5, robot_clear_m: float = 1.0) -> dict:
    """Scenarios that need no demonstrations: per regime ``per_regime`` fresh layouts, each
    with the robot on the walkway's centre-line heading along the loop, at least
    ``corner_clear_m`` along the walkway from a corner (a goal ray then means "turn by θ"),
    and no obstacle within ``robot_clear_m`` of it (those are taken off the deck). Returns
    ``scenarios``' fields: "images", "pose", "layout", "regime", "group"."""
    cfg = scene.cfg
    starts = hk.side_starts(cfg)
    sides = np.diff(starts)
    if sides.min() <= 2 * corner_clear_m:
        raise ValueError(f"corner_clear_m={corner_clear_m} leaves no room on a "
                         f"{sides.min():.1f} m side; lower it")
    rows = []
    for regime, k in zip(regimes, jax.random.split(key, len(regimes))):
        k_lay, k_side, k_along = jax.random.split(k, 3)
        lay = hk.sample_layouts(scene, jax.random.split(k_lay, per_regime), regime)
        side = np.asarray(jax.random.randint(k_side, (per_regime,), 0, 4))
        along = np.asarray(jax.random.uniform(k_along, (per_regime,)))
        s_ = starts[side] + corner_clear_m + along * (sides[side] - 2 * corner_clear_m)
        xy, heading = hk.loop_point(cfg, s_)
        pose = np.concatenate([np.asarray(xy), np.asarray(heading)[:, None]], -1)
        near = lambda c: np.linalg.norm(np.asarray(c) - pose[:, None, :2], axis=-1) < (  # noqa: E731
            robot_clear_m)
        lay = lay.replace(cone_mask=np.asarray(lay.cone_mask) & ~near(lay.cone_xy),
                          barrier_mask=np.asarray(lay.barrier_mask) & ~near(lay.barrier_xy))
        lay = jax.tree.map(np.asarray, lay)
        images = np.asarray(jax.vmap(scene.render_pose)(lay, jnp.asarray(pose, jnp.float32)))
        rows.append({"images": images, "pose": pose.astype(np.float32), "layout": lay,
                     "regime": np.asarray([regime] * per_regime)})
    out = husky.stack_frames(rows)
    out["group"] = np.asarray([{"none": "none", "cones": "cones"}.get(r, "barriers")
                               for r in out["regime"]])
    return out


# controller_report is 83 lines, 23 of them its docstring: the bring-your-own-controller entry
# point's argument checks, then the same measures as run.
def controller_report(predict, params: dict, out_dir=None, *, scene: hk.HuskyScene, key,
                      truth_layouts: int = 64, scenarios_per_regime: int = 4, n_goals: int = 19,
                      speed_mps: float | None = None,
                      scene_search: husky_scene.SceneSearchConfig = husky_scene.SceneSearchConfig(
                          modes=("pose", "environment"), random_budgets=(),
                          screened_budgets=(1.0,)),
                      noise: rb.NoiseConfig = rb.NoiseConfig(),
                      verify: vh.HuskyVerifyConfig = vh.HuskyVerifyConfig(),
                      critic=search.no_critic, critic_params=None, log=print) -> dict:
    """The robustness report of any controllers, no training of ours needed.

    Args:
      predict: ``predict(params, images [B, H, W, 3] in [0, 1]) -> [B, 10]``, the robot's
        positions at +1 .. +5 s in its own frame (x forward, y left, metres); any JAX
        function, the same object for every controller (it is a static argument; wrapped in
        ``Batched`` for the closed loop's single frames).
      params: name -> that controller's params (one or more controllers).
      out_dir: where ``results.json`` and the figures go (None: nothing written).
      scene: the Husky scene the controllers see (``scenes.husky.sim.HuskyScene``: its image size is
        theirs); key: the one PRNG key everything is drawn from.
      truth_layouts: fresh layouts a regime for the ground truth (closed-loop tours in MJX).
      scenarios_per_regime, n_goals: the counterfactual pairs (``fresh_scenarios`` × goal rays
        over [-45°, 45°] at ``speed_mps``; default: the pace the controllers' own predictions
        imply on the scenarios).
      scene_search, noise, verify: how the counterfactuals are searched, the noise baseline,
        the judge (defaults: the CPU default's).
      critic, critic_params: a real-vs-generated critic for the reported L_c (default: one
        that cannot tell, ``search.no_critic``).

    Returns (and writes) {"controllers": name -> {"noise_eta_star_mean", "scene": mode ->
    ``husky_scene.summarise``, "cf_loss" ...}, "ground_truth", "rank_agreement" (two
    controllers or more), "provenance", "timings_s"}."""
    if not params:
        raise ValueError("params is empty: pass {name: controller params}")
    predict = predict if isinstance(predict, (Batched, nets.ModuleApply)) else Batched(predict)
    stages = Stages("report", log)
    k_sc, k_noise, k_search, k_truth = jax.random.split(key, 4)
    sc = fresh_scenarios(scene, k_sc, scenarios_per_regime)
    if speed_mps is None:
        speed_mps = float(np.mean([gl.demonstrated_speed(np.asarray(predict(p, sc["images"])))
                                   for p in params.values()]))
    thetas, goals = gl.goal_grid(n_goals, speed_mps)
    goals = np.asarray(goals)
    n_s = len(sc["images"])
    pairs = dict(layouts=jax.tree.map(lambda a: np.repeat(a, n_goals, 0), sc["layout"]),
                 poses=np.repeat(sc["pose"], n_goals, 0), goals=np.tile(goals, (n_s, 1, 1)))
    th = np.tile(np.asarray(thetas), n_s)
    res = {"provenance": provenance(), "device": device_kind(), "n_scenarios": n_s,
           "n_goals": n_goals, "speed_mps": speed_mps, "scenario_groups": sc["group"].tolist(),
           "controllers": {}}
    decks = {}
    for name, p in params.items():
        with stages(f"noise_{name}", f"controller {name}: noise baseline"):
            eta = np.asarray(rb.noise_baseline(predict, p, sc["images"], k_noise, noise).eta_star)
        fin = np.isfinite(eta)
        row = {"noise_eta_star_mean": float(eta[fin].mean()) if fin.any() else None}
        k_search, k = jax.random.split(k_search)
        decks[name] = husky_scene.by_mode(
            scene_search, scene, predict, critic, search.SearchParams(None, critic_params, p),
            pairs["layouts"], pairs["poses"], pairs["goals"], k, verify=verify, thetas=th,
            stages=stages, name=name)
        row["scene"] = {m: husky_scene.summarise(r, th) for m, r in decks[name].items()}
        row.update(_scene_row(decks[name][scene_search.modes[0]], n_s, n_goals, sc))
        res["controllers"][name] = row
        log(f"[report] {name}: " + ", ".join(f"{m} verified {r['verified_rate']:.2f}"
                                             for m, r in row["scene"].items()))
    with stages("ground_truth", f"ground truth: {len(params)} controllers x "
                f"{truth_layouts} fresh layouts a regime, toured in MJX"):
        res["ground_truth"] = ground_truth(scene, predict, params, k_truth, truth_layouts)
    if len(params) >= 2:
        res["rank_agreement"] = rank_agreement(res, verify.horizon_s)
    res["timings_s"] = stages.timings_s
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        for name, d in decks.items():
            for m, r in d.items():
                husky_scene.figure(scene, r, husky_scene.pick_examples(r, th),
                                   out / f"scene_{name}_{m}.png",
                                   title=f"controller {name}, scene counterfactuals, {m}: "
                                         f"original (rows 1, 3), counterfactual (rows 2, 4)")
        write_json(out / "results.json", res)
    return res


# ----------------------------------------------------------------------------- augmentation
def _tours(cfg: Config, prep: husky.Prepared, params: dict, key=None, layouts=None,
           keys=None) -> dict:
    """Every model in ``params`` (name -> predictor params) on the same layouts and world
    keys: ``tour_layouts`` fresh cones + barriers ones drawn with ``key`` (never used for
    training), or the given ``layouts`` and ``keys``; completion with its 95 % interval and
    each tour's progress."""
    if layouts is not None and keys is None:
        raise ValueError("given layouts need their world keys: pass keys [N] too")
    if layouts is None:
        k_lay, k_run = jax.random.split(key)
        n = cfg.augment.tour_layouts
        layouts = hk.sample_layouts(prep.scene, jax.random.split(k_lay, n), "cones+barriers")
        keys = jax.random.split(k_run, n)
    layouts = jax.tree.map(jnp.asarray, layouts)
    n = len(layouts.cone_mask)
    out = {}
    for name, p in params.items():
        row, tours = _tour(prep.scene, prep.predict, mpc.MPCConfig(), p, keys, layouts)
        out[name] = row | {"n_layouts": n, "progress": tours["progress"].tolist()}
    return out


def _goal_selection(acfg: AugmentConfig) -> dict:
    """The settings that choose the goal-reaching decks (``augment_scene``,
    ``augment_controller``)."""
    return {k: getattr(acfg, k) for k in ("pool_frames", "pool_goals", "fail_m",
                                          "min_modifications")}


def _demo_counts(extra: dict) -> dict:
    """Per added demo set (``husky_demos_on`` arrays): decks, clean tours, frames."""
    return {k: {"decks": int(len(e["demo_completed"])),
                "completed_without_collision": int(
                    np.sum(e["demo_completed"] & (e["demo_collisions"] == 0))),
                "frames": int(len(e["images"]))} for k, e in extra.items()}


def _retrain_on(cfg: Config, prep: husky.Prepared, out: Path, seed: int, name: str,
                extra: dict, spec_extra: dict, tag: str, stages: Stages, log,
                progress: bool) -> dict:
    """Controller ``name`` retrained (its key, its own demos plus each set of ``extra``: kind
    -> ``husky_demos_on`` arrays) once per kind, cached under
    ``checkpoints/controller_<name>_<tag><kind>``, keyed by everything upstream (the decks
    come from the search) plus ``spec_extra`` (the settings that chose the decks, and only
    those: a setting of the measurement alone does not retrain). Returns "<name>+<kind>" ->
    params (kinds with no completed demo are skipped, and said so)."""
    hcfg = cfg.husky
    own, held = prep.data[_regime(name)], prep.held_out[_regime(name)]
    models = {}
    for kind, e in extra.items():
        if len(e["images"]) == 0:
            log(f"[robustness] augment {name}+{kind}: no demo completed; not retrained")
            continue
        joined = ds.concat_demos([own, e])
        tr = np.concatenate([~held, np.ones(len(e["images"]), bool)])
        va = np.concatenate([held, np.zeros(len(e["images"]), bool)])
        spec = {**husky.controller_spec(hcfg, seed, name), "augment": kind, **spec_extra,
                "husky": hcfg}
        with stages(f"retrain_{name}_{kind}", f"controller {name} + {len(e['images'])} "
                    f"{kind} frames"):
            models[f"{name}+{kind}"], _ = cached(
                out / "checkpoints" / f"controller_{name}_{tag}{kind}", spec,
                lambda joined=joined, tr=tr, va=va, kind=kind: husky.train_controller(
                    hcfg, prep.scene, husky.controller_key(seed, name), joined, tr, va,
                    f"{name}+{kind}", progress))
    return models


def _decks_figure(prep: husky.Prepared, src, cf, poses, path, k: int = 6,
                  title: str = "source decks (top) and the counterfactual decks the "
                               "demonstrator toured") -> None:
    """The first ``k`` source decks (top) over their counterfactual decks, from above."""
    k = min(k, len(poses))
    over = jax.vmap(lambda lay, pose: prep.scene.render_overview(lay, pose))
    take = lambda t: jax.tree.map(lambda a: jnp.asarray(a[:k]), t)  # noqa: E731
    poses = jnp.asarray(poses[:k])
    plots.counterfactual_rows(np.asarray(over(take(src), poses)),
                              {"counterfactual deck": np.asarray(over(take(cf), poses))},
                              path, title=title)


# augment_controller is 96 lines: select the pool's decks, tour them with the demonstrator,
# retrain, score every model on the same layouts; one block of results.json built in order.
def augment_controller(cfg: Config, prep: husky.Prepared, out: Path, *, seed: int, name: str,
                       sc: dict, goals, fns: dict, search_keys: tuple, before: dict,
                       stages: Stages, log=print, progress: bool = True) -> dict:
    """Counterfactual data augmentation of controller ``name`` (``AugmentConfig`` says how),
    on the latent path: ``before`` is ``name``'s latent sweep row (None: swept here, as the
    retrained models are, e.g. when the analysis ran in scene space only).

    Returns the ``"augment"`` block of ``results.json``: the pool, what was selected and why
    the rest was not, the added demos, and per model (``name``, ``name+cf``, ``name+source``
    and ``a`` for reference) the tour completion on held-out cones + barriers layouts and, but
    for ``a``, the counterfactual loss on the analysis's scenarios; writes ``augment.png`` and
    ``augment_decks.png``."""
    acfg, hcfg = cfg.augment, cfg.husky
    regime = "cones+barriers"
    k_search, k_verify, k_demo, k_tours = jax.random.split(husky.key_of(seed, "augment"), 4)
    pool = husky.held_out_frames(hcfg, prep, regime, acfg.pool_frames,
                                 _in_view(cfg, prep.data[regime], "barrier"),
                                 what="the augmentation pool", held=False)
    _, pool_goals = gl.goal_grid(acfg.pool_goals, prep.speed)
    pool_goals = np.asarray(pool_goals)
    params = prep.controllers[name]
    sw, v = sweep_and_verify(cfg, prep, fns, params, pool, pool_goals, k_search, k_verify,
                             stages, f"{name}_pool")
    mods = v["added"] + v["removed"] + v["moved"]
    fails = v["error_before"] > acfg.fail_m
    pick_ = v["realisable"] & (mods >= acfg.min_modifications) & fails
    block = {
        "controller": name, "decks": "latent", "config": dataclasses.asdict(acfg),
        "pool": {"frames": acfg.pool_frames, "goals": acfg.pool_goals,
                 "searches": int(len(mods)), "from": f"training demos of {regime}, a barrier "
                                                     "in view, away from the corners"},
        "selected": int(pick_.sum()),
        "not_selected": {"unrealisable": int((~v["realisable"]).sum()),
                         "unmodified": int((v["realisable"] & (mods < acfg.min_modifications))
                                           .sum()),
                         "goal_already_met": int((v["realisable"]
                                                  & (mods >= acfg.min_modifications)
                                                  & ~fails).sum())},
        "selected_modifications": {k: float(np.mean(v[k][pick_])) if pick_.any() else None
                                   for k in ("added", "removed", "moved")},
    }
    log(f"[robustness] augment {name}: {block['selected']} of {len(mods)} counterfactual decks "
        f"selected ({block['not_selected']})")
    if not pick_.any():
        block["result"] = "no counterfactual deck qualified: nothing to add, nothing retrained"
        return block
    n_g = len(pool_goals)
    src = jax.tree.map(lambda a: np.repeat(a, n_g, 0)[pick_], pool["layout"])
    cf = jax.tree.map(lambda a: np.asarray(a)[pick_], v["layouts_after"])
    demo_kw = dict(batch_size=hcfg.demo_batch, record_every=hcfg.record_every,
                   progress=progress)
    with stages(f"augment_demos_{name}", f"the demonstrator on {int(pick_.sum())} "
                f"counterfactual decks and on their {int(pick_.sum())} source decks"):
        # The same key for both: the same planning draws, only the decks differ.
        extra = {"cf": ds.husky_demos_on(prep.scene, k_demo, cf, regime="counterfactual",
                                         **demo_kw)[0],
                 "source": ds.husky_demos_on(prep.scene, k_demo, src, regime="source",
                                             **demo_kw)[0]}
    block["demos"] = _demo_counts(extra)
    models = {name: params, **_retrain_on(cfg, prep, out, seed, name, extra,
                                           _goal_selection(acfg), "", stages, log, progress)}
    rows = {}
    for m, p in models.items():
        if m == name and before is not None:
            rows[m] = {k: before[k] for k in ("cf_loss", "cf_loss_g", "cf_loss_p", "cf_loss_c",
                                              "verified_improvement_rate")}
            continue
        sw_m, v_m = sweep_and_verify(cfg, prep, fns, p, sc, goals, *search_keys, stages,
                                     m.replace("+", "_"))
        rows[m] = {"cf_loss": float(np.mean(sw_m.l_cgen)), "cf_loss_g": float(np.mean(sw_m.l_g)),
                   "cf_loss_p": float(np.mean(sw_m.l_p)), "cf_loss_c": float(np.mean(sw_m.l_c)),
                   "verified_improvement_rate": float(np.mean(v_m["improved"]))}
    with stages(f"tours_{name}", f"{len(models) + 1} models x {acfg.tour_layouts} held-out "
                f"cones+barriers tours"):
        tours = _tours(cfg, prep, {**models, "a": prep.controllers["a"]}, k_tours)
    block["models"] = {m: {**rows.get(m, {"cf_loss": None}), "tours": t}
                       for m, t in tours.items()}
    # The same layouts and keys for every model: paired per-layout differences.
    block["paired_progress"] = {f"{m} - {name}": paired_difference(
        tours[m]["progress"], tours[name]["progress"]) for m in tours if m != name}
    block["held_out_layouts"] = acfg.tour_layouts
    plots.augmentation({m: {"completion_rate": r["tours"]["completion_rate"],
                            "completion_ci": r["tours"]["completion_ci"],
                            "mean_progress": r["tours"]["mean_progress"],
                            "cf_loss": r["cf_loss"]} for m, r in block["models"].items()},
                       out / "augment.png",
                       title=f"counterfactual data augmentation of controller {name} "
                             f"({block['selected']} decks; ± 95 % interval over "
                             f"{acfg.tour_layouts} held-out layouts)")
    _decks_figure(prep, src, cf, np.repeat(pool["pose"], n_g, 0)[pick_],
                  out / "augment_decks.png", title="source decks (top) and the counterfactual "
                                                   "decks the demonstrator was run on")
    for m, r in block["models"].items():
        log(f"[robustness] augment {m}: tours {r['tours']['completion_rate']:.2f} "
            f"{r['tours']['completion_ci']}, cf loss {r['cf_loss']}")
    return block


def _augmented(cfg: Config, prep: husky.Prepared, out: Path, seed: int, name: str,
               decks: dict, key, spec_extra: dict, tag: str, what: str, stages: Stages, log,
               progress: bool) -> tuple[dict, dict]:
    """The demonstrator's tours of each set of ``decks`` (kind -> layouts, "cf" first; one
    planning key ``key`` for all, so only the decks differ) and ``name`` retrained on each
    (``_retrain_on`` with ``spec_extra`` and ``tag``). Returns the demo counts and the models
    to tour: ``name``, ``name+<kind>`` and ``a``."""
    hcfg = cfg.husky
    n = len(np.asarray(decks["cf"].cone_mask))
    with stages(f"augment_demos_{name}", f"the demonstrator on {n} {what}, random and source "
                f"decks each"):
        extra = {k: ds.husky_demos_on(prep.scene, key, d, regime=k, batch_size=hcfg.demo_batch,
                                      record_every=hcfg.record_every, progress=progress)[0]
                 for k, d in decks.items()}
    models = {name: prep.controllers[name],
              **_retrain_on(cfg, prep, out, seed, name, extra, spec_extra, tag, stages, log,
                            progress),
              "a": prep.controllers["a"]}
    return _demo_counts(extra), models


def _paired(tours: dict, name: str, *, against_name: bool = True) -> dict:
    """Paired progress differences over the same tours: every model against ``name`` (unless
    ``against_name`` is False), and ``name+cf`` against each control it has."""
    out = ({f"{m} - {name}": paired_difference(tours[m]["progress"], tours[name]["progress"])
            for m in tours if m != name} if against_name else {})
    for control in ("random", "source"):
        if f"{name}+cf" in tours and f"{name}+{control}" in tours:
            out[f"{name}+cf - {name}+{control}"] = paired_difference(
                tours[f"{name}+cf"]["progress"], tours[f"{name}+{control}"]["progress"])
    return out


def _tours_figure(tours: dict, path, title: str) -> None:
    plots.augmentation({m: {"completion_rate": t["completion_rate"],
                            "completion_ci": t["completion_ci"],
                            "mean_progress": t["mean_progress"], "cf_loss": None}
                        for m, t in tours.items()}, path, title=title)


def one_per_group(mask, group, cost) -> np.ndarray:
    """Boolean [N]: of the rows where ``mask`` holds, one per value of ``group``, the one of
    lowest ``cost`` (the first among equals)."""
    mask, group, cost = np.asarray(mask, bool), np.asarray(group), np.asarray(cost)
    out = np.zeros(len(mask), bool)
    for g in np.unique(group[mask]):
        rows = np.nonzero(mask & (group == g))[0]
        out[rows[np.argmin(cost[rows])]] = True
    return out


# augment_scene is 88 lines, 15 of them its docstring: augment_controller's steps on scene-space
# decks.
def augment_scene(cfg: Config, prep: husky.Prepared, out: Path, *, seed: int, name: str,
                  stages: Stages, log=print, progress: bool = True) -> dict:
    """Counterfactual data augmentation as KING did it, in scene space: controller ``name``'s
    goal-reaching counterfactual decks (obstacle edits only: a deck the demonstrator can tour;
    ``SceneSearchConfig``'s search pooled with its screened baseline, every deck verified in
    MJX) on training-side cones + barriers frames with a barrier in view (``AugmentConfig``:
    ``pool_frames`` × ``pool_goals``), qualified when verified, edited by at least
    ``min_modifications`` obstacles and failed by the controller on the original (driven error
    above ``fail_m``), and kept one per source deck (the smallest edit among its goals), so
    every set below holds distinct decks. The demonstrator tours each kept deck; ``name`` is
    retrained (its key, its demos plus those) three ways: + the counterfactual decks' demos, +
    as many random cones + barriers decks' (the same planning key), + their source decks'.
    Every model tours the same ``tour_layouts`` fresh cones + barriers layouts.

    Returns the ``"augment"`` block of ``results.json`` (pool, selection, demos, per model the
    tours, paired progress differences against ``name`` and between the augmentations);
    writes ``augment.png`` and ``augment_decks.png``."""
    acfg, hcfg = cfg.augment, cfg.husky
    regime = "cones+barriers"
    k_search, k_demo, k_rand, k_tours = jax.random.split(husky.key_of(seed, "augment"), 4)
    pool = husky.held_out_frames(hcfg, prep, regime, acfg.pool_frames,
                                 _in_view(cfg, prep.data[regime], "barrier"),
                                 what="the augmentation pool", held=False)
    thetas, pool_goals = gl.goal_grid(acfg.pool_goals, prep.speed)
    n_f, n_g = acfg.pool_frames, acfg.pool_goals
    src_all = jax.tree.map(lambda a: np.repeat(a, n_g, 0), pool["layout"])
    ss = dataclasses.replace(hcfg.scene_search, random_budgets=())
    with stages(f"augment_pool_{name}", f"controller {name}: {n_f * n_g} scene searches "
                f"(environment) on training frames for the augmentation"):
        r = husky_scene.counterfactual_decks(
            ss, prep.scene, prep.predict, prep.critic,
            search.SearchParams(None, prep.critic_params, prep.controllers[name]), src_all,
            np.repeat(pool["pose"], n_g, 0), np.tile(np.asarray(pool_goals), (n_f, 1, 1)),
            k_search, mode="environment", verify=hcfg.verify,
            thetas=np.tile(np.asarray(thetas), n_f))
    best = r.get("pooled", r)
    mods = sum(np.asarray(best[k]) for k in ("cones_added", "cones_removed", "barriers_added",
                                              "barriers_removed", "moved"))
    fails = np.asarray(best["error_before"]) > acfg.fail_m
    ok = np.asarray(best["verified"], bool)
    qualified = ok & (mods >= acfg.min_modifications) & fails
    # One counterfactual per source deck (its smallest edit over the goals that qualified), so
    # that the counterfactual, random and source sets each hold n_pick distinct decks.
    source_of = np.repeat(np.asarray(prep.data[regime]["demo"])[pool["index"]], n_g)
    pick_ = one_per_group(qualified, source_of, mods)
    n_pick = int(pick_.sum())
    block = {"controller": name, "space": "scene (environment edits)", "decks": "goal",
             "config": dataclasses.asdict(acfg),
             "pool": {"frames": n_f, "goals": n_g, "searches": int(len(mods)),
                      "verified_rate": float(ok.mean()),
                      "from": f"training demos of {regime}, a barrier in view"},
             "selected": n_pick, "qualified": int(qualified.sum()),
             "source_decks": int(len(np.unique(source_of))),
             "not_selected": {"not_verified": int((~ok).sum()),
                              "unmodified": int((ok & (mods < acfg.min_modifications)).sum()),
                              "goal_already_met": int((ok & (mods >= acfg.min_modifications)
                                                       & ~fails).sum()),
                              "same_source_deck": int((qualified & ~pick_).sum())},
             "selected_edits": husky_scene.verified_edits(
                 {**best, "verified": pick_})}
    log(f"[robustness] augment {name}: {n_pick} of {len(mods)} counterfactual decks selected "
        f"({block['not_selected']})")
    if not n_pick:
        block["result"] = "no counterfactual deck qualified: nothing to add, nothing retrained"
        return block
    decks = {"cf": _take(best["layout"], pick_),
             "random": jax.tree.map(np.asarray, hk.sample_layouts(
                 prep.scene, jax.random.split(k_rand, n_pick), regime)),
             "source": _take(src_all, pick_)}
    block["demos"], models = _augmented(
        cfg, prep, out, seed, name, decks, k_demo,
        {"space": "scene", "selection": "one per source deck", **_goal_selection(acfg)},
        "scene_", "counterfactual", stages, log, progress)
    with stages(f"tours_{name}", f"{len(models)} models x {acfg.tour_layouts} held-out "
                f"cones+barriers tours"):
        tours = _tours(cfg, prep, models, k_tours)
    block["models"] = {m: {"tours": t} for m, t in tours.items()}
    block["paired_progress"] = _paired(tours, name)
    block["held_out_layouts"] = acfg.tour_layouts
    _tours_figure(tours, out / "augment.png",
                  f"scene-space counterfactual augmentation of controller {name} ({n_pick} "
                  f"decks each; ± 95 % interval over {acfg.tour_layouts} held-out layouts)")
    _decks_figure(prep, decks["source"], decks["cf"], np.repeat(pool["pose"], n_g, 0)[pick_],
                  out / "augment_decks.png")
    for m, t in tours.items():
        log(f"[robustness] augment {m}: tours {t['completion_rate']:.2f} "
            f"{t['completion_ci']}, progress {t['mean_progress']:.3f}")
    return block


def _failure_decks(cfg: Config, prep: husky.Prepared, name: str, key, n: int) -> dict:
    """Controller ``name``'s smallest verified failure-inducing edits
    (``husky_failure.failure_edits``, ``cfg.failure``) of ``n`` fresh cones + barriers layouts
    drawn with ``key``; ``broken``: the decks a verified edit broke (not failed unedited)."""
    k_lay, k_run = jax.random.split(key)
    layouts = hk.sample_layouts(prep.scene, jax.random.split(k_lay, n), "cones+barriers")
    res = husky_failure.failure_edits(cfg.failure, prep.scene, prep.predict,
                                      prep.controllers[name], layouts, k_run)
    res["broken"] = np.asarray(res["found"]) & ~np.asarray(res["failed_before"])
    return res


def _take(tree, mask):
    return jax.tree.map(lambda a: np.asarray(a)[mask], tree)


# augment_failure is 85 lines, 15 of them its docstring: augment_controller's steps on failure
# decks, as KING did it.
def augment_failure(cfg: Config, prep: husky.Prepared, out: Path, *, seed: int, name: str,
                    stages: Stages, log=print, progress: bool = True) -> dict:
    """Counterfactual data augmentation as KING did it: controller ``name``'s smallest
    verified failure-inducing edits (``husky_failure``: obstacles added, removed or moved
    near the start; realisable, driven in MJX into a collision the original deck did not
    have, and driven without one by the demonstrator) of ``failure_layouts`` fresh
    cones + barriers layouts. The decks it already failed unedited, or that no edit broke,
    are not used. The demonstrator tours each failure deck; ``name`` is retrained (its key,
    its demos plus those) three ways: + the failure decks' demos, + as many fresh random
    cones + barriers decks' (the same planning key), + their source decks' (the layouts
    before the edit, so that this control isolates the edit).

    Every model tours ``tour_layouts`` held-out cones + barriers layouts, and ``name``'s
    failure decks of a second fresh draw of ``eval_layouts`` layouts (from the start pose
    where it failed). Returns the ``"augment"`` block of ``results.json``: selection, demos,
    per model both tours, paired progress differences on each; writes ``augment.png`` and
    ``augment_decks.png``."""
    acfg = cfg.augment
    regime = "cones+barriers"
    k_pool, k_demo, k_rand, k_tours, k_eval = jax.random.split(
        husky.key_of(seed, "augment_failure"), 5)
    fc = cfg.failure
    with stages(f"augment_pool_{name}", f"controller {name}: the smallest failure-inducing "
                f"edit of {acfg.failure_layouts} fresh {regime} decks ({fc.draws} random "
                f"edits each, the best {fc.keep} driven in MJX)"):
        pool = _failure_decks(cfg, prep, name, k_pool, acfg.failure_layouts)
    pick_ = pool["broken"]
    n_pick = int(pick_.sum())
    before = np.asarray(pool["failed_before"])
    block = {"controller": name, "space": "scene (failure-inducing environment edits)",
             "decks": "failure", "config": dataclasses.asdict(acfg),
             "failure_config": dataclasses.asdict(fc),
             "pool": {"layouts": acfg.failure_layouts, "from": f"fresh {regime} layouts",
                      **husky_failure.summarise(pool)},
             "selected": n_pick,
             "not_selected": {"failed_unedited": int(before.sum()),
                              "no_failure_found": int((~before & ~pick_).sum())}}
    if n_pick:
        block["selected_edits"] = {"mean": float(np.mean(pool["min_edits"][pick_])),
                                   "counts": {int(k): int(v) for k, v in zip(*np.unique(
                                       pool["min_edits"][pick_], return_counts=True))}}
    log(f"[robustness] augment {name}: {n_pick} of {acfg.failure_layouts} fresh decks broken "
        f"by a verified edit ({block['not_selected']})")
    if not n_pick:
        block["result"] = "no failure-inducing deck verified: nothing to add, nothing retrained"
        return block
    decks = {"cf": _take(pool["layout_chosen"], pick_),
             "random": jax.tree.map(np.asarray, hk.sample_layouts(
                 prep.scene, jax.random.split(k_rand, n_pick), regime)),
             "source": _take(pool["layout_before"], pick_)}
    block["demos"], models = _augmented(
        cfg, prep, out, seed, name, decks, k_demo,
        {"space": "scene", "decks": "failure", "failure_layouts": acfg.failure_layouts,
         "failure": dataclasses.asdict(fc)}, "failure_", "failure", stages, log, progress)
    with stages(f"tours_{name}", f"{len(models)} models x {acfg.tour_layouts} held-out "
                f"{regime} tours"):
        tours = _tours(cfg, prep, models, k_tours)
    with stages(f"augment_eval_{name}", f"controller {name}'s failure decks of a fresh "
                f"draw of {acfg.eval_layouts}, toured by {len(models)} models"):
        ev = _failure_decks(cfg, prep, name, k_eval, acfg.eval_layouts)
        n_ev = int(ev["broken"].sum())
        block["eval_decks"] = {"layouts": acfg.eval_layouts, "broken": n_ev,
                               **husky_failure.summarise(ev)}
        # the world keys of the drives that broke name: each tour starts where name failed
        on_fail = (_tours(cfg, prep, models, layouts=_take(ev["layout_chosen"], ev["broken"]),
                          keys=jnp.asarray(ev["keys"])[ev["broken"]]) if n_ev else {})
    block["models"] = {m: {"tours": t, **({"failure_decks": on_fail[m]} if on_fail else {})}
                       for m, t in tours.items()}
    block["held_out_layouts"] = acfg.tour_layouts
    block["paired_progress"] = _paired(tours, name)
    if on_fail:  # name's failure decks were chosen because name fails them: against name,
        # every model wins there by construction, so only the augmentations are compared
        block["paired_progress_failure_decks"] = _paired(on_fail, name, against_name=False)
    _tours_figure(tours, out / "augment.png",
                  f"failure-deck augmentation of controller {name} ({n_pick} decks each; "
                  f"± 95 % interval over {acfg.tour_layouts} held-out layouts)")
    _decks_figure(prep, decks["source"], decks["cf"], np.asarray(pool["pose_before"])[pick_],
                  out / "augment_decks.png", title=f"source decks (top) and {name}'s "
                  f"failure-inducing edits of them, which the demonstrator toured")
    for m, t in tours.items():
        extra_ = (f"; on {n_ev} fresh failure decks {on_fail[m]['completion_rate']:.2f}, "
                  f"progress {on_fail[m]['mean_progress']:.3f}" if on_fail else "")
        log(f"[robustness] augment {m}: tours {t['completion_rate']:.2f} "
            f"{t['completion_ci']}, progress {t['mean_progress']:.3f}{extra_}")
    return block


# ----------------------------------------------------------------------------- the paper's claims
def claims(results: dict) -> dict:
    """The paper's robustness findings as numbers of one run (our criteria, since the paper
    states them in words): name -> (differences, tol). Each difference is oriented so that the
    claim says it is positive; ``tol`` not None marks a similarity claim, whose differences
    must lie within ± tol. NaN where a number is missing.

    - ``noise_similar``: every controller's mean η* within 25 % of every other's (log ratios
      of the pairs ab, ac, bc within ± log 1.25; the paired per-(scenario, draw) differences
      are in ``results["noise_paired"]``);
    - ``cf_loss_a_lt_b_lt_c`` (b - a, c - b); ``l_g_a_lt_b_lt_c`` (the same on L_g);
      ``b_worse_l_g_than_a``; ``b_similar_l_p_to_a`` ((b - a) / a of L_p within ± 0.2);
      ``b_worse_on_barriers`` (b's mean loss on the barrier scenarios minus a's);
    - ``c_removes_obstacles``: c's counterfactuals remove more obstacles than they add, and
      more than a's remove;
    - ours, not the paper's: ``obstacle_rate_a_gt_b_gt_c``, the pooled verified rate of the
      scene search with obstacle edits only (the "environment" mode) orders a > b > c, the
      simulator's order of the three (NaN without that mode).
    """
    c = results["controllers"]
    num = lambda v: np.nan if v is None else float(v)  # noqa: E731
    eta = {n: num(c[n]["noise_eta_star_mean"]) for n in "abc"}
    with np.errstate(divide="ignore", invalid="ignore"):
        log_eta = {n: np.log(v) for n, v in eta.items()}
    barrier = {n: [r["cf_loss"] for r in c[n]["per_scenario"] if r["group"] == "barriers"]
               for n in "ab"}
    diff = lambda k, u, v: c[v][k] - c[u][k]  # noqa: E731
    mods = {n: c[n]["modifications"] for n in "ac"}
    env = {n: num(SCENE_KEYS["pooled_verified_rate"](c[n]["scene"]["environment"]))
           if "environment" in c[n].get("scene", {}) else np.nan for n in "abc"}
    return {
        "noise_similar": ([log_eta[u] - log_eta[v] for u, v in ("ab", "ac", "bc")],
                          float(np.log(1.25))),
        "cf_loss_a_lt_b_lt_c": ([diff("cf_loss", "a", "b"), diff("cf_loss", "b", "c")], None),
        "l_g_a_lt_b_lt_c": ([diff("cf_loss_g", "a", "b"), diff("cf_loss_g", "b", "c")], None),
        "b_worse_l_g_than_a": ([diff("cf_loss_g", "a", "b")], None),
        "b_similar_l_p_to_a": ([_ratio(diff("cf_loss_p", "a", "b"), c["a"]["cf_loss_p"])],
                               0.2),
        "b_worse_on_barriers": ([np.mean(barrier["b"]) - np.mean(barrier["a"])
                                 if barrier["a"] else np.nan], None),
        "c_removes_obstacles": ([mods["c"]["removed"] - mods["c"]["added"],
                                 mods["c"]["removed"] - mods["a"]["removed"]], None),
        "obstacle_rate_a_gt_b_gt_c": ([env["a"] - env["b"], env["b"] - env["c"]], None),
    }


def _ratio(a, b) -> float:
    with np.errstate(divide="ignore", invalid="ignore"):
        return float(np.float64(a) / np.float64(b))


def findings(results: dict) -> dict:
    """Each of ``claims`` tested on one run's numbers: True / False, None where a number is
    missing (over seeds, ``summarise_seeds`` gives each a verdict from its interval)."""
    out = {}
    for name, (d, tol) in claims(results).items():
        d = np.asarray(d, np.float64)
        out[name] = (None if not np.all(np.isfinite(d)) else
                     bool(np.all(np.abs(d) <= tol)) if tol is not None else bool(np.all(d > 0)))
    return out


def paired_difference(a, b, *, n_boot: int = 2000, seed: int = 0) -> dict:
    """Mean of ``a - b`` over paired samples (NaN / inf pairs dropped) and its 95 % bootstrap
    interval (``metrics.bootstrap_mean_ci``: ``n_boot`` resamples of the pairs, NumPy
    generator ``seed``)."""
    with np.errstate(invalid="ignore"):  # inf - inf: a pair that never broke, dropped
        d = np.asarray(a, np.float64).ravel() - np.asarray(b, np.float64).ravel()
    n = int(np.isfinite(d).sum())
    if n == 0:
        return {"mean": None, "ci": None, "n": 0}
    m, lo, hi = metrics.bootstrap_mean_ci(d, n_boot=n_boot, seed=seed)
    return {"mean": m, "ci": [lo, hi], "n": n}


SCENE_KEYS = {"verified_rate": lambda r: r["verified_rate"],
              "pooled_verified_rate": lambda r: r.get("pooled", r)["verified_rate"]}


SEED_KEYS = ("noise_eta_star_mean", "cf_loss", "cf_loss_g", "cf_loss_p", "cf_loss_c",
             "modifications_mean", "verified_improvement_rate", "unrealisable_rate")


def summarise_seeds(runs: list[dict]) -> dict:
    """Mean, std and per-seed values of each controller's numbers over runs of several seeds,
    and for each of the paper's findings the number of seeds where it holds and its
    ``metrics.verdict`` over the seeds: "holds", "reversed" or "not resolved" from the
    bootstrap interval of each of its differences (``claims``), not from one run's sign."""
    out = {"seeds": [r["seed"] for r in runs], "controllers": {}, "findings": {}}
    for n in husky.CONTROLLERS:
        out["controllers"][n] = {}
        for k in SEED_KEYS:
            vals = [r["controllers"][n][k] for r in runs]
            ok = [v for v in vals if v is not None]
            out["controllers"][n][k] = {"mean": float(np.mean(ok)) if ok else None,
                                        "std": float(np.std(ok, ddof=1)) if len(ok) > 1
                                        else None, "per_seed": vals}
    modes = [m for m in runs[0]["controllers"]["a"].get("scene", {})
             if all(m in r["controllers"][n].get("scene", {}) for r in runs
                    for n in husky.CONTROLLERS)]
    if modes:  # the verified rates, the gradient search's and pooled, per mode
        out["scene"] = {m: {n: {k: over_seeds([f(r["controllers"][n]["scene"][m])
                                               for r in runs], (0.0, 1.0))
                                for k, f in SCENE_KEYS.items()}
                            for n in husky.CONTROLLERS} for m in modes}
        for m in modes:
            for n in husky.CONTROLLERS:
                out["controllers"][n][f"pooled_verified_{m}"] = out["scene"][m][n][
                    "pooled_verified_rate"]
    out["runs"] = [{**run_record(r), "total_s": (r.get("timings_s") or {}).get("total_s")}
                   for r in runs]
    if all((r.get("augment") or {}).get("paired_progress") for r in runs):
        out["augment"] = augment_over_seeds([r["augment"] for r in runs])
    tested = [findings(r) for r in runs]
    numbers = [claims(r) for r in runs]
    for f in tested[0]:
        held = [t[f] for t in tested]
        v = metrics.verdict([n[f][0] for n in numbers], tol=numbers[0][f][1])
        out["findings"][f] = {"holds_in": int(sum(h is True for h in held)),
                              "fails_in": int(sum(h is False for h in held)),
                              "of": len(held), "per_seed": held, **v}
    return out


def augment_over_seeds(blocks: list[dict]) -> dict:
    """The augmentation's ``"augment"`` blocks of several seeds: decks selected, each model's
    tour completion and mean progress (``over_seeds``), and each paired progress difference
    as a verdict over the seeds (``metrics.verdict`` of the per-seed means: "holds" when its
    t-interval lies above 0) beside the difference pooled over every seed's layouts (a
    bootstrap over layouts: conditional on the models trained, narrower). The held-out tours
    give ``models[m]`` (completion, progress, the share of tours with a collision) and
    ``paired_progress``; the failure decks of a fresh draw, where every seed has them,
    ``models[m]["failure_decks"]`` and ``paired_progress_failure_decks`` (the augmentations
    against each other only: the controller fails those decks by construction)."""
    models = [m for m in blocks[0]["models"] if all(m in b["models"] for b in blocks)]
    out = {"controller": blocks[0]["controller"], "decks": blocks[0].get("decks"),
           "selected": over_seeds([b["selected"] for b in blocks]),
           "held_out_layouts": [b["held_out_layouts"] for b in blocks],
           "models": {m: {} for m in models}}
    sets = [("tours", "paired_progress")]
    if all("failure_decks" in b["models"].get(m, {}) for b in blocks for m in models):
        sets.append(("failure_decks", "paired_progress_failure_decks"))
        out["eval_decks"] = over_seeds([b["eval_decks"]["broken"] for b in blocks])
    for where, pairs_key in sets:
        tours = lambda m, k: [b["models"][m][where].get(k) for b in blocks]  # noqa: E731
        rows = {m: {k: over_seeds(tours(m, k), (0, 1)) for k in
                    ("completion_rate", "mean_progress", "tours_with_collision")}
                for m in models}
        for m in models:
            if where == "tours":
                out["models"][m].update(rows[m])
            else:
                out["models"][m][where] = rows[m]
        pairs = [k for k in blocks[0][pairs_key] if all(k in b[pairs_key] for b in blocks)
                 # on the controller's own failure decks it fails by construction: not a pair
                 and not (where == "failure_decks" and k.endswith(f" - {out['controller']}"))]
        out[pairs_key] = {}
        for k in pairs:
            a, b = k.split(" - ")
            means = [blk[pairs_key][k]["mean"] for blk in blocks]
            pooled = paired_difference(np.concatenate(tours(a, "progress")),
                                       np.concatenate(tours(b, "progress")))
            out[pairs_key][k] = {**over_seeds(means), **metrics.verdict(
                [[np.nan if m is None else m] for m in means]), "pooled_over_layouts": pooled}
    return out


def finished_run(path, cfg: Config, *, seed: int, space: str = "scene",
                 augment: str | None = None) -> dict | None:
    """The ``results.json`` at ``path`` when a finished run of these settings wrote it (the same
    config, seed, space and augmentation; any machine), else None. Without ``augment`` the
    augmentation's settings, which such a run does not use, are not compared."""
    r = finished_results(path, seed=seed)
    same = (r is not None and same_config(r.get("config"), cfg,
                                          ignore=() if augment else ("augment",))
            and r.get("space") == space
            and (r.get("augment") or {}).get("controller") == augment)
    return r if same else None


def run_seeds(cfg: Config, out_dir, seeds, *, log=print, **kw) -> dict:
    """``run`` once per seed into ``out_dir/seed_<s>``, then ``out_dir/seeds.json`` (the
    ``summarise_seeds`` of them) and ``seeds.png``. A seed whose folder already holds a
    finished run of the same settings (``finished_run``: e.g. an interrupted sweep, or seeds
    run one a machine and gathered here) is read back, not run again, unless ``fresh``."""
    out = Path(out_dir)
    runs = []
    for s_ in seeds:
        done = None if kw.get("fresh") else finished_run(
            out / f"seed_{s_}" / "results.json", cfg, seed=s_, space=kw.get("space", "scene"),
            augment=kw.get("augment"))
        if done is not None:
            prov = done.get("provenance") or {}
            log(f"[robustness] seed {s_} ({len(runs) + 1} of {len(seeds)}): finished earlier "
                f"({done['device']}, commit {str(prov.get('commit'))[:7]}"
                f"{'' if prov.get('clean') else ', not clean'}), read back")
            runs.append(done)
            continue
        log(f"[robustness] seed {s_} ({len(runs) + 1} of {len(seeds)})")
        runs.append(run(cfg, out / f"seed_{s_}", seed=s_, log=log, **kw))
    summary = summarise_seeds(runs)
    summary["preset"] = kw.get("preset")
    keys = ("noise_eta_star_mean", "cf_loss", "cf_loss_g", "cf_loss_p",
            *(f"pooled_verified_{m}" for m in summary.get("scene", {})))
    plots.seed_summary(summary, out / "seeds.png", keys=keys,
                       title=f"over seeds {', '.join(map(str, summary['seeds']))} (mean ± std)")
    write_json(out / "seeds.json", summary)
    return summary


# ----------------------------------------------------------------------------- the headline
FINDING_WORDS = {
    "noise_similar": "noise sensitivity similar (η* within 25 %)",
    "cf_loss_a_lt_b_lt_c": "counterfactual loss a < b < c",
    "l_g_a_lt_b_lt_c": "L_g a < b < c",
    "b_worse_l_g_than_a": "b's L_g worse than a's",
    "b_similar_l_p_to_a": "b's L_p within 20 % of a's",
    "b_worse_on_barriers": "b worse than a on the barrier scenarios",
    "c_removes_obstacles": "c's counterfactuals remove obstacles (more than add, more than a)",
    "obstacle_rate_a_gt_b_gt_c": "ours: verified with obstacle edits only a > b > c (the "
                                 "simulator's order)",
}


def _interval(d: dict, fmt: str = ".2f") -> str:
    if d.get("mean") is None:
        return "–"
    ci = d.get("ci")
    return (f"{d['mean']:{fmt}} [{ci[0]:{fmt}}, {ci[1]:{fmt}}]" if ci else f"{d['mean']:{fmt}}")


def _spread(d: dict, fmt: str) -> str:
    return "–" if d.get("mean") is None else (
        f"{d['mean']:{fmt}} ± {d['std']:{fmt}}" if d.get("std") is not None else
        f"{d['mean']:{fmt}}")


def headline_table(summaries: dict[str, tuple[str, dict]]) -> str:
    """The README's headline, Markdown, from ``summarise_seeds`` summaries: ``summaries``
    maps a label (e.g. "CPU default") to (the seeds.json path it was read from, the summary).
    Per label and controller: the pooled verified rate of each scene mode (mean and its 95 %
    t-interval over the seeds), the counterfactual loss and η* (mean ± std over the seeds);
    then each of the paper's findings with its verdict over the seeds per label."""
    modes = {"pose": "verified, pose on", "environment": "verified, obstacle edits only"}
    lines = ["| preset | controller (trained on) | " + " | ".join(modes.values())
             + " | cf loss L_cgen | noise η* |", "|---|---|---|---|---|---|"]
    notes = []
    for label, (path, s) in summaries.items():
        notes.append(f"- {label}: `{path}` ({runs_line(s)})")
        for n, trained in husky.CONTROLLERS.items():
            c = s["controllers"][n]
            rates = [_interval(s.get("scene", {}).get(m, {}).get(n, {}).get(
                "pooled_verified_rate", {})) for m in modes]
            lines.append(f"| {label} | {n} ({trained}) | " + " | ".join(rates)
                         + f" | {_spread(c['cf_loss'], '.4f')} | "
                           f"{_spread(c['noise_eta_star_mean'], '.3f')} |")
    lines += ["", "| the paper's finding | " + " | ".join(summaries) + " |",
              "|---|" + "---|" * len(summaries)]
    for f, words in FINDING_WORDS.items():
        cells = []
        for _, s in summaries.values():
            r = s["findings"].get(f)
            cells.append("–" if r is None else
                         f"{r['verdict']} (holds in {r['holds_in']} of {r['of']})")
        lines.append(f"| {words} | " + " | ".join(cells) + " |")
    return "\n".join(lines + [""] + notes) + "\n"
