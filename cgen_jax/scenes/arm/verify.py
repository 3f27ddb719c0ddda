"""Verification that never trusts the model a counterfactual explains.

Arm scenes: a counterfactual image is parsed into objects with the classical controller's own
detector (colours, coverage-weighted centroids), the objects are matched to those parsed from
the original image (``scipy.optimize.linear_sum_assignment``) to count cubes added, moved and
removed, the scene is rebuilt as an MJX layout, and the arm is driven through the rebuilt
scene's hop chain; the counterfactual is valid only if the simulated end effector ends at the
red target.

The hop rule visits objects left to right (by x), whatever their distance across the table, so
an added cube can *break* a chain: if it lies between two hops of a working chain but more than
δ from the object before it, the rule stops there. ``verify_arm`` reports, per counterfactual,
whether its chain stopped at an added cube (``failed_at_added``; the originals verified are
failing scenes, so this counts chains whose refused hop is to an added cube, not whether that
cube cut short a chain that would otherwise have gone further). Cubes are matched by position
only: a cube recoloured in place counts as unmodified.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from cgen_jax.scenes.arm import controller as classical
from cgen_jax.scenes.arm import sim as am
from cgen_jax.scenes.common import match_objects


@dataclasses.dataclass(frozen=True)
class ArmParse:
    """One image's objects in table coordinates (metres, x right, y up); ``reason`` is empty
    when the scene can be rebuilt, else why not."""

    start: np.ndarray | None  # [2]
    target: np.ndarray | None  # [2]
    cubes: np.ndarray  # [K, 2]
    cube_colors: np.ndarray  # [K] int32 index into arm.PALETTE
    reason: str = ""
    faint: int = 0  # blobs the detector saw but too small or faint to depict a cube

    @property
    def realisable(self) -> bool:
        return not self.reason


CUBE_AREA_PX = 18.0  # coverage-weighted area of one rendered cube at 64 px (15.9 to 18.8 seen)


def parse_arm(image: np.ndarray, cfg: am.ArmConfig, max_cubes: int, *,
              min_cube_area_px: float = 0.5 * CUBE_AREA_PX) -> ArmParse:
    """Parse one table image ``[H, W, 3]`` (float in [0, 1] or uint8) into objects.

    A cube is a detected blob of at least ``min_cube_area_px`` coverage-weighted pixels (half
    a rendered cube by default, for 64-pixel images; scale it with the image area): fainter or
    smaller blobs, which the classical controller would still accept, do not depict a cube
    that could be put on the table; they are counted in ``faint`` and left out of the scene.
    Not realisable (``reason`` set) when the start or the red target is missing, when there are
    more than ``max_cubes`` cubes, or when two objects' centres are closer than a cube's side
    (they would interpenetrate on the table).
    """
    return parse_detection(classical.detect_objects(image), np.asarray(image).shape[0], cfg,
                           max_cubes, min_cube_area_px=min_cube_area_px)


def parse_detection(det: dict, size: int, cfg: am.ArmConfig, max_cubes: int, *,
                    min_cube_area_px: float = 0.5 * CUBE_AREA_PX) -> ArmParse:
    """`parse_arm` from ``classical.detect_objects``'s output on a ``size``-pixel image."""
    def to_table(rc):
        return classical.pixels_to_table(rc, size, cfg.table_half_m)

    big = det["cube_areas"] >= min_cube_area_px * (size / 64) ** 2
    cubes, colors = to_table(det["cubes"][big]).reshape(-1, 2), det["cube_colors"][big]
    start = None if det["start"] is None else to_table(det["start"])
    target = None if det["target"] is None else to_table(det["target"])
    reason = ""
    if start is None or target is None:
        reason = "no start point" if start is None else "no red target"
    elif len(cubes) > max_cubes:
        reason = f"{len(cubes)} cubes, more than the {max_cubes} a rebuilt scene holds"
    else:
        pts = np.concatenate([cubes, target[None]], 0)
        d = np.linalg.norm(pts[:, None] - pts[None], axis=-1) + 1e9 * np.eye(len(pts))
        if d.min() < 2 * cfg.cube_half_m:
            reason = "objects overlap"
    return ArmParse(start, target, cubes, colors, reason, int((~big).sum()))


def layout_from_parse(parse: ArmParse, max_cubes: int) -> am.Layout:
    """The rebuilt scene's layout (NumPy, ``max_cubes`` padded slots, yaw 0). Raises
    ``ValueError`` for an unrealisable parse."""
    if not parse.realisable:
        raise ValueError(f"cannot rebuild this scene: {parse.reason}")
    k = len(parse.cubes)
    xy = np.zeros((max_cubes, 2), np.float32)
    xy[:k] = parse.cubes
    color = np.zeros((max_cubes,), np.int32)
    color[:k] = parse.cube_colors
    return am.Layout(start_xy=np.asarray(parse.start, np.float32),
                     target_xy=np.asarray(parse.target, np.float32), cube_xy=xy,
                     cube_yaw=np.zeros((max_cubes,), np.float32), cube_color=color,
                     cube_mask=np.arange(max_cubes) < k)


def modifications(before: ArmParse, after: ArmParse, *, match_m: float, move_m: float) -> dict:
    """What changed from one parsed scene to another: cubes ``added``, ``removed`` and
    ``moved`` (matched but displaced more than ``move_m``; a moved red target or start counts
    as moved too), and ``added_mask [L]`` over ``after``'s cubes."""
    pairs, removed, added = match_objects(before.cubes, after.cubes, match_m)
    moved = sum(np.linalg.norm(before.cubes[i] - after.cubes[j]) > move_m for i, j in pairs)
    for a, b in ((before.target, after.target), (before.start, after.start)):
        if a is not None and b is not None and np.linalg.norm(a - b) > move_m:
            moved += 1
    return {"added": int(added.sum()), "removed": int(removed.sum()), "moved": int(moved),
            "added_mask": added}


def stack_layouts(layouts: list[am.Layout]) -> am.Layout:
    """Layouts of equal slot counts stacked into one batch ``[N, ...]`` (JAX arrays)."""
    return jax.tree.map(lambda *a: jnp.asarray(np.stack(a)), *layouts)


def placeholder_layout(cfg: am.ArmConfig, max_cubes: int) -> am.Layout:
    """A start and a target and no cubes: what fills the batch slot of a scene that could not
    be rebuilt, so that every batch of one size shares one compilation (its result is
    discarded)."""
    return am.Layout(start_xy=np.array([-0.6 * cfg.table_half_m, 0.0], np.float32),
                     target_xy=np.array([0.6 * cfg.table_half_m, 0.0], np.float32),
                     cube_xy=np.zeros((max_cubes, 2), np.float32),
                     cube_yaw=np.zeros((max_cubes,), np.float32),
                     cube_color=np.zeros((max_cubes,), np.int32),
                     cube_mask=np.zeros((max_cubes,), bool))


def execute_layouts(scene: am.ArmScene, key: jax.Array, layouts: am.Layout) -> dict:
    """Drive the arm through each layout's hop chain in MJX (one batched, jitted rollout).

    Args:
      layouts: a batch ``[N, ...]`` with ``scene.cfg.max_cubes`` cube slots.

    Returns NumPy arrays: ``reached`` [N] (the simulated end effector ended at the target),
    ``chain_reached`` [N] (the hop rule's verdict), ``next_object`` [N] (index into the
    layout's cubes of the cube the chain refused, -1 if none: it stopped at or reached the
    target) and ``final_xy`` [N, 2].
    """
    n = len(layouts.start_xy)
    chain = am.batch_hop_chain(layouts, scene.cfg.delta_m)
    final = am.batch_follow(scene, jax.random.split(key, n), layouts,
                            chain["waypoints"])["final_xy"]
    sim = jax.vmap(am.simulated_outcome, in_axes=(0, 0, None))(layouts, final,
                                                               scene.cfg.reach_tol_m)
    nxt = jax.vmap(_refused_cube)(layouts, chain["n_hops"], chain["reached_target"])
    return jax.device_get({"reached": sim["reached_target"], "chain_reached":
                           chain["reached_target"], "next_object": nxt, "final_xy": final})


def _refused_cube(layout: am.Layout, n_hops, reached) -> jax.Array:
    """The index (into ``cube_xy``) of the cube the hop chain stopped at, or -1 when it stopped
    at the target or reached it: the object after the ``n_hops`` reached ones, left to right."""
    k = layout.cube_xy.shape[0]
    xs = jnp.concatenate([layout.cube_xy[:, 0], layout.target_xy[None, 0]])
    present = jnp.concatenate([layout.cube_mask, jnp.array([True])])
    order = jnp.argsort(jnp.where(present, xs, jnp.inf), stable=True)
    i = order[jnp.minimum(n_hops, k)]
    return jnp.where(~reached & (i < k) & layout.cube_mask[jnp.minimum(i, k - 1)], i,
                     -1).astype(jnp.int32)


def verify_arm(scene: am.ArmScene, key: jax.Array, originals: np.ndarray,
               counterfactuals: np.ndarray, *, match_m: float = 0.045,
               move_m: float = 0.02) -> dict:
    """Verify arm counterfactuals by execution.

    Args:
      scene: the scene the rebuilt layouts are driven in; its ``cfg.max_cubes`` is how many
        cubes a rebuilt scene may hold (more is unrealisable).
      originals, counterfactuals: ``[N, H, W, 3]`` images of the same scenes.
      match_m, move_m: a cube within ``match_m`` of an original one is that cube; it moved if
        displaced more than ``move_m`` (one pixel of the 64-pixel camera is 1.4 cm).

    Returns NumPy arrays over N: ``classical_outcome`` (the classical controller on the
    counterfactual image; 0 = target reached: it accepts faint blobs as cubes),
    ``realisable``, ``faint`` (blobs too faint to be cubes, left out of the rebuilt scene),
    ``mjx_success`` (realisable and the simulated end effector reached the target), ``chain_reached``, ``added``, ``removed``,
    ``moved``, ``failed_at_added`` (the chain stopped at an added cube), and ``reasons`` (a list
    of strings, empty where realisable).
    """
    cfg, k = scene.cfg, scene.cfg.max_cubes
    if np.shape(originals) != np.shape(counterfactuals):
        raise ValueError(f"originals {np.shape(originals)} and counterfactuals "
                         f"{np.shape(counterfactuals)} differ in shape; pass pairs")
    n, size = len(counterfactuals), np.shape(counterfactuals)[1]
    out = {f: np.zeros(n, np.int32) for f in ("added", "removed", "moved")}
    # One detection per image serves both the classical controller and the parse.
    dets = [classical.detect_objects(im) for im in counterfactuals]
    out["classical_outcome"] = np.asarray(
        [classical.verdict(d, size, cfg.delta_m, cfg.table_half_m)["outcome"] for d in dets])
    parses = [parse_detection(d, size, cfg, k) for d in dets]
    out["faint"] = np.array([p.faint for p in parses], np.int32)
    added_masks = []
    for i, (im, p) in enumerate(zip(originals, parses)):
        mods = modifications(parse_arm(im, cfg, 10 ** 6), p, match_m=match_m, move_m=move_m)
        for f in ("added", "removed", "moved"):
            out[f][i] = mods[f]
        added_masks.append(mods["added_mask"])
    ok = np.array([p.realisable for p in parses], bool)
    spare = placeholder_layout(cfg, k)
    sim = execute_layouts(scene, key, stack_layouts(
        [layout_from_parse(p, k) if p.realisable else spare for p in parses]))
    out["realisable"] = ok
    out["mjx_success"] = ok & sim["reached"]
    out["chain_reached"] = ok & sim["chain_reached"]
    nxt = np.where(ok, sim["next_object"], -1)
    out["failed_at_added"] = np.array(
        [nxt[i] >= 0 and bool(added_masks[i][nxt[i]]) for i in range(n)], bool)
    out["reasons"] = [p.reason for p in parses]
    return out
