"""The scripted tele-operator: plans a path around the deck's walkways and drives it in MJX.

The operator drives the surveillance tour (bottom-left, then every corner clockwise, back to the
start). Its path follows the walkway centre-line and, at every obstacle slot, passes through a
*gate*: a stretch of constant lateral offset chosen with enough clearance from the obstacles
and walls, at an offset the operator prefers (random per gate: operator-like variety). Gates
are joined by straight ramps. The path is tracked by pure pursuit with slowly varying
(Ornstein-Uhlenbeck) steering noise and a per-demo cruise speed. The rollout is one
``lax.scan`` over control steps and vmaps over worlds.

Labels: the robot's next five positions at +1 ... +5 s in its own frame (x forward, y left),
flattened to [10] as (x1, y1, ..., x5, y5), metres.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from cgen_jax.scenes import render as rd
from cgen_jax.scenes.husky import sim as hk

N_FUTURE = 5  # label positions at +1 ... +5 s


@dataclasses.dataclass(frozen=True)
class DemoConfig:
    """The operator's habits."""

    path_ds_m: float = 0.1  # spacing of the planned path's points
    gate_half_m: float = 1.0  # half length of the constant-offset stretch at each slot
    clearance_m: float = 0.3  # wanted gap between the robot's sides and anything
    offset_range_m: float = 0.5  # preferred lateral offsets drawn in [-r, r]
    lookahead_m: float = 1.0
    speed: float = 1.0  # cruise speed on straight stretches, m/s
    speed_jitter: float = 0.1  # per-demo cruise speed factor in [1 - j, 1]
    steer_noise: float = 0.1  # stationary std of the OU steering noise, rad/s
    noise_corr_s: float = 1.0
    horizon_s: float = 75.0  # rollout length (the tour takes about 55 s)

    def __post_init__(self):
        if not 0 <= self.speed_jitter < 1:
            raise ValueError(f"speed_jitter must be in [0, 1), got {self.speed_jitter}")
        if self.lookahead_m <= 0 or self.path_ds_m <= 0 or self.horizon_s <= 0:
            raise ValueError("lookahead_m, path_ds_m and horizon_s must be positive")


def n_steps(scene_cfg: hk.HuskyConfig, cfg: DemoConfig) -> int:
    return int(round(cfg.horizon_s / scene_cfg.control_dt_s))


def steps_per_second(scene_cfg: hk.HuskyConfig) -> int:
    k = 1.0 / scene_cfg.control_dt_s
    if abs(k - round(k)) > 1e-6:
        raise ValueError("the control step must divide one second (labels are 1 s apart)")
    return int(round(k))


def clearance(scene_cfg: hk.HuskyConfig, layout: hk.Layout, p: jax.Array) -> jax.Array:
    """Distance from points ``p [..., 2]`` to the nearest present obstacle (inf if none)."""
    d_cone = jnp.linalg.norm(p[..., None, :] - layout.cone_xy, axis=-1) - scene_cfg.cone_radius_m
    d_cone = jnp.where(layout.cone_mask, d_cone, jnp.inf)
    d_bar = rd.signed_distance(p[..., None, :], layout.barrier_xy,
                               jnp.asarray(scene_cfg.barrier_half_m), layout.barrier_yaw, 0.0)
    d_bar = jnp.where(layout.barrier_mask, d_bar, jnp.inf)
    return jnp.minimum(d_cone.min(-1), d_bar.min(-1))


def plan_path(key: jax.Array, scene_cfg: hk.HuskyConfig, cfg: DemoConfig,
              layout: hk.Layout) -> jax.Array:
    """The operator's path once round the loop. Returns [P, 2] float32 points ``path_ds_m`` apart
    in arc length of the centre-line, from the start corner back to it."""
    slots = jnp.asarray(hk.slot_arclengths(scene_cfg))
    half_w = scene_cfg.walkway_m / 2
    body_w = scene_cfg.robot_half_m[1]
    d_max = half_w - body_w - 0.05
    cand = jnp.linspace(-d_max, d_max, 41)  # lateral offsets tried at a gate
    reach = cfg.gate_half_m + scene_cfg.robot_half_m[0]
    ds = jnp.linspace(-reach, reach, 17)

    def gate(s, pref):
        p, _ = hk.loop_point(scene_cfg, s + ds[:, None], cand[None, :])  # [17, 41, 2]
        clear_obs = clearance(scene_cfg, layout, p).min(0) - body_w  # [41]
        clear = jnp.minimum(clear_obs, half_w - jnp.abs(cand) - body_w)
        ok = clear >= jnp.minimum(cfg.clearance_m, clear.max())
        return cand[jnp.argmin(jnp.where(ok, jnp.abs(cand - pref), jnp.inf))]

    prefs = jax.random.uniform(key, slots.shape, minval=-1, maxval=1) * cfg.offset_range_m
    d_gate = jax.vmap(gate)(slots, prefs)
    # Knots of the lateral offset: 0 at every corner, d_gate over each gate. Their arc lengths
    # are static, so they are sorted once in numpy.
    corners_s = hk.side_starts(scene_cfg)
    slots_s = hk.slot_arclengths(scene_cfg)
    knot_s = np.concatenate([corners_s, slots_s - cfg.gate_half_m, slots_s + cfg.gate_half_m])
    knot_d = jnp.concatenate([jnp.zeros(corners_s.shape), d_gate, d_gate])
    order = np.argsort(knot_s)
    total = hk.loop_length(scene_cfg)
    s = jnp.linspace(0.0, total, int(round(total / cfg.path_ds_m)) + 1)
    d = jnp.interp(s, jnp.asarray(knot_s[order]), knot_d[order])
    xy, _ = hk.loop_point(scene_cfg, jnp.minimum(s, total - 1e-4), d)
    return xy


@struct.dataclass
class Rollout:
    """A demonstration. ``T`` control steps.

    Attributes:
      pose: [T + 1, 3] float32 robot (x, y, yaw) before each step and after the last.
      action: [T, 2] float32 (v, omega) commanded.
      collided: [T] bool, touching something during the step.
      next_corner: [T] int32 corners reached after each step.
      path: [P, 2] float32 the planned path.
      completed: bool, tour finished; done_t: int32 first step index after which it was
        finished (T if never); collisions: int32 control steps in contact.
    """

    pose: jax.Array
    action: jax.Array
    collided: jax.Array
    next_corner: jax.Array
    path: jax.Array
    completed: jax.Array
    done_t: jax.Array
    collisions: jax.Array


def pure_pursuit(pose, path, i_hat, lookahead_m: float, path_ds_m: float, window: int = 30):
    """Steering towards the path point ``lookahead_m`` ahead of the robot's progress.

    Returns (alpha heading error to the target, rad; distance to it, m; new progress index;
    whether the end of the path is reached)."""
    n = path.shape[0]
    idx = jnp.clip(i_hat + jnp.arange(window), 0, n - 1)
    near = idx[jnp.argmin(jnp.linalg.norm(path[idx] - pose[:2], axis=-1))]
    i_new = jnp.maximum(i_hat, near)
    target = path[jnp.minimum(i_new + int(round(lookahead_m / path_ds_m)), n - 1)]
    delta = target - pose[:2]
    alpha = jnp.arctan2(delta[1], delta[0]) - pose[2]
    alpha = jnp.arctan2(jnp.sin(alpha), jnp.cos(alpha))
    dist = jnp.linalg.norm(delta)
    at_end = (i_new >= n - 1 - int(round(0.5 / path_ds_m))) & (dist < 0.5)
    return alpha, dist, i_new, at_end


def pursuit_command(alpha, dist, speed, min_lookahead_m: float = 0.3) -> jax.Array:
    """The pure-pursuit law shared by the operator and the MPC: (v, omega) towards a point at
    bearing ``alpha`` and distance ``dist``.

    v = speed * clip(cos alpha, 0.15, 1)^2 (slower when the point is off the heading),
    omega = 2 v sin(alpha) / max(dist, min_lookahead_m) (the arc through the point)."""
    v = speed * jnp.clip(jnp.cos(alpha), 0.15, 1.0) ** 2
    return jnp.stack([v, 2.0 * v * jnp.sin(alpha) / jnp.maximum(dist, min_lookahead_m)])


def rollout(scene: hk.HuskyScene, cfg: DemoConfig, key: jax.Array, layout: hk.Layout
            ) -> Rollout:
    """One demonstration on ``layout`` (pure; jit and vmap it over worlds)."""
    scfg = scene.cfg
    k_reset, k_path, k_speed, k_noise = jax.random.split(key, 4)
    path = plan_path(k_path, scfg, cfg, layout)
    cruise = cfg.speed * (1.0 - cfg.speed_jitter * jax.random.uniform(k_speed))
    a = float(np.exp(-scfg.control_dt_s / cfg.noise_corr_s))
    state = scene.reset(k_reset, layout)

    def body(carry, step_key):
        state, i_hat, noise = carry
        pose = scene.pose(state)
        alpha, dist, i_hat, at_end = pure_pursuit(pose, path, i_hat, cfg.lookahead_m,
                                                  cfg.path_ds_m)
        done = (state.next_corner >= 4) | at_end
        noise = a * noise + np.sqrt(1 - a * a) * cfg.steer_noise * jax.random.normal(step_key)
        action = pursuit_command(alpha, dist, cruise) + jnp.array([0.0, 1.0]) * noise
        action = jnp.where(done, 0.0, action)
        state = scene.step(state, action)
        out = (scene.pose(state), action, state.collided, state.next_corner)
        return (state, i_hat, noise), out

    steps = n_steps(scfg, cfg)
    keys = jax.random.split(k_noise, steps)
    pose0 = scene.pose(state)
    (state, _, _), (poses, actions, collided, nc) = jax.lax.scan(
        body, (state, jnp.int32(0), jnp.float32(0.0)), keys)
    poses = jnp.concatenate([pose0[None], poses], 0)
    completed = nc[-1] >= 4
    done_t = jnp.where(completed, jnp.argmax(nc >= 4), steps).astype(jnp.int32)
    return Rollout(pose=poses, action=actions, collided=collided, next_corner=nc, path=path,
                   completed=completed, done_t=done_t, collisions=state.collisions)


def future_positions(poses: jax.Array, t: jax.Array, steps_per_s: int) -> jax.Array:
    """Positions at +1 ... +5 s after step ``t`` in the robot frame of step ``t``.

    Args:
      poses: [T + 1, 3] (x, y, yaw); indices past the end are clipped to the last pose.
      t: int32 step index.
    Returns:
      [10] float32 (x1, y1, ..., x5, y5), metres; x forward, y left.
    """
    idx = jnp.minimum(t + steps_per_s * jnp.arange(1, N_FUTURE + 1), poses.shape[0] - 1)
    rel = poses[idx, :2] - poses[t, :2]
    c, s = jnp.cos(poses[t, 2]), jnp.sin(poses[t, 2])
    local = jnp.stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1]], -1)
    return local.reshape(-1)


@functools.partial(jax.jit, static_argnums=(0, 1))
def batch_rollout(scene: hk.HuskyScene, cfg: DemoConfig, keys: jax.Array,
                  layouts: hk.Layout) -> Rollout:
    """`rollout` vmapped over worlds: ``keys [B]``, ``layouts`` with a leading [B] axis."""
    return jax.vmap(functools.partial(rollout, scene, cfg))(keys, layouts)
