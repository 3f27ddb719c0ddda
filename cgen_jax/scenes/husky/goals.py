"""Goals t_r for the Husky counterfactuals: straight rays from the robot at an angle theta.

A goal is the paper's "vertical line" turned by theta from the robot's heading: five points
1 s apart at the demonstrated speed, in the robot frame (x forward, y left, metres), [5, 2]
(flattened [10] where the predictor needs it). theta > 0 turns left. L_p = d_p(P(x), t_r).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from cgen_jax.losses import d_p

MAX_THETA_DEG = 45.0


def _check_theta(theta_deg) -> None:
    try:
        t = np.asarray(theta_deg, np.float64)
    except (TypeError, jax.errors.TracerArrayConversionError):
        return  # traced: checked by the caller's concrete inputs
    if not np.all(np.isfinite(t)) or np.any(np.abs(t) > MAX_THETA_DEG):
        raise ValueError(f"goal angle must be finite and within ±{MAX_THETA_DEG:g}°, got "
                         f"{theta_deg}")


def ray_goal(theta_deg, speed_mps, n_points: int = 5, dt_s: float = 1.0) -> jax.Array:
    """The goal at ``theta_deg`` (scalar or [...]) from the heading. Returns [..., 5, 2]."""
    _check_theta(theta_deg)
    th = jnp.deg2rad(jnp.asarray(theta_deg, jnp.float32))[..., None]
    r = speed_mps * dt_s * jnp.arange(1, n_points + 1, dtype=jnp.float32)
    return jnp.stack([r * jnp.cos(th), r * jnp.sin(th)], -1)


def goal_grid(n: int, speed_mps, max_deg: float = MAX_THETA_DEG) -> tuple[jax.Array, jax.Array]:
    """``n`` evenly spaced goals over [-max_deg, max_deg]: (thetas [n] degrees, goals [n, 5, 2])."""
    if n < 1:
        raise ValueError(f"need at least one goal, got n={n}")
    thetas = jnp.linspace(-max_deg, max_deg, n) if n > 1 else jnp.zeros((1,))
    return thetas, ray_goal(thetas, speed_mps)


def goal_loss(prediction: jax.Array, goal: jax.Array) -> jax.Array:
    """L_p = d_p(P(x), t_r): MSE between a prediction [10] (or [5, 2]) and a goal [5, 2]."""
    return d_p(jnp.reshape(prediction, (-1,)), jnp.reshape(goal, (-1,)))


def demonstrated_speed(waypoints: np.ndarray) -> float:
    """Mean distance between successive +1 s label points of moving samples: m/s."""
    w = np.asarray(waypoints, np.float64).reshape(-1, 5, 2)
    step = np.linalg.norm(np.diff(np.concatenate([np.zeros((len(w), 1, 2)), w], 1), axis=1),
                          axis=-1)
    moving = step.mean(1) > 0.2
    return float(step[moving].mean()) if moving.any() else 0.0
