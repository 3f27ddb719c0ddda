"""Husky counterfactuals checked by execution: parse the image, rebuild the deck, drive it.

A counterfactual egocentric frame is parsed into obstacles by colour (each pixel's share of
cone orange or barrier green over the walkway grey, connected components, coverage-weighted
centroids; a barrier's yaw from its second moments), placed in the robot frame and then on the
deck at the scenario's pose. Obstacles of the original layout outside the camera's view are
kept; those in view are matched to the parsed ones (``scenes.common.match_objects``: Hungarian) to
count obstacles **added, removed and moved**. A frame that cannot be realised as a scene is
counted with the reason, never dropped: the deck's edges or the equipment moved (the pixels'
deck classes disagree with the deck at that pose), an obstacle on the sea, the equipment or the
robot, obstacles that overlap, a blob too large for one obstacle, more obstacles than the scene
has slots.

The real controller (the predictor in the MPC loop, rendering what the rebuilt scene looks
like) is then driven from the scenario's pose for ``horizon_s`` (5 s), in one batched MJX
rollout, and its positions at +1 .. +5 s in the starting robot frame are compared with the goal
ray: mean waypoint error (m) and heading error (degrees), next to the same controller in the
original scene.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
from scipy import ndimage

from cgen_jax.scenes.common import match_objects
from cgen_jax.scenes.husky import controller as mpc
from cgen_jax.scenes.husky import sim as hk

# The deck's colours a pixel is classed by (obstacles and the robot are handled apart).
DECK_CLASSES = {"sea": hk.SEA, "walkway": hk.WALKWAY, "equipment": hk.EQUIPMENT}


@dataclasses.dataclass(frozen=True)
class HuskyVerifyConfig:
    """How strictly an image is read and how the outcome is judged.

    Attributes:
      min_share: a pixel belongs to an obstacle when its share of the obstacle's colour over
        the walkway is at least this ...
      max_residual: ... and its colour lies within this RGB distance of that mixing line.
      min_mass: a blob lighter than this many obstacles' worth of coverage is faint (counted,
        not placed).
      max_mass: a blob heavier than this many obstacles is not one obstacle: unrealisable.
      deck_tolerance: the largest share of deck pixels (sea / walkway / equipment) whose class
        may differ from the deck seen at the scenario's pose.
      match_m: a parsed obstacle within this of an original one of the same kind is that one;
      move_m: ... and it moved if displaced further than this.
      overlap_m: two obstacles' footprints (cone discs, barrier rectangles) may overlap by
        this much, or by half a pixel where that is more (the parse's precision:
        coverage-weighted centroids place a blob within a fraction of a pixel; a pixel is
        0.16 m at 64 px, 0.31 m at 32, 0.63 m at 16), before the deck counts as unrealisable.
      horizon_s: the closed loop's length from the scenario's pose.
      improve_m: the counterfactual scene improves the drive when the mean waypoint error to
        the goal falls by more than this ...
      improve_frac: ... and, to count as *verified*, by at least this share of the original's
        error, with no collision the original drive did not have (``judge``).
    """

    min_share: float = 0.35
    max_residual: float = 0.15
    min_mass: float = 0.35
    max_mass: float = 2.5
    deck_tolerance: float = 0.1
    match_m: float = 1.0
    move_m: float = 0.35
    overlap_m: float = 0.1
    horizon_s: float = 5.0
    improve_m: float = 0.1
    improve_frac: float = 0.25


@dataclasses.dataclass(frozen=True)
class HuskyParse:
    """One frame's obstacles in the robot frame (x forward, y left, metres)."""

    cones: np.ndarray  # [K, 2]
    barriers: np.ndarray  # [M, 3]: x, y, yaw (radians, robot frame)
    deck_mismatch: float  # share of deck pixels whose class differs from the expected deck
    faint: int = 0
    reason: str = ""
    cone_at_border: np.ndarray | None = None  # [K] bool: the blob touches the image border
    barrier_at_border: np.ndarray | None = None  # [M] bool

    @property
    def realisable(self) -> bool:
        return not self.reason


def pixel_to_robot(cfg: hk.HuskyConfig, rows, cols, size: int) -> np.ndarray:
    """Egocentric pixel (row, col) centres -> robot-frame points [..., 2] (inverse of
    ``husky.robot_to_pixel``)."""
    rows, cols = np.asarray(rows, np.float64), np.asarray(cols, np.float64)
    x = (0.5 - (rows + 0.5) / size) * cfg.view_m
    y = -((cols + 0.5) / size - 0.5) * cfg.view_m
    return np.stack([x, y], -1)


def robot_to_world(pose, pts) -> np.ndarray:
    """Robot-frame points [..., 2] at ``pose = (x, y, yaw)`` -> world points [..., 2]."""
    c, s = np.cos(pose[2]), np.sin(pose[2])
    p = np.asarray(pts, np.float64)
    return np.stack([pose[0] + c * p[..., 0] - s * p[..., 1],
                     pose[1] + s * p[..., 0] + c * p[..., 1]], -1)


def world_to_robot(pose, pts) -> np.ndarray:
    c, s = np.cos(pose[2]), np.sin(pose[2])
    d = np.asarray(pts, np.float64) - np.asarray(pose[:2], np.float64)
    return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], -1)


def colour_share(image, colour, xp=np):
    """Each pixel's share of ``colour`` mixed over the walkway grey, and its RGB distance from
    that mixing line: ([...], [...]) for an image [..., 3]. ``xp`` is ``numpy`` (the parse) or
    ``jax.numpy`` (inside a jitted loss, e.g. ``pipelines.husky.ObstacleWeight``)."""
    b, c = xp.asarray(hk.WALKWAY), xp.asarray(colour)
    d = c - b
    f = xp.clip(((image - b) @ d) / (d @ d), 0.0, 1.0)
    resid = xp.linalg.norm(image - b - f[..., None] * d, axis=-1)
    return f, resid


def _robot_mask(cfg: hk.HuskyConfig, size: int) -> np.ndarray:
    """Pixels the robot itself covers (with one pixel of margin): never read as obstacles."""
    r, c = np.meshgrid(np.arange(size), np.arange(size), indexing="ij")
    p = pixel_to_robot(cfg, r, c, size)
    px = cfg.view_m / size
    rx, ry = cfg.robot_half_m
    return (np.abs(p[..., 0]) <= rx + px) & (np.abs(p[..., 1]) <= ry + px)


def deck_classes(image: np.ndarray, ignore: np.ndarray | None = None) -> np.ndarray:
    """Each pixel's nearest deck colour: 0 sea, 1 walkway, 2 equipment, -1 where the nearest
    palette colour is not a deck colour (railings, obstacles, the robot) or ``ignore`` is set."""
    palette = np.asarray(list(DECK_CLASSES.values()) + [hk.RAILING, hk.CONE, hk.BARRIER,
                                                         hk.ROBOT, hk.ROBOT_TOP])
    d = np.linalg.norm(image[..., None, :] - palette, axis=-1)
    k = np.argmin(d, -1)
    out = np.where(k < len(DECK_CLASSES), k, -1)
    if ignore is not None:
        out = np.where(ignore, -1, out)
    return out


def parse_husky(image: np.ndarray, expected_deck: np.ndarray, scene_cfg: hk.HuskyConfig,
                cfg: HuskyVerifyConfig = HuskyVerifyConfig()) -> HuskyParse:
    """Parse one egocentric frame ``[H, W, 3]`` (float in [0, 1] or uint8) into obstacles.

    Args:
      expected_deck: ``deck_classes`` of the obstacle-free deck rendered at the scenario's pose
        (``expected_decks``); the frame's deck pixels are compared with it.
    """
    img = np.asarray(image, np.float64)
    if img.dtype != np.float64 or img.max() > 1.0 + 1e-6:
        img = img / 255.0
    size = img.shape[0]
    px = scene_cfg.view_m / size
    robot = _robot_mask(scene_cfg, size)
    kinds = {"cone": (hk.CONE, np.pi * scene_cfg.cone_radius_m ** 2 / px ** 2),
             "barrier": (hk.BARRIER, 4 * np.prod(scene_cfg.barrier_half_m) / px ** 2)}
    found = {"cone": [], "barrier": []}
    border = {"cone": [], "barrier": []}
    faint, reason = 0, ""
    taken = np.zeros(img.shape[:2], bool)
    for kind, (colour, nominal) in kinds.items():
        f, resid = colour_share(img, colour)
        mask = (f >= cfg.min_share) & (resid <= cfg.max_residual) & ~robot
        taken |= mask
        labels, n = ndimage.label(mask, structure=np.ones((3, 3)))
        for i in range(1, n + 1):
            sel = labels == i
            w = f * sel
            mass = w.sum() / nominal
            if mass < cfg.min_mass:
                faint += 1
                continue
            if mass > cfg.max_mass:
                reason = reason or f"a {kind} blob of {mass:.1f} {kind}s' area"
                continue
            r, c = np.nonzero(sel)
            border[kind].append(bool(min(r.min(), c.min()) == 0 or max(r.max(), c.max()) ==
                                     size - 1))
            ww = w[r, c] / w[r, c].sum()
            p = pixel_to_robot(scene_cfg, r, c, size)
            centre = ww @ p
            if kind == "cone":
                found["cone"].append(centre)
            else:
                d = p - centre
                cov = (d * ww[:, None]).T @ d
                evals, evecs = np.linalg.eigh(cov)
                major = evecs[:, -1]
                found["barrier"].append(np.array([*centre, np.arctan2(major[1], major[0])]))
    deck = deck_classes(img, ignore=robot | taken)
    both = (deck >= 0) & (expected_deck >= 0)
    mismatch = float(np.mean(deck[both] != expected_deck[both])) if both.any() else 1.0
    if not reason and mismatch > cfg.deck_tolerance:
        reason = f"the deck moved ({100 * mismatch:.0f} % of deck pixels differ)"
    return HuskyParse(np.asarray(found["cone"], np.float64).reshape(-1, 2),
                      np.asarray(found["barrier"], np.float64).reshape(-1, 3), mismatch,
                      faint, reason, np.asarray(border["cone"], bool),
                      np.asarray(border["barrier"], bool))


@functools.lru_cache(maxsize=8)
def _deck_renderer(scene: hk.HuskyScene):
    empty = hk.empty_layout(scene.cfg)
    return jax.jit(jax.vmap(lambda p: scene.render_pose(empty, p)))


def expected_decks(scene: hk.HuskyScene, poses: np.ndarray) -> np.ndarray:
    """``deck_classes`` of the obstacle-free deck seen from each pose ``[N, 3]``: [N, H, W]."""
    images = np.asarray(_deck_renderer(scene)(jnp.asarray(poses, jnp.float32)))
    robot = _robot_mask(scene.cfg, images.shape[1])
    return np.stack([deck_classes(im, ignore=robot) for im in images])


# ----------------------------------------------------------------------------- rebuild
def _on_walkway(cfg: hk.HuskyConfig, xy: np.ndarray, margin: float) -> np.ndarray:
    hx, hy = cfg.deck_half_m
    ex, ey = hx - cfg.walkway_m, hy - cfg.walkway_m
    x, y = np.abs(xy[..., 0]), np.abs(xy[..., 1])
    in_deck = (x <= hx - margin) & (y <= hy - margin)
    off_equipment = (x >= ex + margin) | (y >= ey + margin)
    return in_deck & off_equipment


def _in_view(cfg: hk.HuskyConfig, pose, xy: np.ndarray, reach: float = 0.0) -> np.ndarray:
    """Whether points lie in the egocentric view (or within ``reach`` of it)."""
    p = world_to_robot(pose, xy)
    return np.all(np.abs(p) <= cfg.view_m / 2 + reach, axis=-1)


def overlapping(scene_cfg: hk.HuskyConfig, cones: np.ndarray, barriers: np.ndarray,
                slack_m: float = 0.0) -> str:
    """The first pair of obstacles (deck frame) whose footprints overlap by more than
    ``slack_m``, described, else "": cones are discs of ``cone_radius_m``, barriers
    ``barrier_half_m`` rectangles turned by their yaw (``barriers`` [M, 3]: x, y, yaw).

    Cones against cones by centre distance, a cone against a barrier by its centre's distance
    to the rectangle, barriers against each other by separating axes (their own four)."""
    r = scene_cfg.cone_radius_m
    cones = np.asarray(cones, np.float64).reshape(-1, 2)
    barriers = np.asarray(barriers, np.float64).reshape(-1, 3)
    half = np.asarray(scene_cfg.barrier_half_m, np.float64)
    if len(cones) > 1:
        d = np.linalg.norm(cones[:, None] - cones[None], axis=-1) + np.diag([np.inf] * len(cones))
        if d.min() < 2 * r - slack_m:
            return "two cones overlap"
    axes = np.stack([np.stack([np.cos(barriers[:, 2]), np.sin(barriers[:, 2])], -1),
                     np.stack([-np.sin(barriers[:, 2]), np.cos(barriers[:, 2])], -1)], 1)
    for b in range(len(barriers)):  # axes[b]: [2 (the rectangle's x, y), 2]
        local = (cones - barriers[b, :2]) @ axes[b].T
        if len(cones) and np.min(np.linalg.norm(local - np.clip(local, -half, half),
                                                axis=-1)) < r - slack_m:
            return "a cone overlaps a barrier"
        for c in range(b + 1, len(barriers)):
            gap = barriers[c, :2] - barriers[b, :2]
            sep = [abs(gap @ u) - (half @ np.abs(axes[b] @ u) + half @ np.abs(axes[c] @ u))
                   for u in (*axes[b], *axes[c])]
            if max(sep) < -slack_m:
                return "two barriers overlap"
    return ""


# rebuild is 68 lines: parse a frame's blobs by colour, match them to the deck's obstacles in
# view, keep those out of view; the steps share their arrays.
def rebuild(scene_cfg: hk.HuskyConfig, original: hk.Layout, pose: np.ndarray, parse: HuskyParse,
            cfg: HuskyVerifyConfig = HuskyVerifyConfig()) -> tuple[hk.Layout | None, dict, str]:
    """The deck the parsed frame depicts, seen from ``pose``: the original layout's obstacles
    out of view kept, those in view replaced by the parsed ones.

    Returns:
      (layout or None when unrealisable, modifications {"added", "removed", "moved"}, reason).
    """
    lay = jax.tree.map(np.asarray, original)
    n = len(lay.cone_mask)
    mods = {"added": 0, "removed": 0, "moved": 0}
    reason = parse.reason
    out = {}
    for kind, xy_o, mask_o, parsed in (
            ("cone", lay.cone_xy, lay.cone_mask, parse.cones),
            ("barrier", lay.barrier_xy, lay.barrier_mask, parse.barriers)):
        orig_idx = np.nonzero(mask_o)[0]
        # Originals whose footprint reaches into the view can be seen (partly, at the border);
        # of those, only ones whose centre is in view count as removed when nothing matches.
        reach = scene_cfg.cone_radius_m if kind == "cone" else scene_cfg.barrier_half_m[0]
        near = orig_idx[_in_view(scene_cfg, pose, xy_o[orig_idx], reach)]
        inside = _in_view(scene_cfg, pose, xy_o[near]) if len(near) else np.zeros(0, bool)
        world = robot_to_world(pose, parsed[:, :2]) if len(parsed) else np.zeros((0, 2))
        at_border = getattr(parse, f"{kind}_at_border")
        at_border = np.zeros(len(world), bool) if at_border is None else at_border
        pairs, _, added = match_objects(xy_o[near], world, cfg.match_m)
        matched = {i for i, _ in pairs}
        mods["removed"] += int(sum(inside[i] for i in range(len(near)) if i not in matched))
        mods["added"] += int(added.sum())
        # A blob cut by the image border has its centroid pulled inwards: it stands for the
        # original it matches, in place, and is not a move.
        mods["moved"] += int(sum(np.linalg.norm(world[j] - xy_o[near[i]]) > cfg.move_m
                                 for i, j in pairs if not at_border[j]))
        yaw_o = lay.barrier_yaw if kind == "barrier" else np.zeros(n)
        gone = {int(near[i]) for i in range(len(near)) if i not in matched and inside[i]}
        replaced = {int(near[i]): j for i, j in pairs}
        items = [(xy_o[i], yaw_o[i]) for i in orig_idx
                 if int(i) not in gone and (int(i) not in replaced or at_border[replaced[int(i)]])]
        items += [(world[j], parsed[j, 2] + pose[2] if kind == "barrier" else 0.0)
                  for j in range(len(world))
                  if not (at_border[j] and j in {jj for _, jj in pairs})]
        out[kind] = items
        if len(items) > n:
            reason = reason or f"{len(items)} {kind}s, the scene has {n} slots"
        margin = scene_cfg.cone_radius_m if kind == "cone" else 0.0
        if len(world) and not np.all(_on_walkway(scene_cfg, world, margin)):
            reason = reason or f"a {kind} off the walkway (on the sea or the equipment)"
        if len(world):
            near = np.linalg.norm(world - pose[:2], axis=-1) < (
                scene_cfg.robot_half_m[0] + (scene_cfg.cone_radius_m if kind == "cone" else
                                             scene_cfg.barrier_half_m[1]))
            if np.any(near):
                reason = reason or f"a {kind} on the robot"
    bars = [(*xy, yaw) for xy, yaw in out["barrier"]]
    slack = max(cfg.overlap_m, 0.5 * scene_cfg.view_m / scene_cfg.image_size)
    reason = reason or overlapping(scene_cfg, [xy for xy, _ in out["cone"]], bars, slack)
    if reason:
        return None, mods, reason
    cone_xy = np.zeros((n, 2), np.float32)
    cone_mask = np.zeros((n,), bool)
    for k, (xy, _) in enumerate(out["cone"]):
        cone_xy[k], cone_mask[k] = xy, True
    bar_xy = np.zeros((n, 2), np.float32)
    bar_yaw = np.zeros((n,), np.float32)
    bar_mask = np.zeros((n,), bool)
    for k, (xy, yaw) in enumerate(out["barrier"]):
        bar_xy[k], bar_yaw[k], bar_mask[k] = xy, yaw, True
    return hk.Layout(cone_xy, cone_mask, bar_xy, bar_yaw, bar_mask), mods, ""


# ----------------------------------------------------------------------------- execute
def drive(scene: hk.HuskyScene, predict, params, layouts: hk.Layout, poses: np.ndarray,
          horizon_s: float = 5.0, key: jax.Array | None = None, with_path: bool = False
          ) -> dict:
    """The MPC loop from each pose for ``horizon_s`` in one batched rollout. Returns
    {"points" [N, 5, 2]: positions at +1..+5 s in the starting robot frame, "collided" [N]}
    (and "path" [N, T + 1, 3], the world poses, with ``with_path``).
    The loop draws nothing at random from a given pose (``key`` only feeds ``reset``, which
    ignores it then); it defaults to ``key(0)``."""
    n = len(poses)
    key = jax.random.key(0) if key is None else key
    out = mpc.batch_rollout(scene, predict, mpc.MPCConfig(horizon_s=horizon_s), params,
                            jax.random.split(key, n),
                            jax.tree.map(jnp.asarray, layouts), poses=jnp.asarray(
                                poses, jnp.float32))
    pose_t = np.asarray(out["pose"])
    per_s = int(round(1.0 / scene.cfg.control_dt_s))
    idx = per_s * np.arange(1, int(round(horizon_s)) + 1)
    pts = np.stack([world_to_robot(p0, pose_t[i, idx, :2]) for i, p0 in enumerate(poses)])
    res = {"points": pts.astype(np.float32), "collided": np.asarray(out["collisions"]) > 0}
    if with_path:
        res["path"] = pose_t.astype(np.float32)
    return res


def goal_errors(points: np.ndarray, goals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean waypoint error (m) and heading error (degrees, of the +5 s point) of driven or
    predicted points [N, 5, 2] against goals [N, 5, 2]."""
    p, g = np.asarray(points).reshape(-1, 5, 2), np.asarray(goals).reshape(-1, 5, 2)
    err = np.linalg.norm(p - g, axis=-1).mean(-1)
    ang = np.degrees(np.arctan2(p[:, -1, 1], p[:, -1, 0]) - np.arctan2(g[:, -1, 1], g[:, -1, 0]))
    return err, np.abs((ang + 180.0) % 360.0 - 180.0)


def verify_husky(scene: hk.HuskyScene, predict, params, counterfactuals: np.ndarray,
                 layouts: hk.Layout, poses: np.ndarray, goals: np.ndarray,
                 cfg: HuskyVerifyConfig = HuskyVerifyConfig(), *,
                 key: jax.Array | None = None) -> dict:
    """Check Husky counterfactuals by execution (never by the predictor's output on them).

    Args:
      predict, params: the real controller's predictor (``predictors.apply_fn``) and params.
      counterfactuals: [N, H, W, 3] frames; layouts: the original layouts [N, ...] (a
        ``husky.Layout`` batch); poses: [N, 3] the scenarios' poses; goals: [N, 5, 2].

    Returns per-instance arrays: ``realisable``, ``reason`` (list of str), ``added``,
    ``removed``, ``moved``, ``faint``, ``deck_mismatch``, ``error_before`` / ``error_after``
    (closed-loop mean waypoint error to the goal in the original / rebuilt scene, NaN where
    unrealisable), ``heading_error_before`` / ``_after``, ``collided_before`` / ``_after``,
    ``improved`` (realisable and the error fell by more than ``cfg.improve_m``),
    ``layouts_after`` (the rebuilt decks as a ``Layout`` batch; the original where
    unrealisable).
    """
    poses = np.asarray(poses, np.float64)
    n = len(poses)
    decks = expected_decks(scene, poses)
    rows = {k: [] for k in ("realisable", "reason", "added", "removed", "moved", "faint",
                            "deck_mismatch")}
    rebuilt = []
    for i in range(n):
        orig = jax.tree.map(lambda a, i=i: np.asarray(a[i]), layouts)
        parse = parse_husky(counterfactuals[i], decks[i], scene.cfg, cfg)
        lay, mods, reason = rebuild(scene.cfg, orig, poses[i], parse, cfg)
        rows["realisable"].append(lay is not None)
        rows["reason"].append(reason)
        for k in ("added", "removed", "moved"):
            rows[k].append(mods[k])
        rows["faint"].append(parse.faint)
        rows["deck_mismatch"].append(parse.deck_mismatch)
        rebuilt.append(lay if lay is not None else orig)
    ok = np.asarray(rows["realisable"])
    stacked = jax.tree.map(lambda *a: np.stack(a), *rebuilt)
    both = jax.tree.map(lambda a, b: np.concatenate([a, b]), layouts, stacked)
    driven = drive(scene, predict, params, both, np.concatenate([poses, poses]), cfg.horizon_s,
                   key)
    err, head = goal_errors(driven["points"], np.concatenate([goals, goals]))
    res = {k: np.asarray(v) for k, v in rows.items() if k != "reason"}
    res["reason"] = rows["reason"]
    res["error_before"], res["heading_error_before"] = err[:n], head[:n]
    res["error_after"] = np.where(ok, err[n:], np.nan)
    res["heading_error_after"] = np.where(ok, head[n:], np.nan)
    res["collided_before"] = driven["collided"][:n]
    res["collided_after"] = driven["collided"][n:] & ok
    res["improved"] = ok & (err[n:] < err[:n] - cfg.improve_m)
    res["verified"] = judge(err[:n], err[n:], res["collided_before"], res["collided_after"],
                            ok, cfg)
    res["driven_before"], res["driven_after"] = driven["points"][:n], driven["points"][n:]
    res["layouts_after"] = stacked
    return res


def judge(err_before, err_after, collided_before, collided_after, realisable,
          cfg: HuskyVerifyConfig = HuskyVerifyConfig()) -> np.ndarray:
    """Verified counterfactuals: realisable, the driven mean waypoint error to the goal fell by
    more than ``improve_m`` and by at least ``improve_frac`` of the original's, and the drive
    collided only where the original's did. bool [N]."""
    e0, e1 = np.asarray(err_before, np.float64), np.asarray(err_after, np.float64)
    ok = np.asarray(realisable, bool) & np.isfinite(e1)
    with np.errstate(invalid="ignore"):
        fell = (e1 < e0 - cfg.improve_m) & (e1 <= (1.0 - cfg.improve_frac) * e0)
    new_collision = np.asarray(collided_after, bool) & ~np.asarray(collided_before, bool)
    return ok & fell & ~new_collision


def verify_decks(scene: hk.HuskyScene, predict, params, layouts_before: hk.Layout,
                 poses_before, layouts_after: hk.Layout, poses_after, goals,
                 realisable=None, cfg: HuskyVerifyConfig = HuskyVerifyConfig(), *,
                 key: jax.Array | None = None, before: dict | None = None) -> dict:
    """Counterfactual *decks* checked by execution (no image parsing): the controller driven
    in MJX on the original deck from the original pose and on each counterfactual deck from
    its (possibly offset) pose, in one batched rollout; each drive's positions at
    +1 .. +5 s are read in its own starting robot frame (the frame the goal is given in).

    Args:
      layouts_before / poses_before [N, 3]: the originals; layouts_after / poses_after: the
        counterfactual decks (hard ``Layout`` batches) and poses, N·k of them for k
        candidates an original (instance-major: candidate j of original i is row i·k + j);
        goals [N, 5, 2].
      realisable: bool [N·k] (e.g. ``scenes.husky.space.check_deck`` passed); default all.
      before: the ``*_before`` entries of an earlier result on the same originals: they are
        not driven again.

    Returns arrays: per original ``error_before`` (m), ``heading_error_before`` (deg),
    ``collided_before``, ``driven_before`` [N, 5, 2], ``path_before`` [N, T + 1, 3] (world
    poses); per candidate ``error_after`` (NaN where unrealisable), ``heading_error_after``,
    ``collided_after``, ``driven_after``, ``path_after``, ``improved`` (fell by more than
    ``improve_m``) and ``verified`` (``judge``).
    """
    pb, pa = np.asarray(poses_before, np.float64), np.asarray(poses_after, np.float64)
    n, m = len(pb), len(pa)
    k = m // n
    if k * n != m:
        raise ValueError(f"{m} counterfactual decks for {n} originals: pass k per original")
    ok = np.ones(m, bool) if realisable is None else np.asarray(realisable, bool)
    keys = ("error_before", "heading_error_before", "collided_before", "driven_before",
            "path_before")
    g = np.asarray(goals).reshape(n, 5, 2)
    if before is None:
        lay, poses, goals_all = jax.tree.map(lambda a, b: np.concatenate(
            [np.asarray(a), np.asarray(b)]), layouts_before, layouts_after), np.concatenate(
            [pb, pa]), np.concatenate([g, np.repeat(g, k, 0)])
    else:
        lay, poses, goals_all = layouts_after, pa, np.repeat(g, k, 0)
    driven = drive(scene, predict, params, lay, poses, cfg.horizon_s, key, with_path=True)
    err, head = goal_errors(driven["points"], goals_all)
    res = dict(zip(keys, (err[:n], head[:n], driven["collided"][:n], driven["points"][:n],
                          driven["path"][:n]))) if before is None else {
        k_: before[k_] for k_ in keys}
    a = slice(n, None) if before is None else slice(None)
    res.update(error_after=np.where(ok, err[a], np.nan),
               heading_error_after=np.where(ok, head[a], np.nan),
               collided_after=driven["collided"][a] & ok, driven_after=driven["points"][a],
               path_after=driven["path"][a])
    e0 = np.repeat(res["error_before"], k)
    res["improved"] = ok & (err[a] < e0 - cfg.improve_m)
    res["verified"] = judge(e0, err[a], np.repeat(res["collided_before"], k),
                            res["collided_after"], ok, cfg)
    return res
