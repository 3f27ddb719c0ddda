"""The Husky scene: a skid-steer robot on the walkways of an oil-platform deck, in MuJoCo MJX.

The deck is a rectangle whose centre is taken by process equipment; the robot drives on the
walkways around it (railings outside, equipment inside, both collidable). Obstacles are mocap
bodies, so a layout lives in ``mjx.Data.mocap_pos / mocap_quat`` and a batch of layouts vmaps
over one model: orange cones are vertical capsules (drawn as discs), green barriers are boxes
(drawn as oriented rectangles). The robot's collision hull is a horizontal capsule spanning its
0.99 x 0.67 m footprint (capsule-capsule and capsule-box are MJX's cheap pairs); its chassis box
and 0.165 m wheels are visual only. Contacts are restricted to robot-obstacle pairs through
contype / conaffinity, gravity is off and the robot moves on planar joints (x, y, yaw) driven by
velocity actuators: a skid-steer robot under (v, omega) velocity control whose wheels do not
slip sideways.

The surveillance task: start at the bottom-left corner, visit every corner clockwise (top-left,
top-right, bottom-right) and come back. ``State.next_corner`` counts the corners reached.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from mujoco import mjx

from cgen_jax.scenes import render as rd

REGIMES = ("none", "cones", "cones+barriers")

SEA = (0.06, 0.16, 0.30)
WALKWAY = (0.62, 0.62, 0.60)
EQUIPMENT = (0.26, 0.28, 0.32)
RAILING = (0.95, 0.80, 0.10)
CONE = (1.00, 0.45, 0.00)
BARRIER = (0.10, 0.70, 0.20)
ROBOT = (0.12, 0.12, 0.12)
ROBOT_TOP = (0.98, 0.78, 0.05)


@dataclasses.dataclass(frozen=True)
class HuskyConfig:
    """Geometry and timing of the Husky scene (metres, seconds, radians)."""

    deck_half_m: tuple[float, float] = (9.0, 6.5)
    walkway_m: float = 3.0
    slot_spacing_m: float = 4.0  # obstacles sit at slots along the walkways, this far apart
    corner_clear_m: float = 3.0  # no obstacle this close (along the walkway) to a corner
    slot_jitter_m: float = 0.2
    cone_radius_m: float = 0.25
    barrier_half_m: tuple[float, float] = (0.7, 0.15)
    barrier_yaw_jitter: float = 0.35  # about 20 degrees off perpendicular
    p_cone: float = 0.75  # "cones": chance that a slot holds a cone
    p_barrier: float = 0.45  # "cones+barriers": chance of a barrier, else a cone with p_cone
    robot_half_m: tuple[float, float] = (0.495, 0.335)  # Husky: 0.99 x 0.67 m
    wheel_radius_m: float = 0.165
    robot_mass_kg: float = 50.0
    timestep_s: float = 0.02
    substeps: int = 10  # physics steps per control step: control at 5 Hz
    max_speed: float = 1.0  # m/s
    max_yaw_rate: float = 1.5  # rad/s
    corner_radius_m: float = 1.2  # a corner counts as visited within this distance
    image_size: int = 64
    view_m: float = 10.0  # side of the egocentric view

    def __post_init__(self):
        if self.walkway_m <= 2 * self.robot_half_m[1] + 0.5:
            raise ValueError(f"walkway_m={self.walkway_m} leaves the robot no room to pass")
        if min(self.deck_half_m) <= self.walkway_m:
            raise ValueError("deck_half_m must exceed walkway_m on both axes")
        if self.substeps < 1 or self.image_size < 8:
            raise ValueError("substeps must be >= 1 and image_size >= 8")

    @property
    def control_dt_s(self) -> float:
        return self.timestep_s * self.substeps

    @property
    def lane_half_m(self) -> tuple[float, float]:
        """Half extents of the walkway centre-line rectangle (the tour's corners)."""
        w = self.walkway_m / 2
        return (self.deck_half_m[0] - w, self.deck_half_m[1] - w)


# ----------------------------------------------------------------------------- the loop
def corners(cfg: HuskyConfig) -> np.ndarray:
    """Tour corners in visiting order: bottom-left (start), top-left, top-right, bottom-right.

    Returns [4, 2] float32, metres."""
    cx, cy = cfg.lane_half_m
    return np.array([[-cx, -cy], [-cx, cy], [cx, cy], [cx, -cy]], np.float32)


def loop_length(cfg: HuskyConfig) -> float:
    cx, cy = cfg.lane_half_m
    return float(4 * (cx + cy))


def side_starts(cfg: HuskyConfig) -> np.ndarray:
    """Arc length at which each side of the clockwise loop begins, and the total. [5]."""
    cx, cy = cfg.lane_half_m
    return np.cumsum([0.0, 2 * cy, 2 * cx, 2 * cy, 2 * cx]).astype(np.float32)


def loop_point(cfg: HuskyConfig, s, d=0.0):
    """The point at arc length ``s`` along the clockwise centre-line, shifted ``d`` outwards.

    Args:
      s: [...] arc length from the bottom-left corner, metres (taken modulo the loop length).
      d: [...] lateral offset towards the deck edge (negative: towards the equipment).
    Returns:
      (xy [..., 2], heading [...]): the point and the direction of travel there.
    """
    c = jnp.asarray(corners(cfg))
    starts = jnp.asarray(side_starts(cfg))
    s = jnp.mod(jnp.asarray(s, jnp.float32), starts[-1])
    side = jnp.clip(jnp.searchsorted(starts, s, side="right") - 1, 0, 3)
    a, b = c[side], c[(side + 1) % 4]
    length = starts[side + 1] - starts[side]
    t = ((s - starts[side]) / length)[..., None]
    direction = (b - a) / length[..., None]
    outward = jnp.stack([-direction[..., 1], direction[..., 0]], -1)  # left of travel = outward
    xy = a + t * (b - a) + jnp.asarray(d, jnp.float32)[..., None] * outward
    return xy, jnp.arctan2(direction[..., 1], direction[..., 0])


def slot_arclengths(cfg: HuskyConfig) -> np.ndarray:
    """Arc lengths of the obstacle slots: evenly spread on each side, clear of the corners."""
    starts = side_starts(cfg)
    out = []
    for k in range(4):
        length = starts[k + 1] - starts[k]
        usable = length - 2 * cfg.corner_clear_m
        if usable < 0:
            continue
        n = int(usable // cfg.slot_spacing_m) + 1
        out.extend(starts[k] + cfg.corner_clear_m + np.linspace(0, usable, n) if n > 1
                   else [starts[k] + length / 2])
    return np.asarray(out, np.float32)


# ----------------------------------------------------------------------------- layouts
@struct.dataclass
class Layout:
    """Obstacles of one deck, padded to one slot each (``mask`` False: absent).

    Attributes:
      cone_xy: [S, 2] float32 cone centres; cone_mask: [S] bool.
      barrier_xy: [S, 2] float32 barrier centres; barrier_yaw: [S] float32; barrier_mask: [S].
    """

    cone_xy: jax.Array
    cone_mask: jax.Array
    barrier_xy: jax.Array
    barrier_yaw: jax.Array
    barrier_mask: jax.Array


def empty_layout(cfg: HuskyConfig) -> Layout:
    n = len(slot_arclengths(cfg))
    z2, z1 = jnp.zeros((n, 2), jnp.float32), jnp.zeros((n,), jnp.float32)
    return Layout(z2, jnp.zeros((n,), bool), z2, z1, jnp.zeros((n,), bool))


def sample_layout(key: jax.Array, cfg: HuskyConfig, regime: str) -> Layout:
    """A random layout of ``regime`` ("none", "cones" or "cones+barriers"); pure, vmappable.

    Each slot holds at most one obstacle, so a robot-wide gap always stays open: a cone sits
    within 1 m of the walkway centre, a barrier stands across one half of the walkway from the
    railing or the equipment side, about perpendicular to it.
    """
    if regime not in REGIMES:
        raise ValueError(f"unknown regime {regime!r}; choose one of {', '.join(REGIMES)}")
    s0 = jnp.asarray(slot_arclengths(cfg))
    n = s0.shape[0]
    k_s, k_d, k_kind, k_cone, k_side, k_yaw = jax.random.split(key, 6)
    s = s0 + jax.random.uniform(k_s, (n,), minval=-1, maxval=1) * cfg.slot_jitter_m
    half_w = cfg.walkway_m / 2
    d_cone = jax.random.uniform(k_d, (n,), minval=-1.0, maxval=1.0) * min(1.0, half_w - 0.5)
    cone_xy, heading = loop_point(cfg, s, d_cone)
    side = jnp.where(jax.random.bernoulli(k_side, 0.5, (n,)), 1.0, -1.0)
    barrier_xy, _ = loop_point(cfg, s, side * (half_w - cfg.barrier_half_m[0]))
    yaw = heading + jnp.pi / 2 + jax.random.uniform(k_yaw, (n,), minval=-1, maxval=1) * (
        cfg.barrier_yaw_jitter)
    u = jax.random.uniform(k_kind, (n,))
    cone_draw = jax.random.uniform(k_cone, (n,)) < cfg.p_cone
    if regime == "none":
        cone_mask = barrier_mask = jnp.zeros((n,), bool)
    elif regime == "cones":
        cone_mask, barrier_mask = cone_draw, jnp.zeros((n,), bool)
    else:
        barrier_mask = u < cfg.p_barrier
        cone_mask = ~barrier_mask & cone_draw
    return Layout(cone_xy, cone_mask, barrier_xy, yaw, barrier_mask)


# ----------------------------------------------------------------------------- MJCF
def mjcf(cfg: HuskyConfig, n_slots: int) -> str:
    """The scene's MJCF: deck, railings and equipment (static), one cone and one barrier mocap
    body per slot, and the robot."""
    hx, hy = cfg.deck_half_m
    ex, ey = hx - cfg.walkway_m, hy - cfg.walkway_m
    rx, ry = cfg.robot_half_m
    bx, by = cfg.barrier_half_m
    r = cfg.cone_radius_m
    obstacle = 'contype="2" conaffinity="1"'
    statics = [
        f'<geom name="equipment" type="box" size="{ex} {ey} 1.0" pos="0 0 1.0" {obstacle}/>',
        f'<geom name="rail_n" type="box" size="{hx + 0.2} 0.1 0.5" pos="0 {hy + 0.1} 0.5" '
        f'{obstacle}/>',
        f'<geom name="rail_s" type="box" size="{hx + 0.2} 0.1 0.5" pos="0 {-hy - 0.1} 0.5" '
        f'{obstacle}/>',
        f'<geom name="rail_e" type="box" size="0.1 {hy} 0.5" pos="{hx + 0.1} 0 0.5" {obstacle}/>',
        f'<geom name="rail_w" type="box" size="0.1 {hy} 0.5" pos="{-hx - 0.1} 0 0.5" '
        f'{obstacle}/>',
    ]
    bodies = []
    for i in range(n_slots):
        bodies.append(f'<body name="cone{i}" mocap="true" pos="0 0 -10"><geom type="capsule" '
                      f'fromto="0 0 {r} 0 0 0.75" size="{r}" rgba="1 .45 0 1" {obstacle}/></body>')
        bodies.append(f'<body name="barrier{i}" mocap="true" pos="0 0 -10"><geom type="box" '
                      f'size="{bx} {by} 0.4" pos="0 0 0.4" rgba=".1 .7 .2 1" {obstacle}/></body>')
    wr = cfg.wheel_radius_m
    wheels = "".join(
        f'<geom type="cylinder" size="{wr} 0.05" pos="{sx * 0.256} {sy * (ry + 0.03)} 0" '
        f'euler="90 0 0" contype="0" conaffinity="0" rgba=".1 .1 .1 1"/>'
        for sx in (-1, 1) for sy in (-1, 1))
    dt = cfg.timestep_s
    # Velocity gains chosen so kv * dt / mass (or inertia) stays well below 2 (explicit Euler).
    kv_lin, kv_yaw = 0.8 * cfg.robot_mass_kg / dt, 0.4 * 5.0 / dt
    return f"""
<mujoco model="husky_deck">
  <option timestep="{dt}" iterations="4" ls_iterations="4"><flag gravity="disable"/></option>
  <worldbody>
    <geom name="floor" type="plane" size="{hx + 5} {hy + 5} 0.1" contype="0" conaffinity="0"/>
    {''.join(statics)}
    <body name="robot" pos="0 0 {wr + 0.09}">
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="y" type="slide" axis="0 1 0"/>
      <joint name="yaw" type="hinge" axis="0 0 1"/>
      <inertial pos="0 0 0" mass="{cfg.robot_mass_kg}" diaginertia="2 4 5"/>
      <geom name="hull" type="capsule" fromto="{-(rx - ry)} 0 0 {rx - ry} 0 0" size="{ry}"
            contype="1" conaffinity="1" rgba="0 0 0 0"/>
      <geom name="chassis" type="box" size="{rx} {ry - 0.05} 0.12" contype="0" conaffinity="0"
            rgba=".95 .78 .05 1"/>
      {wheels}
    </body>
    {''.join(bodies)}
  </worldbody>
  <actuator>
    <velocity name="vx" joint="x" kv="{kv_lin}"/>
    <velocity name="vy" joint="y" kv="{kv_lin}"/>
    <velocity name="wz" joint="yaw" kv="{kv_yaw}"/>
  </actuator>
</mujoco>"""


def robot_to_pixel(cfg: HuskyConfig, points, size: int) -> np.ndarray:
    """Robot-frame points ``[..., 2]`` (x forward, y left, metres) to egocentric image pixels
    (row, col) ``[..., 2]`` (the robot at the centre, heading up)."""
    p = np.asarray(points, np.float32)
    col = (-p[..., 1] / cfg.view_m + 0.5) * size - 0.5
    row = (0.5 - p[..., 0] / cfg.view_m) * size - 0.5
    return np.stack([row, col], -1)


def contact_dist(data: mjx.Data) -> jax.Array:
    """Signed distances of all candidate contacts (negative: touching / penetrating). [C]."""
    impl = getattr(data, "_impl", None)
    contact = impl.contact if impl is not None and hasattr(impl, "contact") else data.contact
    return contact.dist


# ----------------------------------------------------------------------------- the scene
@struct.dataclass
class State:
    """One world. ``data`` is the MJX state; the rest is what the surveillance task tracks.

    Attributes:
      data: mjx.Data (qpos = robot x, y, yaw).
      layout: the obstacles (`Layout`).
      next_corner: int32 in 0..4, how many tour corners have been reached (4: tour done).
      collisions: int32 control steps spent touching an obstacle, railing or the equipment.
      collided: bool, touching at the end of the last control step.
      t: int32 control steps taken.
    """

    data: mjx.Data
    layout: Layout
    next_corner: jax.Array
    collisions: jax.Array
    collided: jax.Array
    t: jax.Array


def shared_scene(cfg: HuskyConfig | None = None) -> "HuskyScene":
    """One ``HuskyScene`` per config for the whole process. The scene is a static argument
    (hashed by identity) of every jitted rollout and search, so runs that share it compile
    once: a ``--seeds`` loop would otherwise compile every function again each seed and keep
    the old executables alive until XLA:CPU runs out of memory maps."""
    return _shared_scene(cfg or HuskyConfig())


@functools.lru_cache(maxsize=8)
def _shared_scene(cfg: HuskyConfig) -> "HuskyScene":
    return HuskyScene(cfg)


class HuskyScene:
    """The Husky scene: static models built once; `reset`, `step` and `render` are pure.

    Example:
      >>> scene = HuskyScene()
      >>> layout = scene.sample_layout(jax.random.key(0), "cones")
      >>> state = jax.jit(scene.reset)(jax.random.key(1), layout)
      >>> state = jax.jit(scene.step)(state, jnp.array([1.0, 0.0]))  # (v m/s, omega rad/s)
    """

    def __init__(self, cfg: HuskyConfig | None = None):
        self.cfg = cfg = cfg or HuskyConfig()
        self.n_slots = len(slot_arclengths(cfg))
        self.mj_model = mujoco.MjModel.from_xml_string(mjcf(cfg, self.n_slots))
        self.mjx_model = mjx.put_model(self.mj_model)
        self._data0 = mjx.make_data(self.mjx_model)
        self.corners = jnp.asarray(corners(cfg))

    def sample_layout(self, key, regime: str) -> Layout:
        return sample_layout(key, self.cfg, regime)

    def mocap(self, layout: Layout) -> tuple[jax.Array, jax.Array]:
        """Mocap positions [2S, 3] and quaternions [2S, 4] of a layout (absent: below the deck)."""
        z_hidden = -10.0
        cone = jnp.concatenate([layout.cone_xy, jnp.zeros((self.n_slots, 1))], -1)
        cone = jnp.where(layout.cone_mask[:, None], cone, jnp.array([0.0, 0.0, z_hidden]))
        bar = jnp.concatenate([layout.barrier_xy, jnp.zeros((self.n_slots, 1))], -1)
        bar = jnp.where(layout.barrier_mask[:, None], bar, jnp.array([0.0, 0.0, z_hidden]))
        pos = jnp.stack([cone, bar], 1).reshape(-1, 3)  # bodies alternate cone_i, barrier_i
        h = layout.barrier_yaw / 2
        q_bar = jnp.stack([jnp.cos(h), jnp.zeros_like(h), jnp.zeros_like(h), jnp.sin(h)], -1)
        q_cone = jnp.tile(jnp.array([1.0, 0.0, 0.0, 0.0]), (self.n_slots, 1))
        quat = jnp.stack([q_cone, q_bar], 1).reshape(-1, 4)
        return pos, quat

    def reset(self, key: jax.Array, layout: Layout, pose: jax.Array | None = None) -> State:
        """The robot at the bottom-left corner facing the first side (small random offset), or
        exactly at ``pose = (x, y, yaw)`` when given (the key is then unused)."""
        k_xy, k_yaw = jax.random.split(key)
        start = self.corners[0] + jax.random.uniform(k_xy, (2,), minval=-0.1, maxval=0.1)
        yaw = jnp.pi / 2 + jax.random.uniform(k_yaw, (), minval=-0.05, maxval=0.05)
        qpos = jnp.concatenate([start, yaw[None]]) if pose is None else jnp.asarray(
            pose, jnp.float32)
        pos, quat = self.mocap(layout)
        data = self._data0.replace(qpos=qpos, mocap_pos=pos, mocap_quat=quat)
        data = mjx.forward(self.mjx_model, data)
        return State(data=data, layout=layout, next_corner=jnp.int32(0),
                     collisions=jnp.int32(0), collided=jnp.bool_(False), t=jnp.int32(0))

    def step(self, state: State, action: jax.Array) -> State:
        """One control step: ``action = (v m/s, omega rad/s)``, clipped to the robot's limits."""
        cfg = self.cfg
        v = jnp.clip(action[0], -cfg.max_speed, cfg.max_speed)
        w = jnp.clip(action[1], -cfg.max_yaw_rate, cfg.max_yaw_rate)
        yaw = state.data.qpos[2]
        data = state.data.replace(ctrl=jnp.stack([v * jnp.cos(yaw), v * jnp.sin(yaw), w]))

        def physics(d, _):
            d = mjx.step(self.mjx_model, d)
            return d, jnp.any(contact_dist(d) < 0.0)

        data, touching = jax.lax.scan(physics, data, None, length=cfg.substeps)
        collided = jnp.any(touching)
        target = self.corners[(state.next_corner + 1) % 4]
        reached = (jnp.linalg.norm(data.qpos[:2] - target) < cfg.corner_radius_m) & (
            state.next_corner < 4)
        return State(data=data, layout=state.layout,
                     next_corner=state.next_corner + reached.astype(jnp.int32),
                     collisions=state.collisions + collided.astype(jnp.int32),
                     collided=collided, t=state.t + 1)

    # ------------------------------------------------------------------ rendering
    def shapes(self, layout: Layout, pose: jax.Array | None = None) -> rd.Shapes:
        """What the cameras see: deck, equipment, railings, cones, barriers, the robot at
        ``pose = (x, y, yaw)`` (left out when None)."""
        cfg = self.cfg
        hx, hy = cfg.deck_half_m
        ex, ey = hx - cfg.walkway_m, hy - cfg.walkway_m
        parts = [
            rd.boxes([[0.0, 0.0]], [[hx, hy]], 0.0, WALKWAY),
            rd.boxes([[0.0, 0.0]], [[ex, ey]], 0.0, EQUIPMENT),
            rd.boxes([[0, hy + 0.1], [0, -hy - 0.1], [hx + 0.1, 0], [-hx - 0.1, 0]],
                     [[hx + 0.2, 0.1], [hx + 0.2, 0.1], [0.1, hy + 0.2], [0.1, hy + 0.2]], 0.0,
                     RAILING),
            rd.boxes(layout.barrier_xy, cfg.barrier_half_m, layout.barrier_yaw, BARRIER,
                     layout.barrier_mask),
            rd.discs(layout.cone_xy, cfg.cone_radius_m, CONE, layout.cone_mask),
        ]
        if pose is not None:
            rx, ry = cfg.robot_half_m
            c, s = jnp.cos(pose[2]), jnp.sin(pose[2])
            front = pose[:2] + 0.6 * rx * jnp.stack([c, s])
            parts += [rd.boxes(pose[None, :2], [[rx, ry]], pose[2], ROBOT),
                      rd.boxes(front[None], [[0.25 * rx, 0.7 * ry]], pose[2], ROBOT_TOP)]
        return rd.concat(*parts)

    def render_pose(self, layout: Layout, pose: jax.Array, *, size: int | None = None,
                    softness=0.0) -> jax.Array:
        """Egocentric top view at ``pose = (x, y, yaw)``. Returns [H, W, 3] float32 in [0, 1].
        A layout's masks may be float opacities and ``softness`` > 0 blurs the edges (the
        scene search's relaxation, ``render.edge_coverage``); bool masks and 0: exact."""
        size = size or self.cfg.image_size
        cam = rd.egocentric_camera(pose[:2], pose[2], self.cfg.view_m)
        return rd.render(self.shapes(layout, pose), cam, height=size, width=size,
                         background=SEA, softness=softness)

    def pose(self, state: State) -> jax.Array:
        """(x, y, yaw) of the robot. [3] float32."""
        return state.data.qpos[:3]

    def render(self, state: State) -> jax.Array:
        """The egocentric camera image of ``state``. [H, W, 3] float32 in [0, 1]."""
        return self.render_pose(state.layout, self.pose(state))

    def overview_extent(self) -> tuple[float, float, float, float]:
        """(x0, x1, y0, y1) metres seen by the overview camera: the deck and 0.5 m around."""
        hx, hy = self.cfg.deck_half_m
        return (-hx - 0.5, hx + 0.5, -hy - 0.5, hy + 0.5)

    def overview_camera(self) -> rd.Camera:
        x0, x1, y0, y1 = self.overview_extent()
        return rd.camera([0.0, 0.0], jnp.pi / 2, [x1 - x0, y1 - y0])

    @functools.partial(jax.jit, static_argnums=(0, 3))
    def render_overview(self, layout: Layout, pose: jax.Array, width: int = 192) -> jax.Array:
        """The whole deck from above (world +y up). [H, width, 3] float32 in [0, 1]."""
        x0, x1, y0, y1 = self.overview_extent()
        cam = self.overview_camera()
        height = int(round(width * (y1 - y0) / (x1 - x0)))
        return rd.render(self.shapes(layout, pose), cam, height=height, width=width,
                         background=SEA)


@functools.partial(jax.jit, static_argnames=("scene", "regime"))
def sample_layouts(scene: HuskyScene, keys: jax.Array, regime: str) -> Layout:
    """``scene.sample_layout`` vmapped over ``keys [B]``: a batch of layouts ``[B, ...]``;
    compiled once per scene and regime."""
    return jax.vmap(lambda k: scene.sample_layout(k, regime))(keys)
