"""The controllers experiment: the arm's classical controller and its CNN surrogate, the Husky
MPC predictors a / b / c learned from demonstrations, and their closed-loop tours in MJX.

``run(cfg, out_dir, *, seed, data_dir)`` reads the datasets of ``pipelines.make_data``
(generating them first when absent) and writes ``results.json``, figures and orbax checkpoints.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from cgen_jax import checkpoint, nets, plots
from cgen_jax.control import predictors as pr
from cgen_jax.io import write_json
from cgen_jax.pipelines import make_data
from cgen_jax.pipelines.common import Stages, device_kind, pick, provenance, resumable
from cgen_jax.scenes import datasets as ds
from cgen_jax.scenes.arm import controller as classical
from cgen_jax.scenes.arm import sim as am
from cgen_jax.scenes.husky import goals
from cgen_jax.scenes.husky import controller as mpc
from cgen_jax.scenes.husky import sim as hk

# Controller name -> the regime of the demonstrations it learns from (the paper's a, b, c).
CONTROLLERS = {"a": "cones+barriers", "b": "cones", "c": "none"}


@dataclasses.dataclass(frozen=True)
class Config:
    """The controllers experiment."""

    data_preset: str  # the make_data preset generated when the data folder lacks files
    surrogate: pr.PredictorConfig
    mpc: pr.PredictorConfig
    val_fraction: float = 0.2  # held out: arm scenes, and whole Husky demos
    # Surrogate output below this counts as "target reached"; None: delta / 2 (a failure's
    # outcome is the length of a hop that was refused, so it is never below delta).
    success_threshold_m: float | None = None
    recovery_views: int = 1  # perturbed-pose copies of each MPC training sample
    recovery_lateral_m: float = 0.4
    recovery_yaw_rad: float = 0.25
    closed_loop_layouts: int = 16  # per regime, the same layouts for every controller
    mpc_loop: mpc.MPCConfig = mpc.MPCConfig()
    n_figure: int = 6

    def __post_init__(self):
        if not 0 < self.val_fraction < 1:
            raise ValueError(f"val_fraction must be in (0, 1), got {self.val_fraction}")
        if self.closed_loop_layouts < 1:
            raise ValueError("closed_loop_layouts must be positive")


def _surrogate(arch, epochs, **kw):
    return pr.PredictorConfig(arch, out_dim=1, hidden=(128,), epochs=epochs, shift_px=2,
                              target_scale=0.3, **kw)


def _mpc(width, epochs, **kw):
    return pr.PredictorConfig(nets.rgb64_arch(width, 64), out_dim=10, hidden=(256,),
                              epochs=epochs, target_scale=3.0, **kw)


PRESETS = {
    # The surrogate's accuracy is bought with scenes and optimisation steps, not width
    # (benchmarks/surrogate_sweep.py; table in benchmarks/RESULTS.md).
    "quick": Config("quick", _surrogate(nets.rgb64_arch(16), 30, lr_schedule="cosine"),
                    _mpc(16, 12)),
    "paper": Config("paper", _surrogate(nets.rgb64_fine_arch(32), 30, lr_schedule="cosine"),
                    _mpc(32, 12, batch_size=256), closed_loop_layouts=64),
    "tiny": Config("tiny", _surrogate(nets.rgb64_arch(4), 1), _mpc(4, 1),
                   closed_loop_layouts=2, n_figure=2,
                   mpc_loop=mpc.MPCConfig(horizon_s=4.0)),
}


def get_config(preset: str, **overrides) -> Config:
    return pick(PRESETS, preset, **overrides)


def _split(key, n: int, val_fraction: float) -> tuple[np.ndarray, np.ndarray]:
    perm = np.asarray(jax.random.permutation(key, n))
    n_val = max(1, int(round(n * val_fraction)))
    return np.sort(perm[n_val:]), np.sort(perm[:n_val])


def ensure_data(cfg: Config, data_dir: Path, seed: int, progress: bool) -> None:
    """Generate the datasets into ``data_dir`` when any file is missing."""
    if all((data_dir / f).is_file() for f in make_data.files()):
        return
    print(f"[controllers] generating the {cfg.data_preset} datasets into {data_dir}")
    make_data.run(make_data.get_config(cfg.data_preset), data_dir, seed=seed,
                  preset=cfg.data_preset, progress=progress)


# ----------------------------------------------------------------------------- arm
def arm_part(cfg: Config, key, data_dir: Path, out: Path, progress: bool) -> dict:
    arrays, meta = ds.load_dataset(data_dir / "arm.npz")
    images, truth = arrays["images"], arrays["outcome"]
    t0 = time.perf_counter()
    cls = classical.batch_classical(images, meta["delta_m"], meta["table_m"] / 2)
    t_cls = time.perf_counter() - t0
    seen = np.isfinite(cls["outcome"])
    verdict = (cls["outcome"] == 0) == arrays["reached_target"]
    same = verdict & (cls["n_hops"] == arrays["n_hops"]) & (
        np.abs(np.nan_to_num(cls["outcome"], nan=9.0) - truth) < 0.01)
    res = {"n_scenes": int(len(images)), "delta_m": meta["delta_m"],
           "classical_vs_ground_truth_agreement": float(same.mean()),
           "classical_vs_ground_truth_verdict_agreement": float(verdict.mean()),
           "classical_objects_found_exactly": float(
               (cls["n_objects"] == arrays["layout_cube_mask"].sum(1)).mean()),
           "classical_no_start_or_target": int((~seen).sum()),
           "classical_ms_per_image": 1e3 * t_cls / len(images)}
    # Surrogate: trained on (image, classical output) pairs; NaN verdicts are left out.
    k_split, k_train = jax.random.split(key)
    tr, va = _split(k_split, len(images), cfg.val_fraction)
    tr, va = tr[seen[tr]], va[seen[va]]
    y = cls["outcome"].astype(np.float32)[:, None]
    state, hist = pr.train_predictor(cfg.surrogate, k_train, images[tr], y[tr],
                                     x_val=images[va], y_val=y[va], desc="arm surrogate",
                                     progress=progress)
    pred = pr.make_predict_fn(cfg.surrogate)(state.params, images[va])[:, 0]
    thr = cfg.success_threshold_m if cfg.success_threshold_m is not None else meta["delta_m"] / 2
    says_reached = pred < thr
    ok = says_reached == (y[va, 0] == 0)
    res.update({
        "surrogate_val_mae_m": float(np.abs(pred - y[va, 0]).mean()),
        "surrogate_val_mae_vs_ground_truth_m": float(np.abs(pred - truth[va]).mean()),
        "surrogate_success_accuracy": float(ok.mean()),
        "surrogate_success_accuracy_vs_ground_truth": float(
            (says_reached == arrays["reached_target"][va]).mean()),
        "surrogate_success_threshold_m": thr, "n_train": int(len(tr)), "n_val": int(len(va)),
        "accuracy_by_margin": _by_margin(ds.stored_layouts(am.Layout, arrays, va),
                                         meta["delta_m"], ok, verdict[va]),
        "surrogate_history": hist})
    checkpoint.save(out / "checkpoints" / "arm_surrogate", state.params)
    plots.scatter_predictions(y[va, 0], pred, out / "surrogate_scatter.png",
                              xlabel="classical controller output (m)",
                              ylabel="surrogate prediction (m)", threshold=thr,
                              title=f"arm surrogate on {len(va)} held-out scenes: "
                                    f"{100 * ok.mean():.1f} % verdicts right")
    return res


MARGIN_BINS_M = (0.0, 0.005, 0.01, 0.02, np.inf)


def _by_margin(layouts: am.Layout, delta_m: float, surrogate_ok, classical_ok) -> list[dict]:
    """Held-out verdict accuracy binned by the scene's decision margin (the smallest
    ``|hop - delta|`` the rule decided; one pixel is about 1.4 cm): near-delta scenes are the
    ones an image-based controller can get wrong. The surrogate is scored against the classical
    verdict it learns from, the classical controller against the hop rule."""
    margin = np.asarray(am.batch_hop_chain(layouts, delta_m)["margin"])
    rows = []
    for lo, hi in zip(MARGIN_BINS_M[:-1], MARGIN_BINS_M[1:]):
        sel = (margin >= lo) & (margin < hi)
        rows.append({"margin_from_m": lo, "margin_to_m": None if np.isinf(hi) else hi,
                     "fraction": float(sel.mean()), "n": int(sel.sum()),
                     "surrogate_accuracy": float(surrogate_ok[sel].mean()) if sel.any() else None,
                     "classical_accuracy": float(classical_ok[sel].mean()) if sel.any() else None})
    return rows


# ----------------------------------------------------------------------------- Husky
def _husky_data(data_dir: Path):
    data = {}
    for regime in hk.REGIMES:
        arrays, meta = ds.load_dataset(data_dir / ds.regime_filename(regime))
        if arrays["images"].shape[0] == 0:
            raise ValueError(f"{regime}: the dataset holds no samples (no demo completed); "
                             "regenerate it with experiments/make_data.py")
        data[regime] = arrays
    return data


def _samples(arrays: dict, mask: np.ndarray) -> dict:
    """The samples selected by ``mask`` (per-demo arrays such as the layouts kept whole)."""
    per_sample = ("images", "waypoints", "pose", "demo", "t")
    return {k: (v[mask] if k in per_sample else v) for k, v in arrays.items()}


def husky_part(cfg: Config, key, data_dir: Path, out: Path, progress: bool) -> dict:
    data = _husky_data(data_dir)
    splits = {}
    k_split, key = jax.random.split(key)  # the demo splits get their own keys
    for regime, k in zip(hk.REGIMES, jax.random.split(k_split, len(hk.REGIMES))):
        demos = np.unique(data[regime]["demo"])
        tr_d, va_d = _split(k, len(demos), cfg.val_fraction)
        d = data[regime]["demo"]
        splits[regime] = (np.isin(d, demos[tr_d]), np.isin(d, demos[va_d]))
    speed = goals.demonstrated_speed(np.concatenate([a["waypoints"] for a in data.values()]))
    res = {"demonstrated_speed_mps": speed, "controllers": {}}
    params = {}
    scene = hk.HuskyScene()
    predict = pr.make_predict_fn(cfg.mpc)
    for name, regime in CONTROLLERS.items():
        key, k, k_views = jax.random.split(key, 3)
        tr, va = splits[regime]
        x, y = data[regime]["images"], data[regime]["waypoints"]
        x_tr, y_tr = [x[tr]], [y[tr]]
        train_arrays = _samples(data[regime], tr)
        for kv in jax.random.split(k_views, cfg.recovery_views):
            xv, yv = ds.husky_perturbed_views(scene, kv, train_arrays,
                                              lateral_m=cfg.recovery_lateral_m,
                                              yaw_rad=cfg.recovery_yaw_rad)
            x_tr.append(xv)
            y_tr.append(yv)
        x_tr, y_tr = np.concatenate(x_tr), np.concatenate(y_tr)
        state, hist = pr.train_predictor(cfg.mpc, k, x_tr, y_tr, x_val=x[va], y_val=y[va],
                                         desc=f"MPC predictor {name} [{regime}]",
                                         progress=progress)
        params[name] = state.params
        checkpoint.save(out / "checkpoints" / f"mpc_{name}", state.params)
        errors = {}
        for r in hk.REGIMES:
            va_r = splits[r][1]
            p = predict(state.params, data[r]["images"][va_r]).reshape(-1, 5, 2)
            t = data[r]["waypoints"][va_r].reshape(-1, 5, 2)
            dist = np.linalg.norm(p - t, axis=-1)
            errors[r] = {"mae_m": float(np.abs(p - t).mean()),
                         "mean_point_error_m": float(dist.mean()),
                         "error_at_5s_m": float(dist[:, -1].mean()), "n": int(va_r.sum())}
        res["controllers"][name] = {"trained_on": regime, "n_train": int(tr.sum()),
                                    "n_train_with_recovery_views": int(len(x_tr)),
                                    "history": hist, "held_out_error": errors}
    _waypoint_figure(cfg, scene.cfg, predict, data, splits, params, out / "waypoints.png")
    res["closed_loop"], tours = closed_loop(cfg, scene, key, params)
    _tour_figure(scene, tours, out / "closed_loop.png")
    return res


def closed_loop(cfg: Config, scene: hk.HuskyScene, key, params: dict) -> tuple[dict, dict]:
    """Every controller on the same fresh layouts of every regime. Returns the summaries and,
    per controller, its first cones+barriers tour (layout, poses, completed) for the figure."""
    predict = pr.apply_fn(cfg.mpc)  # hashable: every call below shares one compiled loop
    results, tours = {}, {}
    for regime, k in zip(hk.REGIMES, jax.random.split(key, len(hk.REGIMES))):
        k_lay, k_run = jax.random.split(k)
        layouts = hk.sample_layouts(scene, jax.random.split(k_lay, cfg.closed_loop_layouts),
                                    regime)
        keys = jax.random.split(k_run, cfg.closed_loop_layouts)
        results[regime] = {}
        for name in CONTROLLERS:
            t0 = time.perf_counter()
            out = mpc.batch_rollout(scene, predict, cfg.mpc_loop, params[name], keys, layouts)
            results[regime][name] = mpc.summarize(out) | {
                "n_layouts": cfg.closed_loop_layouts, "time_s": time.perf_counter() - t0}
            print(f"[controllers] closed loop {name} on {regime}: "
                  f"{results[regime][name]['completion_rate']:.2f} completed, "
                  f"{results[regime][name]['tours_with_collision']:.2f} with collisions")
            if regime == "cones+barriers":
                tours[name] = (jax.tree.map(lambda a: np.asarray(a[0]), layouts),
                               np.asarray(out["pose"][0]), bool(out["completed"][0]))
    return results, tours


def _waypoint_figure(cfg: Config, scfg: hk.HuskyConfig, predict, data, splits, params, path):
    """Held-out cones+barriers images with demonstrated (yellow) and predicted (one colour per
    controller) next positions."""
    regime = "cones+barriers"
    va = np.nonzero(splits[regime][1])[0]
    pick = va[np.linspace(0, len(va) - 1, cfg.n_figure).astype(int)]
    images = data[regime]["images"][pick]
    size = images.shape[1]
    series = {"demonstrated": hk.robot_to_pixel(scfg, data[regime]["waypoints"][pick].reshape(
        -1, 5, 2), size)}
    for name in CONTROLLERS:
        p = predict(params[name], images).reshape(-1, 5, 2)
        series[f"controller {name}"] = hk.robot_to_pixel(scfg, p, size)
    plots.waypoint_grid(images, series, path,
                        title="held-out cones+barriers frames: next five positions")


def _tour_figure(scene: hk.HuskyScene, tours: dict, path):
    rows = []
    for name, (layout, pose, done) in tours.items():
        ov = np.asarray(scene.render_overview(layout, jnp.asarray(pose[-1]), 288))
        rows.append({"name": f"controller {name}: {'completed' if done else 'not completed'}",
                     "overview": ov, "extent": scene.overview_extent(),
                     "trajectory": pose[:, :2]})
    plots.tours(rows, path, title="closed-loop MPC tours on one cones+barriers layout")


# ----------------------------------------------------------------------------- the run
def run(cfg: Config, out_dir, *, seed: int = 0, data_dir=None, progress: bool = True,
        log=print) -> dict:
    """`_run` with every training checkpointed each epoch under ``out_dir/resume`` (removed
    when the run completes): a run killed at any point resumes there when started again."""
    with resumable(Path(out_dir) / "resume", {"cfg": cfg, "seed": seed,
                                              "data_dir": str(data_dir)}):
        return _run(cfg, out_dir, seed=seed, data_dir=data_dir, progress=progress, log=log)


def _run(cfg: Config, out_dir, *, seed: int = 0, data_dir=None, progress: bool = True,
         log=print) -> dict:
    """The whole experiment; writes ``out_dir/results.json`` (last) and returns it.

    Args:
      data_dir: the folder of ``make_data``'s datasets (default ``runs/data_<data_preset>``),
        generated there first when a file is missing.
    """
    out = Path(out_dir)
    data_dir = Path(data_dir or f"runs/data_{cfg.data_preset}")
    ensure_data(cfg, data_dir, seed, progress)
    k_arm, k_husky = jax.random.split(jax.random.key(seed))
    stages = Stages("controllers", log)
    results = {"seed": seed, "data_dir": str(data_dir), "device": device_kind(),
               "provenance": provenance()}
    with stages("arm", "arm: classical controller and CNN surrogate"):
        results["arm"] = arm_part(cfg, k_arm, data_dir, out, progress)
    with stages("husky", "Husky: MPC predictors a / b / c and their closed loop"):
        results["husky"] = husky_part(cfg, k_husky, data_dir, out, progress)
    results["timings_s"] = stages.timings_s
    results["config"] = dataclasses.asdict(cfg)
    write_json(out / "results.json", results)
    return results
