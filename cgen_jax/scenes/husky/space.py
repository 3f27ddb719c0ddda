"""The Husky deck as a search space: every counterfactual is a scene MJX can build.

The search variable ``z`` (`DeckVars`, unconstrained arrays) decodes to a *relaxed deck*: per
obstacle slot a soft presence for a cone and for a barrier (sigmoids of logits), bounded moves
of each obstacle (cones within their slot's band on the walkway, barriers on their own side of
it), a bounded barrier yaw about the perpendicular, and a bounded offset of the robot's pose
(x, y in the robot frame and yaw: the paper's "rotation of the scene"). Each part can be
switched off (`SceneSpaceConfig`). The bounds are chosen so that an obstacle can leave neither
the walkway nor its slot's band, and obstacles of two slots of one side cannot overlap.

``decode`` is the project's own renderer (``sim.render``) with the presences as per-shape
opacities and an edge softness annealed from ``softness[0]`` to ``softness[1]`` pixels over the
search, so that gradients reach positions. ``project`` makes the deck hard (presence > ½, one
obstacle a slot: the likelier) and renders it exactly; the search scores (and keeps the best
of) the projected deck at every step, so what it returns is what MJX will build.

The objective is the regression cGen's ``α·L_g + γ·L_p`` on the rendered frame, with the
critic's ``β·L_c`` replaced by prices the scene makes exact (`price`): plausibility (metres of
an obstacle's or the robot's footprint off the walkway, obstacles overlapping, two in a slot,
an obstacle on the robot) and the edit in scene units (obstacles added or removed, metres
moved, radians turned, the robot's metres and degrees). ``check_deck`` is the exact test of a
projected deck; a deck that fails it is unrealisable, with the reason.

Example:
  >>> space = SceneSpace(scene, SceneSpaceConfig())
  >>> xs = instances(scene, layouts, poses)          # a batch of SceneInstance
  >>> out = search.batch_search(space, critic, predict, params, xs, goals, keys, cfg=scfg,
  ...                           restarts=4)
  >>> layouts_cf, poses_cf = project_batch(space, xs, out.z)
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from cgen_jax.scenes import render as rd
from cgen_jax.scenes.husky import controller as mpc
from cgen_jax.scenes.husky import sim as hk


@dataclasses.dataclass(frozen=True)
class SceneSpaceConfig:
    """What the scene search may change, its bounds, its relaxation and its prices.

    Attributes:
      cones, barriers: cones / barriers may be added and removed (presence searched).
      moves: obstacles may move (within the bands below); barrier_turn: barriers may turn.
      pose_xy, pose_yaw: the robot's start may shift (robot frame) / turn.
      cone_band_m: a cone's centre stays within this of its slot, along the walkway ...
      cone_lateral_m: ... and within this of the walkway's centre-line.
      barrier_band_m: a barrier's centre along the walkway from its slot.
      barrier_lateral_m: (inner, outer) distance of a barrier's centre from the centre-line,
        on its own side (the side of the original's, or its draw's for an empty slot).
      barrier_turn_deg: a barrier's yaw within this of perpendicular to the walkway.
      pose_xy_m, pose_yaw_deg: bounds of the robot's shift (each axis) and turn.
      logit0: presence logit of a present (+) / absent (−) obstacle at the start.
      softness: (start, end) edge softness in pixels, annealed geometrically ...
      anneal_frac: ... reaching the end at this fraction of the steps.
      price_obstacle: price of each obstacle added or removed.
      price_move_m: price a metre an obstacle present before and after moved.
      price_turn_rad: price a radian a kept barrier turned.
      price_pose_m: price a metre the robot moved; price_pose_deg: a degree it turned.
      price_plausible_m: price a metre of footprint off the walkway, of overlap, of an
        obstacle closer to the robot than ``clearance_m`` (and a whole unit for two
        obstacles in one slot, by their presences' product).
      clearance_m: the gap an obstacle keeps from the robot's footprint; walkway_tol_m: how
        far a footprint may reach past the walkway's edge (the drawn decks' barriers reach
        0.01 m past the railing's foot).
      lookahead_s: the goal's points (seconds ahead) from which the deck is seen again: the
        controller, placed there heading along the goal, should predict the goal's
        continuation (``goal_terms``); () for the paper's single view.
      lookahead_weight: the weight of those views' L_p, relative to the first view's.
      price_path_m: price a metre the robot's footprint, placed on the goal's points, is off
        the walkway or within ``clearance_m`` of an obstacle (0: not priced).
      start_edits: the most obstacle edits (add / remove / move) a random start draws.
      start_turn_deg: the spread of a random start's robot turn (uniform, within the bound).
    """

    cones: bool = True
    barriers: bool = True
    moves: bool = True
    barrier_turn: bool = True
    pose_xy: bool = True
    pose_yaw: bool = True
    cone_band_m: float = 1.5
    cone_lateral_m: float = 1.2
    barrier_band_m: float = 1.2
    barrier_lateral_m: tuple[float, float] = (0.45, 0.8)
    barrier_turn_deg: float = 45.0
    pose_xy_m: float = 0.5
    pose_yaw_deg: float = 45.0
    logit0: float = 4.0
    softness: tuple[float, float] = (2.0, 0.05)
    anneal_frac: float = 0.75
    price_obstacle: float = 0.01
    price_move_m: float = 0.01
    price_turn_rad: float = 0.005
    price_pose_m: float = 0.02
    price_pose_deg: float = 0.0005
    price_plausible_m: float = 1.0
    clearance_m: float = 0.1
    walkway_tol_m: float = 0.05
    lookahead_s: tuple[int, ...] = ()
    lookahead_weight: float = 1.0
    price_path_m: float = 1.0
    start_edits: int = 3
    start_turn_deg: float = 30.0

    def __post_init__(self):
        lo, hi = self.barrier_lateral_m
        if not 0 <= lo < hi:
            raise ValueError(f"barrier_lateral_m must be (inner, outer) with 0 <= inner < "
                             f"outer, got {self.barrier_lateral_m}")
        for f in ("cone_band_m", "cone_lateral_m", "barrier_band_m", "barrier_turn_deg",
                  "pose_xy_m", "pose_yaw_deg", "logit0", "anneal_frac"):
            if not getattr(self, f) > 0:
                raise ValueError(f"{f} must be > 0, got {getattr(self, f)}")
        s0, s1 = self.softness
        if not (s0 >= s1 >= 0):
            raise ValueError(f"softness must be (start, end) with start >= end >= 0, got "
                             f"{self.softness}")
        for f in ("price_obstacle", "price_move_m", "price_turn_rad", "price_pose_m",
                  "price_pose_deg", "price_plausible_m", "clearance_m", "walkway_tol_m"):
            if not getattr(self, f) >= 0:
                raise ValueError(f"{f} must be >= 0, got {getattr(self, f)}")
        if any(not 1 <= k <= 4 for k in self.lookahead_s) or self.lookahead_weight < 0:
            raise ValueError(f"lookahead_s must be goal points in 1..4 s and lookahead_weight "
                             f">= 0, got {self.lookahead_s}, {self.lookahead_weight}")
        if self.price_path_m < 0:
            raise ValueError(f"price_path_m must be >= 0, got {self.price_path_m}")
        if self.start_edits < 0 or self.start_turn_deg < 0:
            raise ValueError("start_edits and start_turn_deg must be >= 0")

    @property
    def environment_only(self) -> "SceneSpaceConfig":
        """The same space with the robot's pose fixed: obstacle edits alone."""
        return dataclasses.replace(self, pose_xy=False, pose_yaw=False)


# ----------------------------------------------------------------------------- pytrees
@struct.dataclass
class DeckVars:
    """The search variable: unconstrained arrays (S slots).

    Attributes:
      cone_logit, barrier_logit: [S] presence logits.
      cone_u, barrier_u: [S, 2] (along, lateral) pre-tanh coordinates in the slot's band.
      barrier_turn: [S] pre-tanh yaw about perpendicular; pose_u: [3] pre-tanh (x, y, yaw)
        offset of the robot.
    """

    cone_logit: jax.Array
    barrier_logit: jax.Array
    cone_u: jax.Array
    barrier_u: jax.Array
    barrier_turn: jax.Array
    pose_u: jax.Array


@struct.dataclass
class SceneInstance:
    """One search instance: the original frame and what the deck decodes from.

    Attributes:
      image: [H, W, 3] the original egocentric frame (the exact render of ``layout`` at
        ``pose``).
      layout: the original ``husky.Layout``; pose: [3] the robot's (x, y, yaw).
      vars0: the original deck as ``DeckVars`` (``to_vars``).
      side: [S] +1 / -1, the side of the walkway each slot's barrier stays on.
    """

    image: jax.Array
    layout: hk.Layout
    pose: jax.Array
    vars0: DeckVars
    side: jax.Array


@struct.dataclass
class Deck:
    """A decoded deck: obstacles with presences (float, soft or 0 / 1) and the robot's pose."""

    cone_xy: jax.Array
    cone_p: jax.Array
    barrier_xy: jax.Array
    barrier_yaw: jax.Array
    barrier_p: jax.Array
    pose: jax.Array

    def layout(self) -> hk.Layout:
        """As a ``husky.Layout`` whose masks are the presences (opacities when soft)."""
        return hk.Layout(self.cone_xy, self.cone_p, self.barrier_xy, self.barrier_yaw,
                         self.barrier_p)


# ----------------------------------------------------------------------------- slot geometry
def _slot_frames(cfg: hk.HuskyConfig) -> dict:
    """Per slot: arc length ``s0``, the side's start point ``a``, direction ``u`` and outward
    normal ``n`` (NumPy, [S] / [S, 2])."""
    s0 = hk.slot_arclengths(cfg)
    starts = hk.side_starts(cfg)
    c = hk.corners(cfg)
    side = np.clip(np.searchsorted(starts, s0, side="right") - 1, 0, 3)
    a, b = c[side], c[(side + 1) % 4]
    u = (b - a) / np.linalg.norm(b - a, axis=-1, keepdims=True)
    n = np.stack([-u[:, 1], u[:, 0]], -1)
    return {"s0": s0, "start": starts[side], "a": a, "u": u, "n": n,
            "heading": np.arctan2(u[:, 1], u[:, 0])}


def _atanh_unit(v):
    return jnp.arctanh(jnp.clip(v, -0.99, 0.99))


def _wrap_half_turn(a):
    """Angles to [-π/2, π/2): a barrier is the same turned by π."""
    return jnp.mod(a + jnp.pi / 2, jnp.pi) - jnp.pi / 2


CLOSED_LOOP_S = 5.0  # the closed-loop drive: as long as the goal's five waypoints (1 s apart)


class SceneSpace:
    """The Husky deck as a ``search`` space (hashable by identity: build it once per run).

    Args:
      scene: the ``husky.HuskyScene`` the decks belong to.
      cfg: ``SceneSpaceConfig``.
    """

    uses_critic = False  # the critic is reported, the scene's prices take its place
    has_hard = True

    def __init__(self, scene: hk.HuskyScene, cfg: SceneSpaceConfig = SceneSpaceConfig()):
        self.scene, self.cfg = scene, cfg
        f = _slot_frames(scene.cfg)
        self.n_slots = len(f["s0"])
        self._frames = {k: jnp.asarray(v, jnp.float32) for k, v in f.items()}
        hx, hy = scene.cfg.deck_half_m
        w = scene.cfg.walkway_m
        self._deck_half = jnp.asarray([hx, hy], jnp.float32)
        self._equipment_half = jnp.asarray([hx - w, hy - w], jnp.float32)

    def __repr__(self):
        return f"SceneSpace({self.cfg})"

    # ------------------------------------------------------------------ coordinates
    def _xy(self, along, lateral):
        f = self._frames
        return f["a"] + (along - f["start"])[:, None] * f["u"] + lateral[:, None] * f["n"]

    def _along_lateral(self, xy):
        f = self._frames
        rel = xy - f["a"]
        return f["start"] + jnp.sum(rel * f["u"], -1), jnp.sum(rel * f["n"], -1)

    def _bounds(self, side):
        """(centre, half-range) of cone along / lateral, barrier along / lateral / turn."""
        c = self.cfg
        s0 = self._frames["s0"]
        lo, hi = c.barrier_lateral_m
        return {"cone_along": (s0, c.cone_band_m), "cone_lateral": (0.0, c.cone_lateral_m),
                "barrier_along": (s0, c.barrier_band_m),
                "barrier_lateral": (side * (lo + hi) / 2, (hi - lo) / 2),
                "turn": (0.0, np.deg2rad(c.barrier_turn_deg))}

    def to_vars(self, layout: hk.Layout, side) -> DeckVars:
        """The ``DeckVars`` of a (hard) layout: its obstacles clipped into the bounds (an
        empty slot's obstacle starts where the layout's padding puts it, clipped likewise)."""
        b = self._bounds(side)
        unit = lambda v, k: _atanh_unit((v - b[k][0]) / b[k][1])  # noqa: E731
        ca, cl = self._along_lateral(layout.cone_xy)
        ba, bl = self._along_lateral(layout.barrier_xy)
        turn = _wrap_half_turn(layout.barrier_yaw - self._frames["heading"] - jnp.pi / 2)
        logit = lambda m: self.cfg.logit0 * (2.0 * jnp.asarray(m, jnp.float32) - 1.0)  # noqa
        return DeckVars(logit(layout.cone_mask), logit(layout.barrier_mask),
                        jnp.stack([unit(ca, "cone_along"), unit(cl, "cone_lateral")], -1),
                        jnp.stack([unit(ba, "barrier_along"), unit(bl, "barrier_lateral")],
                                  -1),
                        unit(turn, "turn"), jnp.zeros((3,), jnp.float32))

    def instance(self, layout: hk.Layout, pose) -> SceneInstance:
        """The search instance of one deck seen from ``pose`` (pure; vmap it)."""
        pose = jnp.asarray(pose, jnp.float32)
        _, bl = self._along_lateral(layout.barrier_xy)
        side = jnp.where(bl < 0, -1.0, 1.0)
        image = self.scene.render_pose(layout, pose)
        return SceneInstance(image, layout, pose, self.to_vars(layout, side), side)

    # ------------------------------------------------------------------ decoding
    def _effective(self, z: DeckVars, z0: DeckVars) -> DeckVars:
        """``z`` with the parts the config keeps fixed taken from ``z0``."""
        c = self.cfg
        pick = lambda on, a, b: a if on else b  # noqa: E731
        pose = jnp.stack([pick(c.pose_xy, z.pose_u[0], z0.pose_u[0]),
                          pick(c.pose_xy, z.pose_u[1], z0.pose_u[1]),
                          pick(c.pose_yaw, z.pose_u[2], z0.pose_u[2])])
        return DeckVars(pick(c.cones, z.cone_logit, z0.cone_logit),
                        pick(c.barriers, z.barrier_logit, z0.barrier_logit),
                        pick(c.moves, z.cone_u, z0.cone_u), pick(c.moves, z.barrier_u,
                                                                  z0.barrier_u),
                        pick(c.barrier_turn, z.barrier_turn, z0.barrier_turn), pose)

    def deck(self, x: SceneInstance, z: DeckVars, hard: bool = False) -> Deck:
        """The deck ``z`` stands for (``hard``: presence > ½, one obstacle a slot)."""
        z = self._effective(z, x.vars0)
        b = self._bounds(x.side)
        val = lambda u, k: b[k][0] + b[k][1] * jnp.tanh(u)  # noqa: E731
        cone_xy = self._xy(val(z.cone_u[:, 0], "cone_along"), val(z.cone_u[:, 1],
                                                                  "cone_lateral"))
        bar_xy = self._xy(val(z.barrier_u[:, 0], "barrier_along"),
                          val(z.barrier_u[:, 1], "barrier_lateral"))
        bar_yaw = self._frames["heading"] + jnp.pi / 2 + val(z.barrier_turn, "turn")
        pc, pb = jax.nn.sigmoid(z.cone_logit), jax.nn.sigmoid(z.barrier_logit)
        if hard:
            pc, pb = (((pc > 0.5) & (pc >= pb)).astype(jnp.float32),
                      ((pb > 0.5) & (pb > pc)).astype(jnp.float32))
        c = self.cfg
        bounds = jnp.asarray([c.pose_xy_m, c.pose_xy_m, np.deg2rad(c.pose_yaw_deg)],
                             jnp.float32)
        off = bounds * jnp.tanh(z.pose_u)
        p0 = x.pose
        cs, sn = jnp.cos(p0[2]), jnp.sin(p0[2])
        pose = jnp.stack([p0[0] + cs * off[0] - sn * off[1], p0[1] + sn * off[0] + cs * off[1],
                          p0[2] + off[2]])
        return Deck(cone_xy, pc, bar_xy, bar_yaw, pb, pose)

    def softness(self, frac):
        """The edge softness (pixels) at search progress ``frac`` in [0, 1]."""
        s0, s1 = self.cfg.softness
        if s0 == s1:
            return s0
        t = jnp.clip(jnp.asarray(frac, jnp.float32) / self.cfg.anneal_frac, 0.0, 1.0)
        if s1 == 0:
            return s0 * (1.0 - t)
        return s0 * (s1 / s0) ** t

    def draw(self, deck: Deck, softness=0.0) -> jax.Array:
        return self.scene.render_pose(deck.layout(), deck.pose, softness=softness)

    # ------------------------------------------------------------------ the search space API
    def image(self, x: SceneInstance):
        return x.image

    def check(self, xs: SceneInstance) -> None:
        """One-line ``ValueError`` unless ``xs`` is a batch of this space's instances."""
        if not isinstance(xs, SceneInstance):
            raise ValueError(f"the scene space searches SceneInstance batches (husky_space."
                             f"instances), got {type(xs).__name__}")
        n = np.shape(xs.pose)
        if len(n) != 2 or n[1] != 3 or np.shape(xs.layout.cone_xy)[1:] != (self.n_slots, 2):
            raise ValueError(f"instances must have poses [B, 3] and layouts of {self.n_slots} "
                             f"slots, got poses {n}, cones {np.shape(xs.layout.cone_xy)}")
        if not np.all(np.isfinite(np.asarray(xs.pose))):
            raise ValueError("instance poses contain NaN or inf")

    def start(self, gen, x: SceneInstance, key, jitter, cfg):
        """z0: the original deck, or (``jitter`` 1) a random local edit of it."""
        z0 = x.vars0
        z_rand = random_edit(self, x, key)
        return _where(jitter > 0, z_rand, z0), None

    def render(self, gen, x: SceneInstance, z: DeckVars, aux, frac, cfg, hard: bool = False):
        if hard:
            return self.draw(self.deck(x, z, hard=True))
        return self.draw(self.deck(x, z), self.softness(frac))

    def price(self, gen, x: SceneInstance, z: DeckVars, aux, frac, hard: bool = False):
        d = self.deck(x, z, hard)
        return plausibility(self, d) + edit_price(self, x, d, hard)

    def goal_terms(self, net_p, gen, x: SceneInstance, z: DeckVars, goal, frac, cfg,
                   hard: bool = False):
        """What the goal asks of the deck beyond the first view, added to the objective:
        γ · ``lookahead_weight`` · the mean L_p of the views from the goal's points at
        ``lookahead_s`` (the robot there, heading along the goal; its target the goal's
        continuation, the same ray in that robot's frame), and the path price (the robot's
        footprint on the goal's five points off the walkway or near an obstacle)."""
        c = self.cfg
        d = self.deck(x, z, hard)
        g = jnp.reshape(goal, (5, 2))
        heading = jnp.arctan2(g[0, 1], g[0, 0])
        poses = jax.vmap(lambda p: _compose(d.pose, p, heading))(g)  # [5, 3] world
        out = jnp.float32(0.0)
        if c.price_path_m > 0:
            out = out + c.price_path_m * jnp.sum(jax.vmap(
                lambda p: _robot_clearance(self, d, p))(poses))
        if c.lookahead_s and c.lookahead_weight > 0:
            target = jnp.stack([jnp.linalg.norm(g, axis=-1), jnp.zeros(5)], -1).reshape(-1)
            soft = 0.0 if hard else self.softness(frac)
            lay = d.layout()
            views = [self.scene.render_pose(lay, poses[k - 1], softness=soft)
                     for k in c.lookahead_s]
            l_v = jnp.mean(jnp.stack([losses_d_p(net_p(v), target, cfg.p_unit)
                                      for v in views]))
            out = out + cfg.gamma * c.lookahead_weight * l_v
        return out

    @property
    def closed_loop_passes(self) -> int:
        """Controller passes of one ``closed_loop_points`` drive: one a control step."""
        return int(round(CLOSED_LOOP_S / self.scene.cfg.control_dt_s))

    def closed_loop_points(self, policy, deck: Deck, softness=0.0) -> jax.Array:
        """The controller's positions [5, 2] at +1 .. +5 s, in the deck's start robot frame,
        driven on ``deck`` by ``scenes.husky.controller.kinematic_rollout``."""
        path = mpc.kinematic_rollout(self.scene, policy, mpc.MPCConfig(horizon_s=CLOSED_LOOP_S),
                                     deck.layout(), deck.pose, softness=softness)
        per_s = int(round(1.0 / self.scene.cfg.control_dt_s))
        return _world_to_robot(deck.pose, path[per_s::per_s, :2][:5])


def closed_loop_score(space: SceneSpace, critic, predict, params, cfg, x: SceneInstance, goal,
                      aux, z: DeckVars) -> jax.Array:
    """A random draw scored by the closed loop (``search.random_search``'s ``score``; the
    screened baseline): the projected deck's kinematic drive (``closed_loop_points``, exact
    render) and its mean waypoint error to the goal [5, 2] in metres; inf where the deck pays
    a plausibility price. Costs one controller pass a control step of the 5 s drive."""
    del critic, cfg, aux
    policy = lambda im: predict(params.predictor, im[None])[0]  # noqa: E731
    d = space.deck(x, z, hard=True)
    err = jnp.linalg.norm(space.closed_loop_points(policy, d) - jnp.reshape(goal, (5, 2)),
                          axis=-1).mean()
    return jnp.where(plausibility(space, d) > 1e-6, jnp.inf, err)


def _where(c, a, b):
    return jax.tree.map(lambda u, v: jnp.where(c, u, v), a, b)


def _compose(pose, local, heading):
    """The world pose of a robot-frame point ``local`` [2] with robot-frame ``heading``."""
    cs, sn = jnp.cos(pose[2]), jnp.sin(pose[2])
    return jnp.stack([pose[0] + cs * local[0] - sn * local[1],
                      pose[1] + sn * local[0] + cs * local[1], pose[2] + heading])


def losses_d_p(pred, target, unit):
    return jnp.mean((jnp.reshape(pred, (-1,)) / unit - target / unit) ** 2)


# ----------------------------------------------------------------------------- prices
def _sd_walkway(space: SceneSpace, p):
    """Signed distance of points [..., 2] to the walkway (the deck less the equipment)."""
    zero = jnp.zeros(p.shape[:-1], jnp.float32)
    deck = rd.signed_distance(p, jnp.zeros(2), space._deck_half, zero, zero)
    equipment = rd.signed_distance(p, jnp.zeros(2), space._equipment_half, zero, zero)
    return jnp.maximum(deck, -equipment)


def _discs(space: SceneSpace, deck: Deck):
    """Every obstacle as discs: (centres [S, K, 2], radii [S, K]) for cones (K = 1 used) and
    barriers (K = 5 along the long axis: the rectangle as a capsule)."""
    cfg = space.scene.cfg
    hx, hy = cfg.barrier_half_m
    t = jnp.linspace(-1.0, 1.0, 5) * (hx - hy)
    axis = jnp.stack([jnp.cos(deck.barrier_yaw), jnp.sin(deck.barrier_yaw)], -1)  # [S, 2]
    bar = deck.barrier_xy[:, None] + t[None, :, None] * axis[:, None]
    return (deck.cone_xy[:, None], jnp.full(deck.cone_p.shape + (1,), cfg.cone_radius_m),
            bar, jnp.full(deck.barrier_p.shape + (5,), hy))


def _flat_discs(space: SceneSpace, deck: Deck):
    """``_discs`` flattened: centres [K, 2], radii [K] and each disc's presence [K], the cones'
    discs first, then the barriers' (five each, slot-major)."""
    cc, cr, bc, br = _discs(space, deck)
    return (jnp.concatenate([cc.reshape(-1, 2), bc.reshape(-1, 2)]),
            jnp.concatenate([cr.reshape(-1), br.reshape(-1)]),
            jnp.concatenate([jnp.repeat(deck.cone_p, cc.shape[1]),
                             jnp.repeat(deck.barrier_p, bc.shape[1])]))


def plausibility(space: SceneSpace, deck: Deck) -> jax.Array:
    """The plausibility price of a deck (0 for every deck the scene draws): footprints off the
    walkway, overlaps between obstacles of different slots, two obstacles in one slot,
    obstacles within ``clearance_m`` of the robot, the robot off the walkway; metres weighted
    by the presences."""
    c = space.cfg
    centres, radii, p = _flat_discs(space, deck)
    s = space.n_slots
    slot = jnp.concatenate([jnp.arange(s), jnp.repeat(jnp.arange(s), 5)])
    relu = jax.nn.relu
    off = jnp.sum(p * relu(_sd_walkway(space, centres) + radii - c.walkway_tol_m))
    gap = jnp.sqrt(jnp.sum((centres[:, None] - centres[None]) ** 2, -1) + 1e-12)
    other = slot[:, None] != slot[None]  # one slot's pair is priced by `one_a_slot`
    overlap = 0.5 * jnp.sum(jnp.where(other, p[:, None] * p[None] * relu(
        radii[:, None] + radii[None] - gap), 0.0))
    one_a_slot = jnp.sum(deck.cone_p * deck.barrier_p)
    robot = _robot_clearance(space, deck, deck.pose)
    return c.price_plausible_m * (off + overlap + robot) + one_a_slot


def _robot_clearance(space: SceneSpace, deck: Deck, pose) -> jax.Array:
    """Metres by which obstacles (presence-weighted) come within ``clearance_m`` of the
    robot's footprint at ``pose``, plus those of its outline off the walkway."""
    c = space.cfg
    rx, ry = space.scene.cfg.robot_half_m
    centres, radii, p = _flat_discs(space, deck)
    zero = jnp.zeros(centres.shape[:-1], jnp.float32)
    sd_robot = rd.signed_distance(centres, pose[:2], jnp.asarray([rx, ry]), zero + pose[2],
                                  zero)
    on_robot = jnp.sum(p * jax.nn.relu(c.clearance_m + radii - sd_robot))
    outline = _robot_outline(space.scene.cfg, pose)
    return on_robot + jnp.sum(jax.nn.relu(_sd_walkway(space, outline) + c.clearance_m))


def _robot_outline(cfg: hk.HuskyConfig, pose):
    """Eight points of the robot's footprint (corners and edge midpoints), world frame."""
    rx, ry = cfg.robot_half_m
    local = jnp.asarray([[rx, ry], [rx, -ry], [-rx, ry], [-rx, -ry], [rx, 0], [-rx, 0],
                         [0, ry], [0, -ry]], jnp.float32)
    cs, sn = jnp.cos(pose[2]), jnp.sin(pose[2])
    rot = jnp.stack([jnp.stack([cs, -sn]), jnp.stack([sn, cs])])
    return pose[:2] + local @ rot.T


def edit_parts(space: SceneSpace, x: SceneInstance, deck: Deck, hard: bool = False) -> dict:
    """The edit in scene units: obstacles added / removed (presence changes against the
    start: the original's masks, or the start's soft presences), metres moved and radians
    turned by obstacles present before and after, the robot's shift (m) and turn (deg)."""
    d0 = space.deck(x, x.vars0, hard)
    m_c = jnp.asarray(x.layout.cone_mask, jnp.float32)
    m_b = jnp.asarray(x.layout.barrier_mask, jnp.float32)
    dist = lambda a, b: jnp.sqrt(jnp.sum((a - b) ** 2, -1) + 1e-12)  # noqa: E731
    added = jnp.sum(jax.nn.relu(deck.cone_p - d0.cone_p)) + jnp.sum(
        jax.nn.relu(deck.barrier_p - d0.barrier_p))
    removed = jnp.sum(jax.nn.relu(d0.cone_p - deck.cone_p)) + jnp.sum(
        jax.nn.relu(d0.barrier_p - deck.barrier_p))
    moved_m = (jnp.sum(m_c * deck.cone_p * dist(deck.cone_xy, x.layout.cone_xy))
               + jnp.sum(m_b * deck.barrier_p * dist(deck.barrier_xy, x.layout.barrier_xy)))
    turned = jnp.sum(m_b * deck.barrier_p * jnp.abs(_wrap_half_turn(
        deck.barrier_yaw - x.layout.barrier_yaw)))
    shift = dist(deck.pose[:2], x.pose[:2])
    turn_deg = jnp.rad2deg(jnp.abs(deck.pose[2] - x.pose[2]))
    return {"added": added, "removed": removed, "moved_m": moved_m, "turned_rad": turned,
            "robot_shift_m": shift, "robot_turn_deg": turn_deg}


def edit_price(space: SceneSpace, x: SceneInstance, deck: Deck, hard: bool = False):
    c = space.cfg
    e = edit_parts(space, x, deck, hard)
    return (c.price_obstacle * (e["added"] + e["removed"]) + c.price_move_m * e["moved_m"]
            + c.price_turn_rad * e["turned_rad"] + c.price_pose_m * e["robot_shift_m"]
            + c.price_pose_deg * e["robot_turn_deg"])


# ----------------------------------------------------------------------------- random edits
def random_edit(space: SceneSpace, x: SceneInstance, key, n_edits: int | None = None
                ) -> DeckVars:
    """A random local edit of the original deck (pure; the random baseline's proposal and a
    restart's start): up to ``start_edits`` obstacle edits on slots within view (each adds an
    obstacle to an empty slot, removes one, or moves one anywhere in its band), and a uniform
    robot turn within ``start_turn_deg`` and a shift within the bounds, the parts the config
    switches off left as they are."""
    c = space.cfg
    s = space.n_slots
    n_edits = c.start_edits if n_edits is None else n_edits
    k_n, k_slot, k_kind, k_move, k_turn, k_pose = jax.random.split(key, 6)
    z0 = x.vars0
    rel = _world_to_robot(x.pose, jnp.concatenate([x.layout.cone_xy, x.layout.barrier_xy]))
    reach = space.scene.cfg.view_m / 2 + c.cone_band_m
    near = jnp.all(jnp.abs(rel) <= reach, -1).reshape(2, s).any(0)  # [S]
    n = jax.random.randint(k_n, (), 1, max(n_edits, 1) + 1) if n_edits else 0
    # distinct slots, nearest-to-view first among random scores
    score = jax.random.uniform(k_slot, (s,)) + jnp.where(near, 0.0, 2.0)
    rank = jnp.argsort(jnp.argsort(score))
    edit = rank < n
    present_c = z0.cone_logit > 0
    present_b = z0.barrier_logit > 0
    kind = jax.random.randint(k_kind, (s,), 0, 3)  # 0 add/remove a cone, 1 barrier, 2 move
    if not c.barriers:
        kind = jnp.where(kind == 1, 0, kind)
    if not c.cones:
        kind = jnp.where(kind == 0, 1, kind)
    if not c.moves:
        kind = jnp.where(kind == 2, 0 if c.cones else 1, kind)
    L = c.logit0
    # Toggling a cone in a slot with a barrier removes the barrier (one obstacle a slot).
    flip_c = edit & (kind == 0)
    flip_b = edit & (kind == 1)
    cone_logit = jnp.where(flip_c, jnp.where(present_c, -L, L), z0.cone_logit)
    bar_logit = jnp.where(flip_c & ~present_c, -L, z0.barrier_logit)
    bar_logit = jnp.where(flip_b, jnp.where(present_b, -L, L), bar_logit)
    cone_logit = jnp.where(flip_b & ~present_b, -L, cone_logit)
    new_u = jax.random.uniform(k_move, (2, s, 2), minval=-2.0, maxval=2.0)
    move = edit & ((kind == 2) | flip_c | flip_b)  # a new obstacle lands anywhere in its band
    cone_u = jnp.where(move[:, None], new_u[0], z0.cone_u)
    bar_u = jnp.where(move[:, None], new_u[1], z0.barrier_u)
    turn = jnp.where(move, jax.random.uniform(k_turn, (s,), minval=-1.5, maxval=1.5),
                     z0.barrier_turn)
    frac = min(c.start_turn_deg / c.pose_yaw_deg, 0.99)
    yaw_u = jnp.arctanh(jax.random.uniform(k_pose, (), minval=-frac, maxval=frac))
    xy_u = jax.random.uniform(jax.random.fold_in(k_pose, 1), (2,), minval=-0.5, maxval=0.5)
    pose_u = jnp.concatenate([xy_u, yaw_u[None]])
    return DeckVars(cone_logit, bar_logit, cone_u, bar_u, turn, pose_u)


def _world_to_robot(pose, pts):
    cs, sn = jnp.cos(pose[2]), jnp.sin(pose[2])
    d = pts - pose[:2]
    return jnp.stack([cs * d[..., 0] + sn * d[..., 1], -sn * d[..., 0] + cs * d[..., 1]], -1)


# ----------------------------------------------------------------------------- batches
@functools.partial(jax.jit, static_argnums=0)
def instances(space: SceneSpace, layouts: hk.Layout, poses) -> SceneInstance:
    """``space.instance`` over a batch of layouts [B, ...] and poses [B, 3]."""
    return jax.vmap(space.instance)(layouts, jnp.asarray(poses, jnp.float32))


@functools.partial(jax.jit, static_argnums=0)
def project_batch(space: SceneSpace, xs: SceneInstance, z: DeckVars) -> dict:
    """The projected decks of a batch: {"layout" (bool masks), "pose" [B, 3], "image" (the
    exact render), the edit's parts (``edit_parts``, hard), "plausibility" (the price, 0 for a
    clean deck)}."""
    def one(x, zz):
        d = space.deck(x, zz, hard=True)
        lay = hk.Layout(d.cone_xy, d.cone_p > 0.5, d.barrier_xy, d.barrier_yaw,
                        d.barrier_p > 0.5)
        return {"layout": lay, "pose": d.pose, "image": space.draw(d),
                "plausibility": plausibility(space, d), **edit_parts(space, x, d, True)}
    return jax.vmap(one)(xs, z)


MOVED_MIN_M = 0.35  # an obstacle present before and after counts as moved past this


def moved_count(layout0: hk.Layout, layout1: hk.Layout, min_m: float = MOVED_MIN_M
                ) -> np.ndarray:
    """Obstacles present in both decks that moved more than ``min_m`` (or a barrier turned by
    more than 10°), per deck [B]."""
    l0, l1 = jax.tree.map(np.asarray, layout0), jax.tree.map(np.asarray, layout1)
    cone = l0.cone_mask & l1.cone_mask & (np.linalg.norm(l0.cone_xy - l1.cone_xy, axis=-1)
                                          > min_m)
    turn = np.abs(np.asarray(_wrap_half_turn(l0.barrier_yaw - l1.barrier_yaw)))
    bar = l0.barrier_mask & l1.barrier_mask & (
        (np.linalg.norm(l0.barrier_xy - l1.barrier_xy, axis=-1) > min_m) | (turn > np.deg2rad(
            10)))
    return cone.sum(-1) + bar.sum(-1)


# ----------------------------------------------------------------------------- exact checks
def _rect_corners(xy, half, yaw) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    local = np.array([[1, 1], [1, -1], [-1, 1], [-1, -1]], np.float64) * half
    return xy + local @ np.array([[c, s], [-s, c]])


def _rects_overlap(a, ha, ya, b, hb, yb, slack: float = 0.0) -> bool:
    """Separating axes: do two rectangles (centre, half sizes, yaw) overlap by more than
    ``slack``?"""
    axes = [np.array([np.cos(t), np.sin(t)]) for t in (ya, ya + np.pi / 2, yb, yb + np.pi / 2)]
    ua = np.array([[np.cos(ya), np.sin(ya)], [-np.sin(ya), np.cos(ya)]])
    ub = np.array([[np.cos(yb), np.sin(yb)], [-np.sin(yb), np.cos(yb)]])
    gap = np.asarray(b, np.float64) - np.asarray(a, np.float64)
    sep = [abs(gap @ u) - (np.asarray(ha) @ np.abs(ua @ u) + np.asarray(hb) @ np.abs(ub @ u))
           for u in axes]
    return max(sep) < -slack


def _sd_walkway_np(cfg: hk.HuskyConfig, p) -> np.ndarray:
    hx, hy = cfg.deck_half_m
    w = cfg.walkway_m

    def sd_box(q, half):
        e = np.abs(q) - half
        return np.linalg.norm(np.maximum(e, 0), axis=-1) + np.minimum(e.max(-1), 0)

    p = np.asarray(p, np.float64)
    return np.maximum(sd_box(p, np.array([hx, hy])), -sd_box(p, np.array([hx - w, hy - w])))


def check_deck(scene_cfg: hk.HuskyConfig, layout: hk.Layout, pose, *,
               walkway_tol_m: float = 0.05) -> str:
    """The exact test of one hard deck and robot pose: "" when MJX can build it as a deck the
    scene could hold, else the first reason it cannot. Tested: at most one obstacle a slot;
    every footprint (cone discs, barrier rectangles, the robot's rectangle) on the walkway
    within ``walkway_tol_m``; no two obstacles overlapping (``scenes.husky.verify.overlapping``); no
    obstacle on the robot; finite numbers."""
    from cgen_jax.scenes.husky.verify import overlapping  # verify_husky imports scene modules only

    lay = jax.tree.map(np.asarray, layout)
    pose = np.asarray(pose, np.float64)
    if not (np.all(np.isfinite(pose)) and np.all(np.isfinite(lay.cone_xy))
            and np.all(np.isfinite(lay.barrier_xy)) and np.all(np.isfinite(lay.barrier_yaw))):
        return "non-finite positions"
    if np.any(lay.cone_mask & lay.barrier_mask):
        return "two obstacles in one slot"
    cones = lay.cone_xy[lay.cone_mask]
    bars = np.concatenate([lay.barrier_xy, lay.barrier_yaw[:, None]], -1)[lay.barrier_mask]
    r = scene_cfg.cone_radius_m
    half = np.asarray(scene_cfg.barrier_half_m)
    if len(cones) and np.max(_sd_walkway_np(scene_cfg, cones) + r) > walkway_tol_m:
        return "a cone off the walkway"
    for b in bars:
        if np.max(_sd_walkway_np(scene_cfg, _rect_corners(b[:2], half, b[2]))) > walkway_tol_m:
            return "a barrier off the walkway"
    rh = np.asarray(scene_cfg.robot_half_m)
    if np.max(_sd_walkway_np(scene_cfg, _rect_corners(pose[:2], rh, pose[2]))) > walkway_tol_m:
        return "the robot off the walkway"
    # The walkway is not convex: an equipment corner can poke into a rectangle's side while
    # the rectangle's own corners stay on the walkway.
    hx, hy = scene_cfg.deck_half_m
    w = scene_cfg.walkway_m
    kinks = np.array([[sx * (hx - w), sy * (hy - w)] for sx in (-1, 1) for sy in (-1, 1)])
    for what, xy, h, yaw in [("a barrier", b[:2], half, b[2]) for b in bars] + [
            ("the robot", pose[:2], rh, pose[2])]:
        local = (kinks - xy) @ np.array([[np.cos(yaw), -np.sin(yaw)],
                                         [np.sin(yaw), np.cos(yaw)]])
        if np.any(np.all(np.abs(local) < h - walkway_tol_m, axis=-1)):
            return f"{what} off the walkway (on the equipment)"
    reason = overlapping(scene_cfg, cones, bars)
    if reason:
        return reason
    local = (cones - pose[:2]) @ np.array([[np.cos(pose[2]), -np.sin(pose[2])],
                                           [np.sin(pose[2]), np.cos(pose[2])]])
    if len(cones) and np.min(np.linalg.norm(local - np.clip(local, -rh, rh), axis=-1)) < r:
        return "a cone on the robot"
    if any(_rects_overlap(pose[:2], rh, pose[2], b[:2], half, b[2]) for b in bars):
        return "a barrier on the robot"
    return ""


def check_decks(scene_cfg: hk.HuskyConfig, layouts: hk.Layout, poses, **kw) -> list[str]:
    """``check_deck`` over a batch."""
    lay = jax.tree.map(np.asarray, layouts)
    poses = np.asarray(poses)
    return [check_deck(scene_cfg, jax.tree.map(lambda a, i=i: a[i], lay), poses[i], **kw)
            for i in range(len(poses))]


def layout_from_mjx(scene: hk.HuskyScene, data) -> tuple[hk.Layout, jax.Array]:
    """The deck and robot pose MJX holds in ``data`` (mocap bodies below the deck: absent), to
    check that a built deck is the searched one."""
    pos = data.mocap_pos.reshape(scene.n_slots, 2, 3)
    quat = data.mocap_quat.reshape(scene.n_slots, 2, 4)
    yaw = 2.0 * jnp.arctan2(quat[:, 1, 3], quat[:, 1, 0])
    lay = hk.Layout(pos[:, 0, :2], pos[:, 0, 2] > -1.0, pos[:, 1, :2], yaw, pos[:, 1, 2] > -1.0)
    return lay, data.qpos[:3]
