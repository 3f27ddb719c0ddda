"""Batched closed-loop Husky scene steps per second in MJX against a plain MuJoCo (C) loop.

    python benchmarks/sim_throughput.py [--batch 1 16 64 256] [--steps 50] [--out DIR]

One control step = the demonstrator's pure-pursuit policy, 10 physics steps and the egocentric
64x64 render (MJX, closed loop, jitted ``lax.scan`` vmapped over B worlds). The reference is
the same MJCF stepped by MuJoCo's C library in a Python loop over worlds (mj_step, one thread),
replaying the actions the MJX worlds took, *without* rendering (which flatters the reference).
Also reported: MJX physics alone (the same action replay); the learned controller's closed
loop (``mpc.batch_rollout``: render, the preset's CNN predictor, waypoint tracking, MJX; the
predictor at its initial weights, whose values do not change the time), in control steps per
second; and the verification stage (``scenes.husky.verify.verify_husky``: parse each frame, rebuild
its deck, drive the controller 5 s from the scenario's pose in the original and the rebuilt
scene, one batched rollout) in scenes per second, on unmodified frames rendered at the tours'
start poses (all realisable: the full path). Ratios are measured in one run, on one machine;
the JSON and the table name the device.
"""

from __future__ import annotations

import argparse
import platform
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from cgen_jax.control import predictors as pr
from cgen_jax.io import write_json
from cgen_jax.pipelines import husky
from cgen_jax.scenes.husky import verify as vh
from cgen_jax.scenes.husky import controller as mpc
from cgen_jax.scenes.husky import demos as dm
from cgen_jax.scenes.husky import sim as hk


def _time(fn, *args, repeat: int = 3) -> float:
    jax.block_until_ready(fn(*args))  # compile + warm up
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - t0)
    return best


def make_closed_loop(scene: hk.HuskyScene, cfg: dm.DemoConfig, steps: int):
    """(keys [B], layouts [B]) -> actions [B, T, 2], image checksums [B, T]: policy, physics and
    render at every control step."""

    def one(key, layout):
        path = dm.plan_path(key, scene.cfg, cfg, layout)
        state = scene.reset(key, layout)

        def body(carry, _):
            state, i_hat = carry
            pose = scene.pose(state)
            alpha, dist, i_hat, _ = dm.pure_pursuit(pose, path, i_hat, cfg.lookahead_m,
                                                    cfg.path_ds_m)
            action = dm.pursuit_command(alpha, dist, cfg.speed)
            image = scene.render(state)  # the controller's camera, as the MPC will use it
            state = scene.step(state, action)
            return (state, i_hat), (action, image.sum())

        _, out = jax.lax.scan(body, (state, jnp.int32(0)), None, length=steps)
        return out

    return jax.jit(jax.vmap(one))


def make_physics_only(scene: hk.HuskyScene):
    def one(key, layout, actions):
        state = scene.reset(key, layout)
        state, _ = jax.lax.scan(lambda s, a: (scene.step(s, a), None), state, actions)
        return state.data.qpos

    return jax.jit(jax.vmap(one))


def controller(preset: str):
    """The preset's scene, its controller's predictor and initial params."""
    cfg = husky.get_config(preset)
    scene = hk.HuskyScene(cfg.scene)
    size = cfg.scene.image_size
    params = pr.module(cfg.controller).init(jax.random.key(0),
                                            jnp.zeros((1, size, size, 3)))["params"]
    return scene, pr.apply_fn(cfg.controller), params


def verify_rate(scene: hk.HuskyScene, predict, params, n: int, repeat: int = 3) -> dict:
    """Scenes per second of ``verify_husky`` on ``n`` unmodified frames: the best of
    ``repeat`` timed calls after one that compiles (as ``_time``)."""
    keys = jax.random.split(jax.random.key(7), n)
    layouts = hk.sample_layouts(scene, keys, "cones+barriers")
    poses = jax.vmap(lambda k, lay: scene.pose(scene.reset(k, lay)))(keys, layouts)
    frames = np.asarray(jax.vmap(scene.render_pose)(layouts, poses))
    goals = np.zeros((n, 5, 2), np.float32)
    goals[:, :, 0] = np.arange(1, 6)
    layouts, poses = jax.device_get(layouts), np.asarray(poses)
    run = lambda: vh.verify_husky(scene, predict, params, frames, layouts, poses, goals)  # noqa: E731
    out = run()  # compile
    t = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        run()
        t = min(t, time.perf_counter() - t0)
    return {"scenes": n, "scenes_per_s": n / t, "timed_calls": repeat,
            "realisable": float(out["realisable"].mean())}


def c_loop(scene: hk.HuskyScene, layouts, actions: np.ndarray) -> float:
    """Seconds for MuJoCo C to replay ``actions [B, T, 2]`` world after world."""
    m = scene.mj_model
    d = mujoco.MjData(m)
    pos, quat = jax.vmap(scene.mocap)(layouts)
    pos, quat = np.asarray(pos), np.asarray(quat)
    start = np.asarray(scene.corners[0])
    t0 = time.perf_counter()
    for b in range(actions.shape[0]):
        mujoco.mj_resetData(m, d)
        d.qpos[:] = [start[0], start[1], np.pi / 2]
        d.mocap_pos[:], d.mocap_quat[:] = pos[b], quat[b]
        for v, w in actions[b]:
            yaw = d.qpos[2]
            d.ctrl[:] = [v * np.cos(yaw), v * np.sin(yaw), w]
            for _ in range(scene.cfg.substeps):
                mujoco.mj_step(m, d)
    return time.perf_counter() - t0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--batch", type=int, nargs="+", default=[1, 16, 64, 256])
    p.add_argument("--steps", type=int, default=50, help="control steps per rollout")
    p.add_argument("--c-worlds", type=int, default=16, help="worlds the C loop steps")
    p.add_argument("--preset", default="quick", choices=list(husky.PRESETS),
                   help="the Husky preset whose scene and controller the MPC loop and the "
                        "verification use")
    p.add_argument("--verify", type=int, default=64, help="scenes the verification checks")
    p.add_argument("--out", default="benchmarks/results")
    args = p.parse_args(argv)

    scene, cfg = hk.HuskyScene(), dm.DemoConfig()
    device = jax.devices()[0]
    name = device.device_kind if device.platform != "cpu" else (
        f"cpu ({platform.processor() or platform.machine()}, {jax.local_device_count()} "
        f"device, {__import__('os').cpu_count()} cores)")
    closed, physics = make_closed_loop(scene, cfg, args.steps), make_physics_only(scene)
    c_scene, predict, c_params = controller(args.preset)
    mpc_cfg = mpc.MPCConfig(horizon_s=args.steps * c_scene.cfg.control_dt_s)
    mpc_loop = lambda keys, layouts: mpc.batch_rollout(  # noqa: E731
        c_scene, predict, mpc_cfg, c_params, keys, layouts)["progress"]
    rows = []
    for b in args.batch:
        keys = jax.random.split(jax.random.key(b), b)
        layouts = hk.sample_layouts(scene, keys, "cones+barriers")
        t_closed = _time(closed, keys, layouts)
        actions, _ = closed(keys, layouts)
        t_phys = _time(physics, keys, layouts, actions)
        c_layouts = hk.sample_layouts(c_scene, keys, "cones+barriers")
        t_mpc = _time(mpc_loop, keys, c_layouts)
        rows.append({"batch": b, "closed_loop_steps_per_s": b * args.steps / t_closed,
                     "physics_only_steps_per_s": b * args.steps / t_phys,
                     "mpc_closed_loop_steps_per_s": b * args.steps / t_mpc})
        print(f"B={b:5d}  MJX closed loop {rows[-1]['closed_loop_steps_per_s']:10.0f} steps/s   "
              f"MJX physics only {rows[-1]['physics_only_steps_per_s']:10.0f} steps/s   "
              f"learned controller's loop {rows[-1]['mpc_closed_loop_steps_per_s']:10.0f} "
              f"steps/s", flush=True)
    ver = verify_rate(c_scene, predict, c_params, args.verify)
    print(f"verification: {ver['scenes_per_s']:.1f} scenes/s over {ver['scenes']} scenes "
          f"(realisable {ver['realisable']:.2f})")
    # The C loop replays the first worlds of the last (largest) batch.
    acts = np.asarray(actions[: args.c_worlds])
    lays = jax.tree.map(lambda a: a[: args.c_worlds], layouts)
    t_c = c_loop(scene, lays, acts)
    c_rate = acts.shape[0] * acts.shape[1] / t_c
    best = max(rows, key=lambda r: r["closed_loop_steps_per_s"])
    result = {
        "device": name, "jax": jax.__version__, "mujoco": mujoco.__version__,
        "control_step": f"{scene.cfg.substeps} physics steps of {scene.cfg.timestep_s} s + "
                        f"pure pursuit + {scene.cfg.image_size}x{scene.cfg.image_size} render",
        "rows": rows, "c_loop_steps_per_s": c_rate, "c_loop_worlds": int(acts.shape[0]),
        "controller_preset": args.preset, "controller_image_size": c_scene.cfg.image_size,
        "verification": ver,
        "best_batch": best["batch"],
        "ratio_closed_loop_vs_c": best["closed_loop_steps_per_s"] / c_rate,
        "ratio_physics_only_vs_c": max(r["physics_only_steps_per_s"] for r in rows) / c_rate,
    }
    print(f"MuJoCo C loop (no render): {c_rate:.0f} steps/s over {acts.shape[0]} worlds")
    print(f"best MJX closed loop / C: {result['ratio_closed_loop_vs_c']:.2f}x at "
          f"B={best['batch']} on {name}")
    tag = "gpu" if device.platform == "gpu" else "cpu"
    write_json(Path(args.out) / f"sim_throughput_{tag}.json", result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
