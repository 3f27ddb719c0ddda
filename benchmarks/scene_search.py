"""Throughput of the scene-space search (``scenes.husky.space.SceneSpace``), measured in one run.

    python benchmarks/scene_search.py [--preset quick|gpu] [--steps K] [--restarts R]
                                      [--loop-steps K2] [--batch 256] [--loop 16]
                                      [--repeats N] [--no-latent] [--out FILE]

1. **The paper-sized sweep**: 3 controllers x 10 scenarios x 19 goals (190 pairs a
   controller), ``--steps`` steps, ``--restarts`` searches a pair (batched with the pairs:
   ``batch_search(..., restarts=R)``), in the preset's scene space
   (``SceneSearchConfig.space``, the "pose" mode) with its search settings
   (``SceneSearchConfig.search``, steps replaced). One ``batch_search`` call per controller,
   as ``pipelines.husky.run`` does (the three share one program: params are arguments). The
   first call (controller a) compiles and is timed alone; the steady state is the median of
   ``--repeats`` sweeps of all three controllers back to back, each with fresh keys.
2. **Batched vs looped**: ``--batch`` instances in one ``batch_search`` (restarts 1,
   ``--loop-steps`` steps) against a Python loop calling a jitted ``single_search`` (one
   ``lax.scan``) once per instance, the paper's per-instance way: the loop is timed over the
   first ``--loop`` instances (compile excluded, median of ``--repeats``) and scaled to the
   batch; the ratio is loop / batch.
3. **The latent path** on the same pairs (the originals' rendered frames), the same steps and
   controllers: ``batch_search`` in the VAE latent (``--latent-restarts``, default 1 as in the
   latent pipeline), timed the same way (skipped with ``--no-latent``).

The networks are the preset's architectures at random initial weights (``benchmarks/search.py``'s
``_models``; three predictor param sets for the three controllers): a search's time does not
depend on the weights' values. Decks are drawn by ``scenes.husky.sim.sample_layouts``
("cones+barriers"), robot poses on the walkway's centre-line at uniform random arc lengths, heading along it; goals
are the pipeline's 19 rays over [-45°, 45°] at the quick run's demonstrated speed. ``SearchConfig
.loop`` is left "auto" (a host loop over one jitted step on the CPU, one ``lax.scan`` elsewhere).
Prints one line per measurement and writes JSON (settings, device, versions, git commit, every
time in ``*_s`` fields, the ratios) to ``--out`` (default
``benchmarks/results/scene_search_<preset>_<platform>.json``) after every measurement. The
scene imports MuJoCo (``scenes.husky.sim``): a machine without it needs the ``mujoco`` and
``mujoco-mjx`` wheels.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.metadata
import json
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from cgen_jax import search
from cgen_jax.control import predictors as pr
from cgen_jax.io import write_json
from cgen_jax.pipelines import husky, husky_scene
from cgen_jax.scenes.husky import goals as gl
from cgen_jax.scenes.husky import sim as hk
from cgen_jax.scenes.husky import space as hs

sys.path.insert(0, str(Path(__file__).parent))
from search import _models  # noqa: E402  (beside this script)

N_CONTROLLERS, N_SCENARIOS, N_GOALS = 3, 10, 19
SPEED_MPS = 0.885  # the demonstrated speed of docs/results/husky_quick (spaces the goal rays)
PACKAGES = ("jax", "jaxlib", "flax", "optax", "mujoco", "mujoco-mjx")


def _versions() -> dict:
    out = {}
    for name in PACKAGES:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = None
    return out


def _git() -> dict:
    """The commit of the checkout this script is in and whether its tree is clean (None for
    both where it is no git repository or git is missing)."""
    root = Path(__file__).resolve().parent.parent

    def git(*a):
        return subprocess.run(["git", "-C", str(root), *a], capture_output=True, text=True,
                              check=True, timeout=30).stdout.strip()

    try:
        return {"commit": git("rev-parse", "HEAD"), "clean": git("status", "--porcelain") == ""}
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "clean": None}


def _decks(scene: hk.HuskyScene, key, n: int):
    """``n`` "cones+barriers" decks and robot poses [n, 3] on the walkway's centre-line (uniform
    arc length, heading along the loop)."""
    k_lay, k_s = jax.random.split(key)
    layouts = hk.sample_layouts(scene, jax.random.split(k_lay, n), "cones+barriers")
    s = jax.random.uniform(k_s, (n,), maxval=hk.loop_length(scene.cfg))
    xy, heading = hk.loop_point(scene.cfg, s, 0.0)
    return layouts, jnp.concatenate([xy, heading[:, None]], -1)


def _timed(fn, repeats: int) -> tuple[float, list[float]]:
    """(seconds of ``fn(0)``, the compiling call; seconds of ``fn(1)`` .. ``fn(repeats)``):
    ``fn(i)`` draws its keys from ``i``, so every call is a fresh search of the same shapes."""
    def one(i):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(i))
        return time.perf_counter() - t0
    first = one(0)
    return first, [one(i) for i in range(1, repeats + 1)]


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="quick", choices=list(husky.PRESETS))
    p.add_argument("--steps", type=int, default=500, help="steps of a sweep's search")
    p.add_argument("--restarts", type=int, default=None,
                   help="searches per pair in the sweep (default: the preset's "
                        "scene_search.restarts)")
    p.add_argument("--loop-steps", type=int, default=50,
                   help="steps of a search in the batched-vs-looped comparison")
    p.add_argument("--batch", type=int, default=256, help="instances of the batched search")
    p.add_argument("--loop", type=int, default=16, help="instances timed in the loop")
    p.add_argument("--repeats", type=int, default=3, help="timed calls after the compiling one")
    p.add_argument("--no-latent", action="store_true", help="skip the latent path's sweep")
    p.add_argument("--latent-restarts", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=None)
    args = p.parse_args(argv)
    if args.repeats < 1 or args.loop < 1 or args.batch < args.loop:
        p.error("need --repeats >= 1 and 1 <= --loop <= --batch")
    cfg = husky.get_config(args.preset)
    ss = cfg.scene_search
    restarts = ss.restarts if args.restarts is None else args.restarts
    scfg = dataclasses.replace(ss.search, steps=args.steps)
    scfg_loop = dataclasses.replace(ss.search, steps=args.loop_steps)
    lcfg = dataclasses.replace(cfg.search, steps=args.steps)  # the latent path's
    scene = hk.HuskyScene(cfg.scene)
    space = husky_scene.scene_space(scene, ss.space)
    size = cfg.scene.image_size

    # the networks: the critic (and the VAE, for the latent path) of benchmarks/search.py, and
    # three predictor param sets of the preset's controller architecture
    key = jax.random.key(args.seed)
    k_models, k_ctrl, k_decks, k_loop, k_sweep = jax.random.split(key, 5)
    (decode, critic, predict), encode, p0 = _models(cfg, k_models)
    x1 = jnp.zeros((1, size, size, 3))
    ctrl = [pr.module(cfg.controller).init(k, x1)["params"]
            for k in jax.random.split(k_ctrl, N_CONTROLLERS)]
    scene_params = [search.SearchParams(None, p0.critic, c) for c in ctrl]

    # the sweep's pairs: scenario-major, 10 decks x 19 goal rays
    _, goal_grid = gl.goal_grid(N_GOALS, SPEED_MPS)
    layouts, poses = _decks(scene, k_decks, N_SCENARIOS)
    idx, goals = search.pairs(N_SCENARIOS, goal_grid)
    xs = hs.instances(space, jax.tree.map(lambda a: a[idx], layouts), poses[idx])
    n_pairs = len(idx)

    res = {"benchmark": "scene_search", "device": str(jax.devices()[0].device_kind),
           "platform": jax.default_backend(), "devices": jax.device_count(),
           "host": platform.processor() or platform.machine(), "python": platform.python_version(),
           "versions": _versions(), **_git(), "date": time.strftime("%Y-%m-%d %H:%M:%S"),
           "command": "python benchmarks/scene_search.py " + " ".join(
               sys.argv[1:] if argv is None else argv),
           "settings": {"preset": args.preset, "image_size": size, "seed": args.seed,
                        "controllers": N_CONTROLLERS, "scenarios": N_SCENARIOS,
                        "goals": N_GOALS, "pairs_per_controller": n_pairs,
                        "goal_speed_mps": SPEED_MPS, "regime": "cones+barriers",
                        "steps": args.steps, "restarts": restarts,
                        "loop_steps": args.loop_steps, "batch": args.batch,
                        "loop_instances": args.loop, "repeats": args.repeats,
                        "latent": not args.no_latent, "latent_restarts": args.latent_restarts,
                        "loop": scfg.resolved_loop(), "scene_search": scfg,
                        "scene_space": ss.space, "latent_search": lcfg,
                        "n_slots": space.n_slots,
                        "timing": "first call (compiles) alone; steady = median of repeats, "
                                  "fresh keys each, jax.block_until_ready"}}
    out = Path(args.out or f"benchmarks/results/scene_search_{args.preset}_"
                           f"{res['platform']}.json")
    print(f"{res['device']} ({res['platform']}), JAX {jax.__version__}, preset {args.preset} "
          f"({size} px), {space.n_slots} slots, loop {scfg.resolved_loop()}", flush=True)

    # 1. the paper-sized sweep
    def sweep(i, first_only=False):
        outs = []
        for c, pc in enumerate(scene_params[:1] if first_only else scene_params):
            keys = jax.random.split(jax.random.fold_in(k_sweep, N_CONTROLLERS * i + c), n_pairs)
            outs.append(search.batch_search(space, critic, predict, pc, xs, goals, keys,
                                            cfg=scfg, restarts=restarts))
        return outs

    first, times = _timed(lambda i: sweep(i, first_only=i == 0), args.repeats)
    steady = statistics.median(times)
    n_search = N_CONTROLLERS * n_pairs * restarts
    res["sweep"] = {
        "calls": "one batch_search a controller, the three back to back",
        "searches_per_controller": n_pairs * restarts, "searches": n_search,
        "first_call_s": first, "compile_s": first - steady / N_CONTROLLERS,
        "steady_s": steady, "steady_runs_s": times, "per_controller_s": steady / N_CONTROLLERS,
        "searches_per_s": n_search / steady, "pairs_per_s": N_CONTROLLERS * n_pairs / steady,
        "instance_steps_per_s": n_search * args.steps / steady}
    s = res["sweep"]
    print(f"[sweep] {N_CONTROLLERS} controllers x {N_SCENARIOS} scenarios x {N_GOALS} goals x "
          f"{restarts} restarts = {n_search} searches of {args.steps} steps: first call "
          f"(controller a, compiles) {first:.2f} s (compile ~{s['compile_s']:.2f} s); steady "
          f"{steady:.2f} s for all 3 ({s['per_controller_s']:.2f} s a controller), "
          f"{s['searches_per_s']:.1f} searches/s, {s['instance_steps_per_s']:.0f} "
          f"instance-steps/s", flush=True)
    write_json(out, res)  # after every measurement: a run cut short keeps what it measured

    # 2. batched vs looped: `batch` instances, restarts 1, `loop_steps` steps
    n = args.batch
    lay_b, pose_b = _decks(scene, jax.random.fold_in(k_loop, 0), n)
    xs_b = hs.instances(space, lay_b, pose_b)
    goals_b = jnp.asarray(goal_grid)[jnp.arange(n) % N_GOALS]
    pa = scene_params[0]
    keys_of = lambda i: jax.random.split(jax.random.fold_in(k_loop, 1 + i), n)  # noqa: E731
    t_first_b, t_batch = _timed(lambda i: search.batch_search(
        space, critic, predict, pa, xs_b, goals_b, keys_of(i), cfg=scfg_loop), args.repeats)
    # params are an argument here as in batch_search (not constants folded into the program)
    single = jax.jit(lambda p, x, g, k: search.single_search(space, critic, predict, p, x, g,
                                                             k, cfg=scfg_loop))
    rows = [(jax.tree.map(lambda a, j=j: a[j], xs_b), goals_b[j]) for j in range(args.loop)]

    def loop(i):  # the instances sliced off the clock; i = 0 compiles on the first alone
        keys = keys_of(i)
        return [single(pa, x, g, keys[j]) for j, (x, g) in enumerate(rows[:1] if i == 0
                                                                     else rows)]

    t_first_s, t_loop = _timed(loop, args.repeats)
    batch_s, loop_part_s = statistics.median(t_batch), statistics.median(t_loop)
    loop_s = loop_part_s / args.loop * n
    res["batched_vs_looped"] = {
        "instances": n, "steps": args.loop_steps, "restarts": 1,
        "batch_loop": scfg_loop.resolved_loop(), "looped": "jitted single_search (lax.scan)",
        "batch_first_call_s": t_first_b, "batch_s": batch_s, "batch_runs_s": t_batch,
        "single_first_call_s": t_first_s, "loop_timed_instances": args.loop,
        "loop_timed_s": loop_part_s, "loop_timed_runs_s": t_loop,
        "loop_per_instance_s": loop_part_s / args.loop,
        "loop_s": loop_s, "loop_s_is_scaled": f"from {args.loop} of {n} instances",
        "batch_searches_per_s": n / batch_s, "loop_searches_per_s": args.loop / loop_part_s,
        "ratio_loop_over_batch": loop_s / batch_s}
    print(f"[batched vs looped] {n} instances x {args.loop_steps} steps: batch_search "
          f"{batch_s:.2f} s (first call {t_first_b:.2f} s); loop of jitted single_search "
          f"{1e3 * loop_part_s / args.loop:.1f} ms an instance ({args.loop} timed) -> "
          f"{loop_s:.2f} s for {n}; loop / batch = {loop_s / batch_s:.1f}x", flush=True)
    write_json(out, res)

    # 3. the latent path: the same pairs (their rendered frames), steps and controllers
    if not args.no_latent:
        lat_params = [p0._replace(predictor=c) for c in ctrl]
        images = xs.image

        def latent(i, first_only=False):
            outs = []
            for c, pc in enumerate(lat_params[:1] if first_only else lat_params):
                keys = jax.random.split(jax.random.fold_in(k_sweep, 10_000 + N_CONTROLLERS * i
                                                           + c), n_pairs)
                outs.append(search.batch_search(decode, critic, predict, pc, images, goals,
                                                keys, cfg=lcfg, encode=encode,
                                                restarts=args.latent_restarts))
            return outs

        first_l, times_l = _timed(lambda i: latent(i, first_only=i == 0), args.repeats)
        steady_l = statistics.median(times_l)
        n_l = N_CONTROLLERS * n_pairs * args.latent_restarts
        res["latent_sweep"] = {
            "calls": "one batch_search a controller, the three back to back",
            "restarts": args.latent_restarts, "steps": args.steps, "searches": n_l,
            "first_call_s": first_l, "compile_s": first_l - steady_l / N_CONTROLLERS,
            "steady_s": steady_l, "steady_runs_s": times_l,
            "per_controller_s": steady_l / N_CONTROLLERS, "searches_per_s": n_l / steady_l,
            "instance_steps_per_s": n_l * args.steps / steady_l,
            "ratio_scene_sweep_over_latent_sweep": steady / steady_l,
            "ratio_scene_over_latent_per_search": (steady / n_search) / (steady_l / n_l)}
        r = res["latent_sweep"]
        print(f"[latent sweep] the same {N_CONTROLLERS * n_pairs} pairs x "
              f"{args.latent_restarts} restarts, {args.steps} steps, in the VAE latent: first "
              f"call {first_l:.2f} s; steady {steady_l:.2f} s for all 3, "
              f"{r['searches_per_s']:.1f} searches/s; scene / latent sweep = "
              f"{r['ratio_scene_sweep_over_latent_sweep']:.2f}x "
              f"({r['ratio_scene_over_latent_per_search']:.2f}x a search)", flush=True)
        write_json(out, res)
    print(f"wrote {out}")
    return res


if __name__ == "__main__":
    main()
    print(json.dumps({"ok": True}))
