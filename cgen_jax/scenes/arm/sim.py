"""The arm scene: a PR2-like arm over a table with coloured cubes and a red target, in MJX.

A table seen from above by a fixed camera (image right = world +x, image up = world +y). A
start point sits at the left, two to five coloured cubes (never red) in between and a red target
cube at the right. The arm (shoulder pan, shoulder lift, elbow flex and a wrist that keeps the
gripper pointing down, as on a PR2) is gravity-compensated; its end effector is driven through
Cartesian waypoints by analytic inverse kinematics and joint PD (position actuators).

The hop rule: from the start the end effector moves to the next object (left to right) only if
that object is nearer than ``delta_m``; the outcome is 0 when the red target is reached, else the
distance from the last reached object to the next one.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import mujoco
import flax.linen as nn
from flax import struct
from mujoco import mjx

from cgen_jax.scenes import render as rd

TABLE = (0.72, 0.58, 0.40)
START = (1.0, 1.0, 1.0)
TARGET = (0.85, 0.05, 0.05)
# Cube colours: never red (the classical controller finds the target by its colour).
PALETTE = ((0.10, 0.30, 0.90), (0.10, 0.70, 0.20), (0.95, 0.85, 0.10), (0.60, 0.20, 0.80),
           (0.10, 0.80, 0.85))


@dataclasses.dataclass(frozen=True)
class ArmConfig:
    """Geometry, timing and the hop threshold of the arm scene (metres, seconds)."""

    table_half_m: float = 0.45  # the table top is a square seen whole by the camera
    table_z_m: float = 0.40
    base_xyz: tuple[float, float, float] = (0.0, -0.65, 0.75)  # shoulder, behind the table
    link_m: tuple[float, float, float] = (0.65, 0.65, 0.12)  # upper arm, forearm, gripper
    hover_m: float = 0.10  # end-effector height above the table while hopping
    cube_half_m: float = 0.03
    start_radius_m: float = 0.025
    max_cubes: int = 5
    min_cubes: int = 2
    min_gap_m: float = 0.09  # between object centres
    scatter_m: float = 0.15  # cubes lie within this of the start-target line (across it)
    delta_m: float = 0.30  # the hop threshold
    speed: float = 0.5  # end-effector speed along the chain, m/s
    timestep_s: float = 0.01
    substeps: int = 5
    horizon_s: float = 4.5
    kp: float = 300.0
    damping: float = 30.0
    image_size: int = 64
    reach_tol_m: float = 0.02  # end effector within this of an object: reached

    def __post_init__(self):
        if not 1 <= self.min_cubes <= self.max_cubes:
            raise ValueError("need 1 <= min_cubes <= max_cubes")
        if self.delta_m <= 0:
            raise ValueError(f"delta_m must be positive, got {self.delta_m}")

    @property
    def control_dt_s(self) -> float:
        return self.timestep_s * self.substeps


# ----------------------------------------------------------------------------- layouts
@struct.dataclass
class Layout:
    """One table. Table-plane coordinates (world x, y), metres.

    Attributes:
      start_xy: [2]; target_xy: [2] (the red cube).
      cube_xy: [K, 2]; cube_yaw: [K]; cube_color: [K] int32 index into ``PALETTE``;
      cube_mask: [K] bool (False: absent, padding).
    """

    start_xy: jax.Array
    target_xy: jax.Array
    cube_xy: jax.Array
    cube_yaw: jax.Array
    cube_color: jax.Array
    cube_mask: jax.Array


def objects(layout: Layout) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Cubes and target sorted left to right. Returns (xy [K+1, 2], present [K+1] bool,
    is_target [K+1] bool); absent cubes sort last."""
    xy = jnp.concatenate([layout.cube_xy, layout.target_xy[None]], 0)
    present = jnp.concatenate([layout.cube_mask, jnp.array([True])])
    is_target = jnp.arange(xy.shape[0]) == xy.shape[0] - 1
    order = jnp.argsort(jnp.where(present, xy[:, 0], jnp.inf), stable=True)
    return xy[order], present[order], is_target[order]


def hop_chain(layout: Layout, delta_m) -> dict:
    """The ground-truth hop rule on a layout.

    Returns a dict of:
      outcome: [] float32, 0 if the target is reached, else the distance from the last reached
        object to the next one, metres.
      reached_target: [] bool; n_hops: [] int32 objects reached.
      waypoints: [K+2, 2] float32, the start then each reached object, padded with the last.
      margin: [] float32, the smallest ``|hop - delta|`` over the hops the rule decided (those
        taken and the refused one), metres: how far the verdict is from flipping.
    """
    xy, present, is_target = objects(layout)

    def visit(carry, obj):
        pos, alive, out, done, margin = carry
        p, here, tgt = obj
        dist = jnp.linalg.norm(p - pos)
        consider = alive & here
        hop = consider & (dist < delta_m)
        stop = consider & ~hop
        new_pos = jnp.where(hop, p, pos)
        margin = jnp.where(consider, jnp.minimum(margin, jnp.abs(dist - delta_m)), margin)
        return ((new_pos, alive & ~stop & ~(hop & tgt), jnp.where(stop, dist, out),
                 done | (hop & tgt), margin), (new_pos, hop))

    init = (layout.start_xy, jnp.bool_(True), jnp.float32(0.0), jnp.bool_(False),
            jnp.float32(jnp.inf))
    (_, _, outcome, done, margin), (path, hops) = jax.lax.scan(
        visit, init, (xy, present, is_target))
    waypoints = jnp.concatenate([layout.start_xy[None], path], 0)
    return {"outcome": jnp.where(done, 0.0, outcome), "reached_target": done,
            "n_hops": hops.sum().astype(jnp.int32), "waypoints": waypoints, "margin": margin}


def _candidate(key, cfg: ArmConfig) -> Layout:
    k_n, k_u, k_v, k_s, k_t, k_yaw, k_col = jax.random.split(key, 7)
    h = cfg.table_half_m
    k = cfg.max_cubes
    n = jax.random.randint(k_n, (), cfg.min_cubes, cfg.max_cubes + 1)
    # Keep a random n of the k sorted draws (random ranks below n).
    mask = jnp.argsort(jax.random.uniform(k_col, (k,))) < n
    start = jnp.array([-0.78 * h, 0.0]) + jnp.array([0.0, 1.0]) * jax.random.uniform(
        k_s, (), minval=-0.5 * h, maxval=0.5 * h)
    target = jnp.array([0.78 * h, 0.0]) + jnp.array([0.0, 1.0]) * jax.random.uniform(
        k_t, (), minval=-0.5 * h, maxval=0.5 * h)
    # Cubes scatter about the start-target line, so that chains are sometimes complete.
    u = jnp.sort(jax.random.uniform(k_u, (k,), minval=-0.72 * h, maxval=0.72 * h))
    line = start[1] + (u - start[0]) / (target[0] - start[0]) * (target[1] - start[1])
    v = jnp.clip(line + jax.random.uniform(k_v, (k,), minval=-1, maxval=1) * cfg.scatter_m,
                 -0.8 * h, 0.8 * h)
    yaw = jax.random.uniform(k_yaw, (k,), minval=0.0, maxval=jnp.pi / 2)
    color = jax.random.randint(jax.random.fold_in(k_col, 1), (k,), 0, len(PALETTE))
    return Layout(start, target, jnp.stack([u, v], -1), yaw, color.astype(jnp.int32), mask)


def _separated(layout: Layout, min_gap) -> jax.Array:
    xy = jnp.concatenate([layout.cube_xy, layout.target_xy[None], layout.start_xy[None]], 0)
    present = jnp.concatenate([layout.cube_mask, jnp.array([True, True])])
    d = jnp.linalg.norm(xy[:, None] - xy[None], axis=-1)
    pair = present[:, None] & present[None] & ~jnp.eye(xy.shape[0], dtype=bool)
    return jnp.all(jnp.where(pair, d >= min_gap, True))


def sample_layout(key: jax.Array, cfg: ArmConfig, reachable=None, n_candidates: int = 128
                  ) -> Layout:
    """A random table (pure, vmappable): objects at least ``min_gap_m`` apart.

    Args:
      reachable: None for any layout; True / False (or a traced bool) to draw one whose hop
        chain does / does not reach the target (the first of ``n_candidates`` draws that fits;
        if none fits, the first draw is returned: rare, and `hop_chain` tells).
    """
    cands = jax.vmap(lambda k: _candidate(k, cfg))(jax.random.split(key, n_candidates))
    ok = jax.vmap(lambda l: _separated(l, cfg.min_gap_m))(cands)
    if reachable is not None:
        hit = jax.vmap(lambda l: hop_chain(l, cfg.delta_m)["reached_target"])(cands)
        ok = ok & (hit == jnp.asarray(reachable))
    i = jnp.argmax(ok)
    return jax.tree.map(lambda a: a[i], cands)


# ----------------------------------------------------------------------------- MJCF + IK
def mjcf(cfg: ArmConfig) -> str:
    """The scene's MJCF: table, start marker, cube and target mocap bodies, the arm."""
    h, z = cfg.table_half_m, cfg.table_z_m
    bx, by, bz = cfg.base_xyz
    l1, l2, l3 = cfg.link_m
    c = cfg.cube_half_m
    visual = 'contype="0" conaffinity="0"'
    cubes = "".join(
        f'<body name="cube{i}" mocap="true" pos="0 0 -1"><geom type="box" size="{c} {c} {c}" '
        f'{visual} rgba=".2 .4 .9 1"/></body>' for i in range(cfg.max_cubes))
    return f"""
<mujoco model="arm_table">
  <compiler angle="radian"/>
  <option timestep="{cfg.timestep_s}"><flag gravity="disable"/></option>
  <default><joint damping="{cfg.damping}" armature="0.05"/></default>
  <worldbody>
    <geom name="floor" type="plane" size="3 3 .1" {visual}/>
    <geom name="table" type="box" size="{h} {h} 0.02" pos="0 0 {z - 0.02}" {visual}
          rgba=".72 .58 .40 1"/>
    <body name="start" mocap="true" pos="0 0 {z}"><geom type="sphere" size="{cfg.start_radius_m}"
          {visual} rgba="1 1 1 1"/></body>
    <body name="target" mocap="true" pos="0 0 -1"><geom type="box" size="{c} {c} {c}"
          {visual} rgba=".85 .05 .05 1"/></body>
    {cubes}
    <body name="torso" pos="{bx} {by} {bz}">
      <geom type="capsule" fromto="0 0 -{bz} 0 0 0.1" size="0.12" {visual} rgba=".7 .7 .7 1"/>
      <joint name="pan" type="hinge" axis="0 0 1" range="-3.2 3.2"/>
      <geom type="sphere" size="0.08" {visual}/>
      <body name="upper_arm">
        <joint name="lift" type="hinge" axis="0 -1 0"/>
        <geom type="capsule" fromto="0 0 0 {l1} 0 0" size="0.05" mass="3" {visual}
              rgba=".8 .8 .8 1"/>
        <body name="forearm" pos="{l1} 0 0">
          <joint name="elbow" type="hinge" axis="0 -1 0"/>
          <geom type="capsule" fromto="0 0 0 {l2} 0 0" size="0.04" mass="2" {visual}
                rgba=".6 .6 .6 1"/>
          <body name="gripper" pos="{l2} 0 0">
            <joint name="wrist" type="hinge" axis="0 -1 0"/>
            <geom type="capsule" fromto="0 0 0 {l3} 0 0" size="0.025" mass="0.5" {visual}
                  rgba=".3 .3 .3 1"/>
            <site name="ee" pos="{l3} 0 0" size="0.01"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <position name="pan" joint="pan" kp="{cfg.kp}"/>
    <position name="lift" joint="lift" kp="{cfg.kp}"/>
    <position name="elbow" joint="elbow" kp="{cfg.kp}"/>
    <position name="wrist" joint="wrist" kp="{cfg.kp}"/>
  </actuator>
</mujoco>"""


def inverse_kinematics(cfg: ArmConfig, point: jax.Array) -> jax.Array:
    """Joint angles (pan, lift, elbow, wrist) that put the end effector at ``point [3]`` with the
    gripper pointing straight down (elbow up). Out-of-reach points give the nearest stretch."""
    l1, l2, l3 = cfg.link_m
    w = point + jnp.array([0.0, 0.0, l3]) - jnp.asarray(cfg.base_xyz)  # wrist, shoulder frame
    pan = jnp.arctan2(w[1], w[0])
    r, dz = jnp.hypot(w[0], w[1]), w[2]
    cos_e = jnp.clip((r * r + dz * dz - l1 * l1 - l2 * l2) / (2 * l1 * l2), -1.0, 1.0)
    elbow = -jnp.arccos(cos_e)
    lift = jnp.arctan2(dz, r) - jnp.arctan2(l2 * jnp.sin(elbow), l1 + l2 * jnp.cos(elbow))
    wrist = -jnp.pi / 2 - lift - elbow
    return jnp.stack([pan, lift, elbow, wrist])


# ----------------------------------------------------------------------------- the scene
@struct.dataclass
class State:
    """One world: the MJX state, its layout and the control steps taken."""

    data: mjx.Data
    layout: Layout
    t: jax.Array


class ArmScene:
    """The arm scene: models built once; `reset`, `step`, `follow` and `render` are pure.

    Example:
      >>> scene = ArmScene()
      >>> layout = scene.sample_layout(jax.random.key(0))
      >>> chain = hop_chain(layout, scene.cfg.delta_m)
      >>> ee = jax.jit(scene.follow)(jax.random.key(1), layout, chain["waypoints"])["ee"]
    """

    def __init__(self, cfg: ArmConfig | None = None):
        self.cfg = cfg = cfg or ArmConfig()
        self.mj_model = mujoco.MjModel.from_xml_string(mjcf(cfg))
        self.mjx_model = mjx.put_model(self.mj_model)
        self._data0 = mjx.make_data(self.mjx_model)
        self.ee_site = mujoco.mj_name2id(self.mj_model, mujoco.mjtObj.mjOBJ_SITE, "ee")

    def sample_layout(self, key, reachable=None) -> Layout:
        return sample_layout(key, self.cfg, reachable)

    def hover(self, xy: jax.Array) -> jax.Array:
        """The hover point [3] above table point ``xy [2]``."""
        return jnp.concatenate([xy, jnp.array([self.cfg.table_z_m + self.cfg.hover_m])])

    def reset(self, key: jax.Array, layout: Layout) -> State:
        """The arm with its end effector above the start point (``key`` is unused: the scene
        is deterministic given its layout; it is taken for the common scene signature)."""
        del key
        cfg = self.cfg
        q0 = inverse_kinematics(cfg, self.hover(layout.start_xy))
        z = cfg.table_z_m + cfg.cube_half_m
        cube = jnp.concatenate([layout.cube_xy, jnp.full((cfg.max_cubes, 1), z)], -1)
        cube = jnp.where(layout.cube_mask[:, None], cube, jnp.array([0.0, 0.0, -1.0]))
        pos = jnp.concatenate([jnp.concatenate([layout.start_xy, jnp.array([cfg.table_z_m])])[None],
                               jnp.concatenate([layout.target_xy, jnp.array([z])])[None], cube], 0)
        h = jnp.concatenate([jnp.zeros((2,)), layout.cube_yaw]) / 2
        quat = jnp.stack([jnp.cos(h), 0 * h, 0 * h, jnp.sin(h)], -1)
        data = self._data0.replace(qpos=q0, ctrl=q0, mocap_pos=pos, mocap_quat=quat)
        return State(data=mjx.forward(self.mjx_model, data), layout=layout, t=jnp.int32(0))

    def step(self, state: State, action: jax.Array) -> State:
        """One control step: ``action [3]`` is the commanded end-effector point (world)."""
        data = state.data.replace(ctrl=inverse_kinematics(self.cfg, action))
        data = jax.lax.fori_loop(0, self.cfg.substeps,
                                 lambda _, d: mjx.step(self.mjx_model, d), data)
        return State(data=data, layout=state.layout, t=state.t + 1)

    def ee(self, state: State) -> jax.Array:
        """End-effector position [3], world frame."""
        return state.data.site_xpos[self.ee_site]

    def follow(self, key: jax.Array, layout: Layout, waypoints: jax.Array) -> dict:
        """Drive the end effector through table points ``waypoints [M, 2]`` (repeats allowed) at
        ``cfg.speed`` and hold at the last. One ``lax.scan``; vmap it over worlds.

        Returns {"ee": [T, 3] end-effector path, "command": [T, 3], "final_xy": [2]}.
        """
        cfg = self.cfg
        pts = jax.vmap(self.hover)(waypoints)
        seg = jnp.linalg.norm(jnp.diff(pts, axis=0), axis=-1)
        cum = jnp.concatenate([jnp.zeros((1,)), jnp.cumsum(seg)])
        steps = int(round(cfg.horizon_s / cfg.control_dt_s))

        def command(t):
            s = jnp.minimum(cfg.speed * (t + 1) * cfg.control_dt_s, cum[-1])
            i = jnp.clip(jnp.searchsorted(cum, s, side="right") - 1, 0, pts.shape[0] - 2)
            frac = jnp.where(seg[i] > 0, (s - cum[i]) / jnp.maximum(seg[i], 1e-9), 1.0)
            return pts[i] + jnp.clip(frac, 0, 1) * (pts[i + 1] - pts[i])

        def body(state, t):
            cmd = command(t)
            state = self.step(state, cmd)
            return state, (self.ee(state), cmd)

        _, (ee, cmd) = jax.lax.scan(body, self.reset(key, layout), jnp.arange(steps))
        return {"ee": ee, "command": cmd, "final_xy": ee[-1, :2]}

    # ------------------------------------------------------------------ rendering
    def shapes(self, layout: Layout) -> rd.Shapes:
        cfg = self.cfg
        colors = jnp.asarray(PALETTE)[layout.cube_color]
        return rd.concat(
            rd.discs(layout.start_xy[None], cfg.start_radius_m, START),
            rd.boxes(layout.cube_xy, cfg.cube_half_m, layout.cube_yaw, colors, layout.cube_mask),
            rd.boxes(layout.target_xy[None], cfg.cube_half_m, 0.0, TARGET))

    def camera(self) -> rd.Camera:
        return rd.camera([0.0, 0.0], jnp.pi / 2, 2 * self.cfg.table_half_m)

    def render(self, layout: Layout, *, size: int | None = None) -> jax.Array:
        """The fixed top-down table camera. Returns [H, W, 3] float32 in [0, 1]."""
        size = size or self.cfg.image_size
        return rd.render(self.shapes(layout), self.camera(), height=size, width=size,
                         background=TABLE)


def simulated_outcome(layout: Layout, final_xy: jax.Array, tol_m) -> dict:
    """The hop rule's outcome as measured on a simulated end-effector position.

    0 when the end effector ended within ``tol_m`` of the target, else the distance from where
    it ended to the next object to its right (the one it failed to hop to).
    """
    xy, present, _ = objects(layout)
    at_target = jnp.linalg.norm(final_xy - layout.target_xy) < tol_m
    ahead = present & (xy[:, 0] > final_xy[0] + tol_m)
    nxt = xy[jnp.argmax(ahead)]
    dist = jnp.where(jnp.any(ahead), jnp.linalg.norm(nxt - final_xy), 0.0)
    return {"outcome": jnp.where(at_target, 0.0, dist), "reached_target": at_target}


@jax.jit
def batch_hop_chain(layouts: Layout, delta_m) -> dict:
    """`hop_chain` vmapped over a batch of layouts ``[B, ...]`` (``delta_m`` shared, traced)."""
    return jax.vmap(hop_chain, in_axes=(0, None))(layouts, delta_m)


@functools.partial(jax.jit, static_argnames="scene")
def batch_follow(scene: ArmScene, keys: jax.Array, layouts: Layout, waypoints: jax.Array) -> dict:
    """`ArmScene.follow` vmapped over ``keys [B]``, layouts ``[B, ...]`` and waypoints
    ``[B, K+2, 2]``; compiled once per scene."""
    return jax.vmap(scene.follow)(keys, layouts, waypoints)


# ----------------------------------------------------------------------------- generator
class CubeInsertionGenerator(nn.Module):
    """A cGen generator whose edits are cubes: ``x' = x`` with up to ``n_slots`` cubes drawn
    over it by the scene's own renderer.

    An encoder (``nets.ConvTrunk`` + an MLP) reads the image and gives each slot a table
    position (``tanh`` of a logit times the table half size), a yaw in [0, π/2) (as the
    sampler draws them) and a presence logit; slot ``i``
    has the fixed colour ``PALETTE[i % 5]``. A slot is drawn or not (presence > 0.5) in the
    forward pass, so every edit is a whole, opaque cube that could be put on the table; the
    backward pass is the straight-through one of the soft mask ``coverage · sigmoid(logit)``,
    so both a slot's position and its presence get gradients. Presence logits start at
    ``presence_logit0`` (-2: no cube, G starts as the identity; > 0: every slot drawn).
    ``alternatives`` gives each slot's drawn and flipped images instead, for the engine's
    local-expectation gradient of the presences.
    """

    arch: object  # nets.ConvArch of the encoder
    cfg: ArmConfig = ArmConfig()
    n_slots: int = 3
    hidden: int = 128
    presence_logit0: float = -2.0

    @nn.compact
    def __call__(self, x: jax.Array, alternatives: bool = False):
        from cgen_jax import nets

        feats = nets.act(nn.Dense(self.hidden)(nets.ConvTrunk(self.arch)(x)))
        raw = nn.Dense(4 * self.n_slots, bias_init=_slot_bias(self.n_slots,
                                                                      self.presence_logit0))(feats)
        raw = raw.reshape((-1, self.n_slots, 4))
        xy = jnp.tanh(raw[..., :2]) * self.cfg.table_half_m * 0.9
        yaw = jax.nn.sigmoid(raw[..., 3]) * jnp.pi / 2
        images = x.reshape((-1,) + x.shape[-3:])
        if alternatives:
            return jax.vmap(self._flips)(images, xy, yaw, raw[..., 2])
        return jax.vmap(self.draw)(images, xy, yaw, raw[..., 2]).reshape(x.shape)

    def alternatives(self, x: jax.Array):
        """G's discrete choices spelled out, for a local-expectation gradient of the presences
        (``cgen.make_cgen_steps(alternatives=...)``): ``(x_drawn [B, H, W, 3], x_flipped
        [B, S, H, W, 3], logits [B, S])``. ``x_drawn`` is ``G(x)`` with no gradient path to the
        presences (each slot drawn or not, as ``__call__`` draws it), ``x_flipped[:, i]`` the
        same with slot ``i``'s presence flipped; positions get gradients through both."""
        return self(x, alternatives=True)

    def _coverage(self, image, xy, yaw):
        cfg = self.cfg
        colors = jnp.asarray(PALETTE)[jnp.arange(self.n_slots) % len(PALETTE)]
        cam = rd.camera([0.0, 0.0], jnp.pi / 2, 2 * cfg.table_half_m)
        return rd.coverage(rd.boxes(xy, cfg.cube_half_m, yaw, colors), cam, image.shape[0],
                           image.shape[1]), colors

    @staticmethod
    def _composite(image, alpha, colors):
        for i in range(alpha.shape[0]):
            a = alpha[i][..., None]
            image = image * (1.0 - a) + a * colors[i]
        return image

    def draw(self, image: jax.Array, xy: jax.Array, yaw: jax.Array, logit: jax.Array
             ) -> jax.Array:
        """``image [H, W, 3]`` with the slots at ``xy [S, 2]``, turned by ``yaw [S]``, drawn
        where ``logit [S] > 0``."""
        cov, colors = self._coverage(image, xy, yaw)
        soft = cov * jax.nn.sigmoid(logit)[:, None, None]
        hard = cov * (logit > 0)[:, None, None]
        return self._composite(image, soft + jax.lax.stop_gradient(hard - soft), colors)

    def _flips(self, image, xy, yaw, logit):
        cov, colors = self._coverage(image, xy, yaw)
        on = (logit > 0).astype(cov.dtype)
        flipped = jnp.where(jnp.eye(self.n_slots, dtype=bool), 1.0 - on, on)  # row i: i flipped
        drawn = self._composite(image, cov * on[:, None, None], colors)
        return drawn, jax.vmap(lambda p: self._composite(image, cov * p[:, None, None],
                                                         colors))(flipped), logit


def _slot_bias(n_slots: int, presence_logit0: float = -2.0):
    """Slot positions spread along the start-target line (x across the table, y = 0) and
    presence logits of ``presence_logit0``."""
    def init(key, shape, dtype=jnp.float32):
        del key
        b = jnp.zeros((n_slots, 4), dtype)
        b = b.at[:, 0].set(jnp.arctanh(jnp.linspace(-0.5, 0.5, n_slots)))
        return b.at[:, 2].set(presence_logit0).reshape(shape)
    return init
