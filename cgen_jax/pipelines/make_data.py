"""The simulated datasets: Husky demonstrations of the three regimes and arm scenes, generated
in MJX, with their galleries.

``run(cfg, out_dir, *, seed)`` writes ``husky_<regime>.npz`` for the three regimes,
``arm.npz``, ``summary.json`` and the galleries ``gallery_husky.png``, ``gallery_arm.png``.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from cgen_jax import plots
from cgen_jax.io import write_json
from cgen_jax.pipelines.common import Stages, device_kind, pick, provenance
from cgen_jax.scenes import datasets as ds
from cgen_jax.scenes import render as rd
from cgen_jax.scenes.arm import sim as am
from cgen_jax.scenes.husky import demos as dm
from cgen_jax.scenes.husky import sim as hk


@dataclasses.dataclass(frozen=True)
class Config:
    """What `run` generates."""

    husky_demos: int = 24  # per regime
    husky_batch: int = 24
    record_every: int = 2  # control steps between recorded samples (0.4 s at 5 Hz)
    arm_scenes: int = 2048
    arm_batch: int = 256
    demo: dm.DemoConfig = dm.DemoConfig()
    gallery_frames: int = 4

    def __post_init__(self):
        for f in ("husky_demos", "husky_batch", "record_every", "arm_scenes", "arm_batch"):
            if getattr(self, f) < 1:
                raise ValueError(f"{f} must be a positive integer, got {getattr(self, f)}")


PRESETS = {
    "quick": Config(husky_demos=96, husky_batch=32, arm_scenes=24576, arm_batch=512),
    "paper": Config(husky_demos=256, husky_batch=64, record_every=2, arm_scenes=40000,
                    arm_batch=1000),
    "tiny": Config(husky_demos=2, husky_batch=2, record_every=10, arm_scenes=16, arm_batch=16,
                   gallery_frames=2),
}


def get_config(preset: str, **overrides) -> Config:
    return pick(PRESETS, preset, **overrides)


def files() -> list[str]:
    """The dataset files `run` writes (what a consumer checks for)."""
    return ["arm.npz"] + [ds.regime_filename(r) for r in hk.REGIMES]


def run(cfg: Config, out_dir, *, seed: int = 0, preset: str | None = None,
        progress: bool = True, log=print) -> dict:
    """Generate every dataset into ``out_dir``; returns the summary (also ``summary.json``,
    written last)."""
    out = Path(out_dir)
    husky_scene, arm_scene = hk.HuskyScene(), am.ArmScene()
    k_husky, k_arm = jax.random.split(jax.random.key(seed))
    stages = Stages("make_data", log)
    summary = {"preset": preset, "seed": seed, "device": device_kind(),
               "provenance": provenance(), "husky": {},
               "config": dataclasses.asdict(cfg)}
    rows = []
    for regime, k in zip(hk.REGIMES, jax.random.split(k_husky, len(hk.REGIMES))):
        with stages(f"husky_{regime}", f"{cfg.husky_demos} Husky demos [{regime}]"):
            arrays, meta = ds.husky_demos(husky_scene, k, regime, cfg.husky_demos,
                                          demo_cfg=cfg.demo, batch_size=cfg.husky_batch,
                                          record_every=cfg.record_every, progress=progress)
        meta.update(time_s=stages.timings_s[f"husky_{regime}_s"], seed=seed)
        ds.save_dataset(out / ds.regime_filename(regime), arrays, meta)
        summary["husky"][regime] = {k: meta[k] for k in (
            "demo_completion_rate", "demo_collisions", "demos_with_collision", "n_demos",
            "n_samples", "mean_tour_s", "max_path_error_m", "time_s")}
        if arrays["demo"].size:
            rows.append(_husky_row(husky_scene, arrays, regime, cfg.gallery_frames))
    with stages("arm", f"{cfg.arm_scenes} arm scenes, each followed in MJX"):
        arrays, meta = ds.arm_scenes(arm_scene, k_arm, cfg.arm_scenes, batch_size=cfg.arm_batch,
                                     progress=progress)
    meta.update(time_s=stages.timings_s["arm_s"], seed=seed)
    ds.save_dataset(out / "arm.npz", arrays, meta)
    summary["arm"] = {k: meta[k] for k in ("n", "delta_m", "reachable_fraction", "sim_agreement",
                                           "sim_outcome_max_abs_error_m", "time_s")}
    if rows:
        plots.husky_gallery(rows, out / "gallery_husky.png",
                            title="Husky demonstrations: deck with the driven tour; egocentric "
                                  "frames with the next five positions (+1..+5 s)")
    _arm_figure(arm_scene, arrays, out / "gallery_arm.png")
    summary["timings_s"] = stages.timings_s
    write_json(out / "summary.json", summary)
    return summary


def _husky_row(scene: hk.HuskyScene, arrays: dict, regime: str, n_frames: int) -> dict:
    """The gallery row of a regime: its first kept demo."""
    d = int(arrays["demo"][0])
    layout = ds.stored_layouts(hk.Layout, arrays, d)
    mine = arrays["demo"] == d
    pose, frames, labels = arrays["pose"][mine], arrays["images"][mine], arrays["waypoints"][mine]
    ov = np.asarray(scene.render_overview(layout, jnp.asarray(pose[len(pose) // 3]), 288))
    sel = np.linspace(0, len(pose) - 1, n_frames + 2).astype(int)[1:-1]
    dots = np.stack([hk.robot_to_pixel(scene.cfg, labels[i].reshape(-1, 2), frames.shape[1])
                     for i in sel])
    return {"name": regime, "overview": ov, "extent": scene.overview_extent(),
            "trajectory": pose[:, :2], "frames": frames[sel], "dots": dots}


def _arm_figure(scene: am.ArmScene, arrays: dict, path, n_each: int = 6):
    """Reachable and unreachable scenes with their hop chains and simulated end-effector paths."""
    cam = scene.camera()
    size = arrays["images"].shape[1]
    pick_ = np.array([i for want in (True, False)
                      for i in np.nonzero(arrays["reached_target"] == want)[0][:n_each]])
    layouts = jax.tree.map(jnp.asarray, ds.stored_layouts(am.Layout, arrays, pick_))
    ee = am.batch_follow(scene, jax.random.split(jax.random.key(0), len(pick_)), layouts,
                         jnp.asarray(arrays["waypoints"][pick_]))["ee"]
    chains, traces, caps = [], [], []
    for j, i in enumerate(pick_):
        k = int(arrays["n_hops"][i]) + 1
        chains.append(np.asarray(rd.world_to_pixel(cam, arrays["waypoints"][i][:k], size, size)))
        traces.append(np.asarray(rd.world_to_pixel(cam, ee[j, :, :2], size, size)))
        caps.append("target reached" if arrays["reached_target"][i]
                    else f"outcome {arrays['outcome'][i]:.2f} m")
    plots.arm_gallery(arrays["images"][pick_], chains, traces, caps, path, n_cols=n_each,
                      title=f"Arm scenes (δ = {scene.cfg.delta_m} m): hop chain (white), "
                            "simulated end effector (cyan); top row reachable")
