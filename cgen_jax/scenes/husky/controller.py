"""Closed-loop MPC in MJX: render, predict the next five positions, track them, step.

At every control step the egocentric image is rendered, the learned predictor P gives the
robot's next five positions (+1..+5 s, robot frame), and a unicycle pure-pursuit law steers
towards the +1 s point at the speed it implies. The whole loop is one jitted ``lax.scan``; the
predictor's params are an argument (shared, not batched) and the loop vmaps over worlds.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from cgen_jax.scenes.husky import demos
from cgen_jax.scenes.husky import sim as hk


@dataclasses.dataclass(frozen=True)
class MPCConfig:
    horizon_s: float = 75.0
    min_lookahead_m: float = 0.3
    speed_limit: float = 1.0  # m/s


def waypoint_action(waypoints: jax.Array, cfg: MPCConfig) -> jax.Array:
    """(v, omega) towards the predicted +1 s point. ``waypoints [10]`` robot frame, metres.

    The operator's pure-pursuit law (`demos.pursuit_command`) onto p1, at the speed p1 implies:
    v = min(|p1| / 1 s, speed_limit) * cos(a)^2, omega = 2 v sin(a) / max(|p1|, min_lookahead_m),
    with a the bearing of p1."""
    p1 = waypoints[:2]
    dist = jnp.linalg.norm(p1)
    return demos.pursuit_command(jnp.arctan2(p1[1], p1[0]), dist,
                                 jnp.clip(dist, 0.0, cfg.speed_limit), cfg.min_lookahead_m)


def progress(scene_cfg: hk.HuskyConfig, xy: jax.Array, next_corner: jax.Array) -> jax.Array:
    """Fraction of the tour done in [0, 1]: corners reached plus the position along the side
    being driven, projected on the walkway centre-line."""
    c = jnp.asarray(hk.corners(scene_cfg))
    starts = jnp.asarray(hk.side_starts(scene_cfg))
    side = jnp.minimum(next_corner, 3)
    a, b = c[side], c[(side + 1) % 4]
    along = jnp.clip(jnp.dot(xy - a, b - a) / jnp.sum((b - a) ** 2), 0.0, 1.0)
    s = starts[side] + along * (starts[side + 1] - starts[side])
    return jnp.where(next_corner >= 4, 1.0, s / starts[-1])


def render_observation(scene: hk.HuskyScene, state: hk.State) -> jax.Array:
    """The controller's observation: the egocentric image ``[H, W, 3]`` (the default)."""
    return scene.render(state)


def rollout(scene: hk.HuskyScene, predict: Callable, cfg: MPCConfig, params, key: jax.Array,
            layout: hk.Layout, observe: Callable = render_observation,
            pose: jax.Array | None = None) -> dict:
    """One closed-loop tour (``cfg.horizon_s`` long). ``predict(params, observe(scene, state))
    -> [10]``; by default the observation is the rendered egocentric image ``[H, W, 3]``.
    ``pose = (x, y, yaw)`` starts the robot there instead of the tour's start corner.

    Returns {"pose" [T+1, 3], "waypoints" [T, 10], "collided" [T], "next_corner" [T],
    "completed", "collisions", "progress"}.
    """
    steps = int(round(cfg.horizon_s / scene.cfg.control_dt_s))
    state = scene.reset(key, layout, pose)

    def body(carry, _):
        state, best = carry
        wp = predict(params, observe(scene, state))
        done = state.next_corner >= 4
        state = scene.step(state, jnp.where(done, 0.0, waypoint_action(wp, cfg)))
        best = jnp.maximum(best, progress(scene.cfg, state.data.qpos[:2], state.next_corner))
        return (state, best), (scene.pose(state), wp, state.collided, state.next_corner)

    pose0 = scene.pose(state)
    (state, best), (poses, wps, collided, nc) = jax.lax.scan(
        body, (state, jnp.float32(0.0)), None, length=steps)
    return {"pose": jnp.concatenate([pose0[None], poses], 0), "waypoints": wps,
            "collided": collided, "next_corner": nc, "completed": nc[-1] >= 4,
            "collisions": state.collisions, "progress": best}


def kinematic_rollout(scene: hk.HuskyScene, policy: Callable, cfg: MPCConfig,
                      layout: hk.Layout, pose: jax.Array, *, softness=0.0) -> jax.Array:
    """The MPC loop of ``rollout`` with the robot as a unicycle instead of MJX: at each
    control step the frame at the pose is rendered (``softness`` and float masks as in
    ``HuskyScene.render_pose``), ``policy(image [H, W, 3]) -> [10]`` predicts, the same
    pure-pursuit law and limits give (v, ω), held for the control step. No contacts; pure and
    differentiable in the layout and the pose. Off contacts it follows the MJX drive to a few
    centimetres (``tests/test_control.py``). Returns the poses [T + 1, 3]."""
    sc = scene.cfg
    dt = sc.control_dt_s

    def body(p, _):
        a = waypoint_action(policy(scene.render_pose(layout, p, softness=softness)), cfg)
        v = jnp.clip(a[0], -sc.max_speed, sc.max_speed)
        w = jnp.clip(a[1], -sc.max_yaw_rate, sc.max_yaw_rate)
        p = jnp.stack([p[0] + v * jnp.cos(p[2]) * dt, p[1] + v * jnp.sin(p[2]) * dt,
                       p[2] + w * dt])
        return p, p

    steps = int(round(cfg.horizon_s / dt))
    pose = jnp.asarray(pose, jnp.float32)
    _, path = jax.lax.scan(body, pose, None, length=steps)
    return jnp.concatenate([pose[None], path], 0)


@functools.partial(jax.jit, static_argnames=("scene", "predict", "cfg", "observe"))
def batch_rollout(scene: hk.HuskyScene, predict: Callable, cfg: MPCConfig, params,
                  keys: jax.Array, layouts: hk.Layout,
                  observe: Callable = render_observation,
                  poses: jax.Array | None = None) -> dict:
    """`rollout` vmapped over worlds (``keys [B]``, ``layouts`` [B, ...], optional start
    ``poses [B, 3]``); params shared.

    ``scene``, ``predict``, ``cfg`` and ``observe`` are static: pass the same objects (or equal
    ones, such as ``predictors.apply_fn(cfg)``), not a new lambda per call, and a second call
    with the same shapes reuses the compiled loop."""
    one = functools.partial(rollout, scene, predict, cfg, params, observe=observe)
    if poses is None:
        return jax.vmap(one)(keys, layouts)
    return jax.vmap(lambda k, lay, p: one(k, lay, pose=p))(keys, layouts, poses)


def summarize(out: dict) -> dict:
    """Tour completion rate, mean collision steps, share of tours with a collision, mean
    progress, over a batch of rollouts."""
    out = jax.device_get(out)
    return {"completion_rate": float(np.mean(out["completed"])),
            "mean_collision_steps": float(np.mean(out["collisions"])),
            "tours_with_collision": float(np.mean(np.asarray(out["collisions"]) > 0)),
            "mean_progress": float(np.mean(out["progress"]))}
