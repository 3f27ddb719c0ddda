"""Where a step of the scene-space search spends its time, and what the sweep's speed target asks.

    python benchmarks/scene_profile.py [--preset quick|gpu] [--batch 256] [--repeats 5]
                                       [--out FILE]

At ``--batch`` pairs of the preset's scene space (pose mode, the networks at random initial
weights as in ``benchmarks/scene_search.py``), each part of one search step is jitted, vmapped
over the batch and timed alone (median of ``--repeats`` calls, compile excluded):

- ``step``: what a step evaluates (the soft objective's value and gradient, and the projected
  deck's objective, ``search._evaluate``), Adam excluded;
- ``soft_render`` / ``soft_render_grad``: the relaxed deck drawn at the mid-anneal softness,
  forward alone and forward with its gradient in the deck variables;
  ``soft_render_grad_autodiff``: the same gradient through ``render.render_reference`` (the
  drawing differentiated by autodiff), against ``render``'s hand-written backward pass;
- ``hard_render``: the projected deck drawn exactly;
- ``controller`` / ``controller_grad``: the controller on the frames, forward alone and with its
  gradient in the frame;
- ``prices_grad``: the plausibility, edit and path prices with their gradient;
- with ``--bf16``, ``controller_bf16`` / ``controller_grad_bf16``: the controller's two passes
  with its params and frames cast to bfloat16 (computed in bfloat16), and how far its
  waypoints move from float32's (``bf16_waypoint_error_m``).

``--parts a,b`` times only those parts (the sweep's floor needs ``controller`` and
``controller_grad``; ``step`` gives the shares).

XLA's cost analysis (the CPU program: ``benchmarks/search.py``'s ``xla_cost``) counts each part's
FLOPs. From the controller's measured forward-and-gradient rate and the count, the report gives
the least time the paper-sized sweep (3 x 190 pairs x ``steps`` x ``restarts``, the preset's)
can take for the controller's passes alone, on this device, at the rate measured here. Writes
JSON to ``--out`` (default ``benchmarks/results/scene_profile_<preset>_<platform>.json``).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from scene_search import N_CONTROLLERS, N_GOALS, N_SCENARIOS, SPEED_MPS, _decks, _git, _versions  # noqa: E402
from search import _models, xla_cost  # noqa: E402

from cgen_jax import search  # noqa: E402
from cgen_jax.control import predictors as pr  # noqa: E402
from cgen_jax.io import write_json  # noqa: E402
from cgen_jax.pipelines import husky, husky_scene  # noqa: E402
from cgen_jax.scenes import render as rd  # noqa: E402
from cgen_jax.scenes.husky import goals as gl  # noqa: E402
from cgen_jax.scenes.husky import sim as hk  # noqa: E402
from cgen_jax.scenes.husky import space as hs  # noqa: E402


def _time(f, args, repeats: int) -> float:
    jax.block_until_ready(f(*args))  # compiles
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(f(*args))
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="quick", choices=list(husky.PRESETS))
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--no-flops", action="store_true", help="skip XLA's CPU cost analysis")
    p.add_argument("--bf16", action="store_true", help="also time the controller in bfloat16")
    p.add_argument("--parts", default=None, help="comma-separated parts to time (default all)")
    p.add_argument("--out", default=None)
    args = p.parse_args(argv)
    cfg = husky.get_config(args.preset)
    ss = cfg.scene_search
    scfg = ss.search
    scene = hk.HuskyScene(cfg.scene)
    space = husky_scene.scene_space(scene, ss.space)
    size = cfg.scene.image_size
    (_, critic, predict), _, p0 = _models(cfg, jax.random.key(0))
    params = search.SearchParams(None, p0.critic, pr.module(cfg.controller).init(
        jax.random.key(1), jnp.zeros((1, size, size, 3)))["params"])
    _, goal_grid = gl.goal_grid(N_GOALS, SPEED_MPS)
    layouts, poses = _decks(scene, jax.random.key(2), args.batch)
    xs = hs.instances(space, layouts, poses)
    goals = jnp.asarray(goal_grid)[np.arange(args.batch) % N_GOALS]
    zs = jax.vmap(lambda x, k: hs.random_edit(space, x, k))(
        xs, jax.random.split(jax.random.key(3), args.batch))
    frac = 0.5

    def evaluate(x, g, z, hard=False):
        return search._evaluate(space, critic, predict, params, scfg, x, g, None, z, frac,
                                hard=hard)[0]

    def step(x, g, z):
        return jax.value_and_grad(evaluate, 2)(x, g, z), evaluate(x, g, z, True)

    def soft(x, z):
        return space.render(None, x, z, None, frac, scfg)

    w = jax.random.uniform(jax.random.key(4), (size, size, 3))
    soft_grad = jax.value_and_grad(lambda x, z: jnp.sum(soft(x, z) * w), 1)

    def by_autodiff(f):  # traced with render.render_reference in render's place
        def g(*a):
            saved, rd.render = rd.render, rd.render_reference
            try:
                return f(*a)
            finally:
                rd.render = saved
        return g
    hard = lambda x, z: space.render(None, x, z, None, 1.0, scfg, hard=True)  # noqa: E731
    one = lambda pp, im: predict(pp, im[None])[0]  # noqa: E731
    wp = jax.random.uniform(jax.random.key(5), (10,))
    ctrl_grad = jax.value_and_grad(lambda im, pp: jnp.sum(one(pp, im).reshape(-1) * wp))

    def prices(x, g, z):
        price = space.price(None, x, z, None, frac)
        return price + space.goal_terms(lambda im: one(params.predictor, im), None, x, z, g,
                                        frac, scfg)

    images = jax.vmap(soft)(xs, zs)
    v = jax.vmap
    parts = {  # name: (function of the batch, its arguments)
        "step": (v(step), (xs, goals, zs)),
        "soft_render": (v(soft), (xs, zs)),
        "soft_render_grad": (v(soft_grad), (xs, zs)),
        "soft_render_grad_autodiff": (v(by_autodiff(soft_grad)), (xs, zs)),
        "hard_render": (v(hard), (xs, zs)),
        "controller": (v(one, (None, 0)), (params.predictor, images)),
        "controller_grad": (v(ctrl_grad, (0, None)), (images, params.predictor)),
        "prices_grad": (v(jax.value_and_grad(prices, 2)), (xs, goals, zs)),
    }
    if args.bf16:
        bf = lambda t: jax.tree.map(lambda a: a.astype(jnp.bfloat16), t)  # noqa: E731
        p16, im16 = bf(params.predictor), bf(images)
        parts["controller_bf16"] = (v(one, (None, 0)), (p16, im16))
        parts["controller_grad_bf16"] = (v(ctrl_grad, (0, None)), (im16, p16))
    if args.parts:
        want = args.parts.split(",")
        if unknown := sorted(set(want) - set(parts)):
            raise SystemExit(f"unknown parts {unknown}: choose from {sorted(parts)}")
        parts = {k: parts[k] for k in want}
    res = {"benchmark": "scene_profile", "device": str(jax.devices()[0].device_kind),
           "platform": jax.default_backend(), "versions": _versions(), **_git(),
           "date": time.strftime("%Y-%m-%d %H:%M:%S"),
           "command": "python benchmarks/scene_profile.py " + " ".join(
               sys.argv[1:] if argv is None else argv),
           "settings": {"preset": args.preset, "image_size": size, "batch": args.batch,
                        "repeats": args.repeats, "n_slots": space.n_slots,
                        "steps": scfg.steps, "restarts": ss.restarts,
                        "timing": "median of repeats, compile excluded"}, "parts": {}}
    out = Path(args.out or f"benchmarks/results/scene_profile_{args.preset}_"
                           f"{res['platform']}.json")
    print(f"{res['device']}, JAX {jax.__version__}, preset {args.preset} ({size} px), "
          f"batch {args.batch}", flush=True)
    for name, (f, a) in parts.items():
        s = _time(jax.jit(f), a, args.repeats)
        row = {"s": s, "us_per_instance": 1e6 * s / args.batch}
        if not args.no_flops:
            row["mflop_per_instance"] = float(xla_cost(f, *a)["flops"]) / args.batch / 1e6
            row["gflops"] = row["mflop_per_instance"] * args.batch / s / 1e3
        res["parts"][name] = row
        print(f"  {name:26s} {row['us_per_instance']:9.1f} us/instance"
              + (f"  {row['mflop_per_instance']:8.2f} MFLOP  {row['gflops']:8.1f} GFLOP/s"
                 if "gflops" in row else ""), flush=True)
        write_json(out, res)
    if args.bf16:
        w32 = jax.jit(v(one, (None, 0)))(params.predictor, images)
        w16 = jax.jit(v(one, (None, 0)))(p16, im16).astype(jnp.float32)
        err = np.linalg.norm(np.asarray(w32 - w16).reshape(-1, 5, 2), axis=-1).mean(-1)
        res["bf16_waypoint_error_m"] = {"mean": float(err.mean()), "max": float(err.max())}
        print(f"  bf16 vs f32 waypoints: mean {err.mean():.4f} m, max {err.max():.4f} m",
              flush=True)
    if {"soft_render_grad", "soft_render_grad_autodiff"} <= set(res["parts"]):
        r = (res["parts"]["soft_render_grad_autodiff"]["us_per_instance"]
             / res["parts"]["soft_render_grad"]["us_per_instance"])
        res["render_backward_speedup"] = r
        print(f"  the renderer's hand-written backward pass: {r:.1f}x autodiff's", flush=True)
    if "step" in res["parts"]:
        st = res["parts"]["step"]["us_per_instance"]
        res["share_of_step"] = {k: r["us_per_instance"] / st for k, r in res["parts"].items()
                                if k != "step"}
    # the sweep: every instance-step needs the controller forward and gradient (soft) and one
    # forward more (the projected deck), at the rate measured here
    n = N_CONTROLLERS * N_SCENARIOS * N_GOALS * scfg.steps * ss.restarts
    c = res["parts"]
    res["sweep"] = {"instance_steps": n, "steps": scfg.steps, "restarts": ss.restarts}
    for tag in ("", "_bf16"):
        if {"controller" + tag, "controller_grad" + tag} <= set(c):
            us = c["controller_grad" + tag]["us_per_instance"] + c["controller" + tag][
                "us_per_instance"]
            res["sweep"]["controller_only" + tag + "_s"] = n * us * 1e-6
    if "step" in c:
        res["sweep"]["step_parts_s"] = n * c["step"]["us_per_instance"] * 1e-6
    if "mflop_per_instance" in c.get("controller", {}):
        res["sweep"]["controller_tflop"] = n * (c["controller_grad"]["mflop_per_instance"] +
                                                c["controller"]["mflop_per_instance"]) / 1e6
    print(f"sweep of {n:,} instance-steps: " + ", ".join(
        f"{k[:-2]} {v_:.2f} s" for k, v_ in res["sweep"].items() if k.endswith("_s")),
        flush=True)
    write_json(out, res)
    return res


if __name__ == "__main__":
    main()
