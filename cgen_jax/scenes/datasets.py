"""Datasets generated in MJX: Husky demonstrations per regime and arm scenes, saved as .npz.

Images are stored, loaded and kept on the host as uint8 (0..255, NHWC): four times less memory
and transfer than float32. Steps and predict functions convert them on the device
(``cgen_jax.data.common.as_float``); everything else in the package sees float32 in [0, 1].
Each file carries its metadata (regime, seed, image size, the hop threshold, ...) as a JSON
string under the key ``meta``.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import zipfile
import zlib
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from cgen_jax.data.common import to_uint8
from cgen_jax.io import DataError, write_npz
from cgen_jax.scenes.arm import sim as am
from cgen_jax.scenes.husky import demos as dm
from cgen_jax.scenes.husky import sim as hk


# ----------------------------------------------------------------------------- Husky demos
@functools.lru_cache(maxsize=8)
def _demo_batch(scene: hk.HuskyScene, cfg: dm.DemoConfig, record_every: int):
    """A jitted function: (keys [B], layouts [B]) -> rollouts, images, labels at sample times."""
    steps = dm.n_steps(scene.cfg, cfg)
    ts = jnp.arange(0, steps, record_every)
    per_s = dm.steps_per_second(scene.cfg)

    def one(key, layout):
        r = dm.rollout(scene, cfg, key, layout)
        poses = r.pose[ts]
        images = jax.vmap(lambda p: to_uint8(scene.render_pose(layout, p)))(poses)
        labels = jax.vmap(lambda t: dm.future_positions(r.pose, t, per_s))(ts)
        return r, images, labels, poses

    return jax.jit(jax.vmap(one)), np.asarray(ts)


def husky_demos(scene: hk.HuskyScene, key: jax.Array, regime: str, n_demos: int, *,
                demo_cfg: dm.DemoConfig = dm.DemoConfig(), batch_size: int = 32,
                record_every: int = 2, progress: bool = True) -> tuple[dict, dict]:
    """Demonstrations of the tour on ``n_demos`` random layouts of ``regime``.

    Only demos that complete the tour without any collision give samples (the others are
    counted in the metadata). Samples are taken every ``record_every`` control steps up to the
    step at which the tour is done.

    Returns:
      (arrays, meta). arrays: ``images`` [N, H, W, 3] uint8; ``waypoints`` [N, 10] float32 (next
      five positions at +1..+5 s, robot frame, metres); ``pose`` [N, 3]; ``demo`` [N] int32,
      ``t`` [N] int32 control step; per demo: ``demo_completed``, ``demo_collisions``,
      ``demo_done_s``, ``demo_path_error_m``, and the layouts as ``layout_*``.
    """
    if n_demos < 1 or batch_size < 1 or record_every < 1:
        raise ValueError("n_demos, batch_size and record_every must be positive")
    if regime not in hk.REGIMES:
        raise ValueError(f"unknown regime {regime!r}; choose one of {', '.join(hk.REGIMES)}")

    def batches():
        nonlocal key
        for b in range(-(-n_demos // batch_size)):
            key, k_layout, k_demo = jax.random.split(key, 3)
            layout = hk.sample_layouts(scene, jax.random.split(k_layout, batch_size), regime)
            yield k_demo, layout, min(batch_size, n_demos - b * batch_size)

    return _record(scene, batches(), n_demos, batch_size, regime, demo_cfg, record_every,
                   progress)


def husky_demos_on(scene: hk.HuskyScene, key: jax.Array, layouts: hk.Layout, *,
                   regime: str = "given", demo_cfg: dm.DemoConfig = dm.DemoConfig(),
                   batch_size: int = 32, record_every: int = 2, progress: bool = True
                   ) -> tuple[dict, dict]:
    """`husky_demos` on given layouts (a ``husky.Layout`` batch [N, ...]): the demonstrator
    labels scenes that no regime sampled, such as counterfactual decks rebuilt in MJX.
    ``regime`` only names them in the metadata."""
    n = len(np.asarray(layouts.cone_mask))
    if n < 1 or batch_size < 1 or record_every < 1:
        raise ValueError("need at least one layout; batch_size and record_every must be positive")
    layouts = jax.tree.map(np.asarray, layouts)

    def batches():
        for b, k in zip(range(0, n, batch_size),
                        jax.random.split(key, -(-n // batch_size))):
            idx = np.minimum(np.arange(b, b + batch_size), n - 1)  # one static batch shape
            yield k, jax.tree.map(lambda a: jnp.asarray(a[idx]), layouts), min(batch_size, n - b)

    return _record(scene, batches(), n, batch_size, regime, demo_cfg, record_every, progress)


def _record(scene: hk.HuskyScene, batches, n_demos: int, batch_size: int, regime: str,
            demo_cfg: dm.DemoConfig, record_every: int, progress: bool) -> tuple[dict, dict]:
    """Run the demonstrator on each (key, layouts [batch_size], n valid) batch and keep the
    samples of the tours completed without a collision (`husky_demos`'s arrays and meta)."""
    fn, ts = _demo_batch(scene, demo_cfg, record_every)
    out = {k: [] for k in ("images", "waypoints", "pose", "demo", "t")}
    per_demo = {k: [] for k in ("demo_completed", "demo_collisions", "demo_done_s",
                                "demo_path_error_m")}
    layouts = []
    n_batches = -(-n_demos // batch_size)
    for b, (k_demo, layout, n_valid) in enumerate(
            tqdm(batches, total=n_batches, desc=f"husky demos [{regime}]",
                 disable=not progress)):
        r, images, labels, poses = fn(jax.random.split(k_demo, batch_size), layout)
        r, images, labels, poses = jax.device_get((r, images, labels, poses))
        # Distance of the driven positions to the planned path: how closely the operator drove.
        err = np.linalg.norm(r.pose[:, :, None, :2] - r.path[:, None], axis=-1).min(-1).max(-1)
        for i in range(n_valid):
            idx = b * batch_size + i
            good = bool(r.completed[i]) and int(r.collisions[i]) == 0
            keep = np.nonzero(ts <= r.done_t[i])[0] if good else np.zeros((0,), int)
            out["images"].append(images[i, keep])
            out["waypoints"].append(labels[i, keep])
            out["pose"].append(poses[i, keep])
            out["demo"].append(np.full((keep.size,), idx, np.int32))
            out["t"].append(ts[keep].astype(np.int32))
            per_demo["demo_completed"].append(bool(r.completed[i]))
            per_demo["demo_collisions"].append(int(r.collisions[i]))
            per_demo["demo_done_s"].append(float(r.done_t[i]) * scene.cfg.control_dt_s
                                           if r.completed[i] else float("nan"))
            per_demo["demo_path_error_m"].append(float(err[i]))
            layouts.append(jax.tree.map(lambda a, i=i: np.asarray(a[i]), layout))
    arrays = {k: np.concatenate(v, 0) for k, v in out.items()}
    arrays.update({k: np.asarray(v) for k, v in per_demo.items()})
    arrays.update(layout_arrays(jax.tree.map(lambda *a: np.stack(a), *layouts)))
    completed = arrays["demo_completed"]
    meta = {
        "kind": "husky_demos", "regime": regime, "n_demos": n_demos,
        "n_samples": int(arrays["images"].shape[0]),
        "image_size": scene.cfg.image_size, "view_m": scene.cfg.view_m,
        "control_dt_s": scene.cfg.control_dt_s, "record_every": record_every,
        "labels": "waypoints[i] = (x1, y1, ..., x5, y5): positions at +1..+5 s in the robot "
                  "frame at sample i (x forward, y left), metres",
        "demo_completion_rate": float(completed.mean()),
        "demo_collisions": int(arrays["demo_collisions"].sum()),
        "demos_with_collision": int((arrays["demo_collisions"] > 0).sum()),
        "mean_tour_s": float(np.nanmean(arrays["demo_done_s"])) if completed.any() else None,
        "max_path_error_m": float(arrays["demo_path_error_m"].max()),
        "scene": dataclasses.asdict(scene.cfg), "demo": dataclasses.asdict(demo_cfg),
    }
    return arrays, meta


def concat_demos(parts: list[dict]) -> dict:
    """Demonstration datasets joined into one: per-sample arrays concatenated, per-demo arrays
    and layouts appended, ``demo`` indices renumbered to point at the joined layouts."""
    out, offset = {k: [] for k in parts[0]}, 0
    for p in parts:
        if set(p) != set(out):
            raise ValueError(f"datasets differ in their arrays: {sorted(set(p) ^ set(out))}")
        for k, v in p.items():
            out[k].append(v + offset if k == "demo" else v)
        offset += len(p["demo_completed"])
    return {k: np.concatenate(v, 0) for k, v in out.items()}


# ----------------------------------------------------------------------------- arm scenes
@functools.lru_cache(maxsize=8)
def _arm_batch(scene: am.ArmScene, balanced: bool, simulate: bool):
    """A jitted function (keys [B], want [B]) -> (per-scene arrays, layouts); one per scene."""
    cfg = scene.cfg

    def one(key, want):
        k_layout, k_sim = jax.random.split(key)
        layout = am.sample_layout(k_layout, cfg, want if balanced else None)
        chain = am.hop_chain(layout, cfg.delta_m)
        res = {"images": to_uint8(scene.render(layout)), "outcome": chain["outcome"],
               "reached_target": chain["reached_target"], "n_hops": chain["n_hops"],
               "waypoints": chain["waypoints"]}
        if simulate:
            final = scene.follow(k_sim, layout, chain["waypoints"])["final_xy"]
            sim = am.simulated_outcome(layout, final, cfg.reach_tol_m)
            res.update(sim_outcome=sim["outcome"], sim_reached_target=sim["reached_target"],
                       sim_final_xy=final)
        return res, layout

    return jax.jit(jax.vmap(one))


def arm_scenes(scene: am.ArmScene, key: jax.Array, n: int, *, balanced: bool = True,
               batch_size: int = 256, simulate: bool = True, progress: bool = True
               ) -> tuple[dict, dict]:
    """``n`` arm scenes with their hop-rule outcome; with ``simulate`` the chain is also driven
    in MJX and the outcome measured on the simulated end effector.

    Returns:
      (arrays, meta). arrays: ``images`` [N, H, W, 3] uint8; ``outcome`` [N] float32 metres (0:
      target reached); ``reached_target`` [N] bool; ``n_hops`` [N]; ``waypoints`` [N, K+2, 2];
      with ``simulate``: ``sim_outcome``, ``sim_reached_target``, ``sim_final_xy``; and the
      layouts as ``layout_*``.
    """
    if n < 1 or batch_size < 1:
        raise ValueError("n and batch_size must be positive")
    cfg = scene.cfg
    fn = _arm_batch(scene, balanced, simulate)
    chunks, layouts = [], []
    for b in tqdm(range(-(-n // batch_size)), desc="arm scenes", disable=not progress):
        key, k_b, k_want = jax.random.split(key, 3)
        want = jax.random.bernoulli(k_want, 0.5, (batch_size,))
        res, layout = jax.device_get(fn(jax.random.split(k_b, batch_size), want))
        m = min(batch_size, n - b * batch_size)
        chunks.append({k: v[:m] for k, v in res.items()})
        layouts.append(jax.tree.map(lambda a, m=m: a[:m], layout))
    arrays = {k: np.concatenate([c[k] for c in chunks], 0) for k in chunks[0]}
    arrays.update(layout_arrays(jax.tree.map(lambda *a: np.concatenate(a, 0), *layouts)))
    meta = {"kind": "arm_scenes", "n": n, "balanced": balanced, "delta_m": cfg.delta_m,
            "image_size": cfg.image_size, "table_m": 2 * cfg.table_half_m,
            "reachable_fraction": float(arrays["reached_target"].mean()),
            "scene": dataclasses.asdict(cfg)}
    if simulate:
        meta["sim_agreement"] = float((arrays["sim_reached_target"]
                                       == arrays["reached_target"]).mean())
        meta["sim_outcome_max_abs_error_m"] = float(
            np.abs(arrays["sim_outcome"] - arrays["outcome"]).max())
    return arrays, meta


# ----------------------------------------------------------------------------- files
def layout_arrays(layouts) -> dict:
    """A batch of layouts (a `husky.Layout` or `arm.Layout`) as ``layout_<field>`` arrays."""
    return {f"layout_{f.name}": np.asarray(getattr(layouts, f.name))
            for f in dataclasses.fields(layouts)}


def stored_layouts(cls, arrays: dict, index=slice(None)):
    """The layouts of class ``cls`` stored in a dataset's ``layout_*`` arrays, at ``index``."""
    return cls(*(arrays[f"layout_{f.name}"][index] for f in dataclasses.fields(cls)))


def save_dataset(path, arrays: dict, meta: dict) -> Path:
    """Write ``arrays`` and ``meta`` (JSON) to ``path`` (.npz) atomically: a crash leaves no
    half-written file."""
    return write_npz(path, meta=np.asarray(json.dumps(meta)), **arrays)


def load_dataset(path) -> tuple[dict, dict]:
    """Read a dataset written by `save_dataset`. Images come back as stored: uint8 [N, H, W, 3]
    (convert on the device with ``data.common.as_float``).

    Raises:
      DataError: the file is missing, not an .npz of this package, or corrupt (one line).
    """
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: no such dataset; generate it with experiments/make_data.py")
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (zipfile.BadZipFile, zlib.error, OSError, ValueError, EOFError) as e:
        raise DataError(f"{path}: corrupt dataset file ({e}); delete it and regenerate") from None
    if "meta" not in arrays:
        raise DataError(f"{path}: not a cgen_jax dataset (no 'meta' entry)")
    try:
        meta = json.loads(str(arrays.pop("meta")))
    except json.JSONDecodeError as e:
        raise DataError(f"{path}: corrupt metadata ({e}); delete it and regenerate") from None
    check_dataset(path, arrays, meta)
    return arrays, meta


_HUSKY_SAMPLES = ("images", "waypoints", "pose", "demo", "t")
_HUSKY_DEMOS = ("demo_completed", "demo_collisions", "demo_done_s", "demo_path_error_m")


def check_dataset(path, arrays: dict, meta: dict) -> None:
    """One-line ``DataError`` unless a Husky demonstrations file has every array it should,
    per-sample arrays of one length (as many as its metadata says), per-demo arrays and layouts
    of another, images [N, H, W, 3] uint8 and demo indices that point at its layouts; and an
    arm file as many scenes in every array as its metadata says."""
    fix = "delete it and regenerate (experiments/make_data.py, or rerun the experiment)"
    if meta.get("kind") == "husky_demos":
        layout_keys = tuple(f"layout_{f.name}" for f in dataclasses.fields(hk.Layout))
        missing = [k for k in _HUSKY_SAMPLES + _HUSKY_DEMOS + layout_keys if k not in arrays]
        if missing:
            raise DataError(f"{path}: missing arrays {', '.join(missing)}; {fix}")
        n = {k: len(arrays[k]) for k in _HUSKY_SAMPLES}
        if len(set(n.values())) != 1 or n["images"] != meta.get("n_samples", n["images"]):
            raise DataError(f"{path}: per-sample arrays of different lengths {n} (metadata: "
                            f"{meta.get('n_samples')} samples); {fix}")
        d = {k: len(arrays[k]) for k in _HUSKY_DEMOS + layout_keys}
        if len(set(d.values())) != 1:
            raise DataError(f"{path}: per-demo arrays of different lengths {d}; {fix}")
        im = arrays["images"]
        if im.dtype != np.uint8 or im.ndim != 4 or im.shape[-1] != 3:
            raise DataError(f"{path}: images must be uint8 [N, H, W, 3], got {im.dtype} "
                            f"{im.shape}; {fix}")
        if len(arrays["demo"]) and (arrays["demo"].min() < 0
                                    or arrays["demo"].max() >= d["demo_completed"]):
            raise DataError(f"{path}: demo indices outside its {d['demo_completed']} demos; "
                            f"{fix}")
    elif meta.get("kind") == "arm_scenes":
        bad = {k: len(v) for k, v in arrays.items() if np.ndim(v) and len(v) != meta.get("n")}
        if "images" not in arrays or bad:
            raise DataError(f"{path}: expected {meta.get('n')} scenes in every array, got "
                            f"{bad or 'no images'}; {fix}")


def regime_filename(regime: str) -> str:
    """The file name of a regime's demonstrations: ``husky_<regime>.npz`` (``+`` -> ``_``)."""
    return "husky_" + regime.replace("+", "_") + ".npz"


# ----------------------------------------------------------------------------- augmentation


@functools.partial(jax.jit, static_argnames=("scene", "lateral_m", "yaw_rad"))
def _views(scene: hk.HuskyScene, lateral_m: float, yaw_rad: float, key, pose, local, demo,
           layouts: hk.Layout):
    """Recovery views of a batch: poses moved and turned, labels re-expressed, images (uint8)
    rendered there. ``pose [B, 3]``, ``local [B, 10]``, ``demo [B]`` indexes ``layouts``."""
    k_d, k_y = jax.random.split(key)
    b = pose.shape[0]
    d = jax.random.uniform(k_d, (b,), minval=-lateral_m, maxval=lateral_m)
    dyaw = jax.random.uniform(k_y, (b,), minval=-yaw_rad, maxval=yaw_rad)
    c, s = jnp.cos(pose[:, 2]), jnp.sin(pose[:, 2])
    left = jnp.stack([-s, c], -1)
    new = jnp.concatenate([pose[:, :2] + d[:, None] * left, (pose[:, 2] + dyaw)[:, None]], -1)
    pts = local.reshape(b, -1, 2)
    world = pose[:, None, :2] + pts[..., :1] * jnp.stack([c, s], -1)[:, None] + (
        pts[..., 1:] * left[:, None])
    rel = world - new[:, None, :2]
    c2, s2 = jnp.cos(new[:, 2])[:, None], jnp.sin(new[:, 2])[:, None]
    labels = jnp.stack([c2 * rel[..., 0] + s2 * rel[..., 1],
                        -s2 * rel[..., 0] + c2 * rel[..., 1]], -1).reshape(b, -1)
    lay = jax.tree.map(lambda a: a[demo], layouts)
    return to_uint8(jax.vmap(scene.render_pose)(lay, new)), labels


def husky_perturbed_views(scene: hk.HuskyScene, key: jax.Array, arrays: dict, *,
                          lateral_m: float = 0.4, yaw_rad: float = 0.25, batch_size: int = 1024
                          ) -> tuple[np.ndarray, np.ndarray]:
    """Recovery views of demonstration samples (as PilotNet's shifted cameras).

    Each sample's pose is moved sideways by U(-lateral_m, lateral_m) and turned by
    U(-yaw_rad, yaw_rad); the egocentric image is rendered there and the label keeps its
    meaning: the demonstrated robot's positions at +1..+5 s, now seen from the moved pose (so
    they lead back onto the demonstrated path). One compilation per scene and ranges.

    Args:
      arrays: a dataset from `load_dataset` (``pose``, ``waypoints``, ``demo``, ``layout_*``).
    Returns:
      (images [N, H, W, 3] uint8, waypoints [N, 10] float32).
    """
    n = len(arrays["pose"])
    layouts = jax.tree.map(jnp.asarray, stored_layouts(hk.Layout, arrays))
    out_i, out_l = [], []
    for i in range(0, n, batch_size):
        key, k = jax.random.split(key)
        sl = slice(i, min(i + batch_size, n))
        pose = np.asarray(arrays["pose"][sl], np.float32)
        pad = batch_size - len(pose)  # one static shape: one compilation
        padf = lambda a: np.concatenate([a, np.repeat(a[-1:], pad, 0)]) if pad else a  # noqa: E731
        im, lb = _views(scene, float(lateral_m), float(yaw_rad), k, padf(pose),
                        padf(np.asarray(arrays["waypoints"][sl], np.float32)),
                        padf(np.asarray(arrays["demo"][sl])), layouts)
        out_i.append(np.asarray(im)[: len(pose)])
        out_l.append(np.asarray(lb)[: len(pose)])
    return np.concatenate(out_i), np.concatenate(out_l)
