"""MJX scenes: jitted reset / step over every scene, vmapped = per-world loop, physics checks."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cgen_jax.scenes.arm import sim as am
from cgen_jax.scenes.husky import sim as hk


@pytest.fixture(scope="module")
def husky_scene():
    return hk.HuskyScene()


@pytest.fixture(scope="module")
def arm_scene():
    return am.ArmScene()


def _scene_case(name, husky_scene, arm_scene):
    """(scene, layout sampler, an action, the state's pose) for each registered scene."""
    if name == "husky":
        return (husky_scene, lambda k: husky_scene.sample_layout(k, "cones+barriers"),
                jnp.array([0.8, 0.3]), lambda s: s.data.qpos)
    return (arm_scene, arm_scene.sample_layout, jnp.array([0.1, 0.05, 0.5]),
            lambda s: s.data.qpos)


SCENES = ["husky", "arm"]


@pytest.mark.parametrize("name", SCENES)
def test_jitted_reset_step_shapes_no_nan_and_vmap_matches_loop(name, husky_scene, arm_scene):
    """Batched reset / step against a per-instance loop. Layout sampling and reset, the
    scenes' users of keys, run under JAX's key-reuse checker (it raises on any reuse; ``step``
    takes no key)."""
    scene, sample, action, qpos = _scene_case(name, husky_scene, arm_scene)
    reset, step = jax.jit(scene.reset), jax.jit(scene.step)
    vreset, vstep = jax.jit(jax.vmap(scene.reset)), jax.jit(jax.vmap(scene.step, (0, None)))
    with jax.debug_key_reuse(True):
        k_layout, k_reset = jax.random.split(jax.random.key(3))
        layouts = jax.jit(jax.vmap(sample))(jax.random.split(k_layout, 3))
        keys = jax.random.split(k_reset, 3)
        batch = vreset(keys, layouts)
    for _ in range(3):
        batch = vstep(batch, action)
    keys = jax.random.split(k_reset, 3)  # the same keys again, outside the checker: the loop
    for i in range(3):
        s = reset(keys[i], jax.tree.map(lambda a, i=i: a[i], layouts))
        for _ in range(3):
            s = step(s, action)
        assert qpos(s).shape == (scene.mj_model.nq,)
        assert np.all(np.isfinite(np.asarray(qpos(s))))
        np.testing.assert_allclose(qpos(s), qpos(batch)[i], atol=1e-5)
        assert int(s.t) == 3
    img = jax.jit(jax.vmap(scene.render if name == "husky" else
                           (lambda st: arm_scene.render(st.layout))))(batch)
    assert img.shape == (3, 64, 64, 3) and img.dtype == jnp.float32
    assert float(img.min()) >= 0 and float(img.max()) <= 1


# ----------------------------------------------------------------------------- Husky
def _wall_of_barriers(scene: hk.HuskyScene, y: float) -> hk.Layout:
    """Two barriers side by side closing the left walkway at height ``y``."""
    layout = hk.empty_layout(scene.cfg)
    hx = scene.cfg.deck_half_m[0]
    bx = scene.cfg.barrier_half_m[0]
    xy = layout.barrier_xy.at[0].set([-hx + bx, y]).at[1].set([-hx + 3 * bx, y])
    mask = layout.barrier_mask.at[:2].set(True)
    return layout.replace(barrier_xy=xy, barrier_yaw=jnp.zeros_like(layout.barrier_yaw),
                          barrier_mask=mask)


def test_robot_cannot_drive_through_a_barrier(husky_scene):
    scene = husky_scene
    layout = _wall_of_barriers(scene, 0.0)
    x0 = -scene.cfg.deck_half_m[0] + scene.cfg.barrier_half_m[0]

    def body(s, _):
        s = scene.step(s, jnp.array([1.0, 0.0]))
        return s, s.data.qpos[1]

    @jax.jit
    def drive(layout):
        state = scene.reset(jax.random.key(0), layout)
        state = state.replace(data=state.data.replace(qpos=jnp.array([x0, -3.0, jnp.pi / 2])))
        return jax.lax.scan(body, state, None, length=40)  # 8 s at 1 m/s

    state, ys = drive(layout)
    face = -scene.cfg.barrier_half_m[1] - scene.cfg.robot_half_m[0]
    assert float(ys.max()) < face + 0.03  # stopped at the barrier's face (a few mm of contact)
    assert float(ys.max()) > face - 0.1  # ... after driving up to it
    assert int(state.collisions) > 0 and bool(state.collided)


def test_layout_regimes(husky_scene):
    keys = jax.random.split(jax.random.key(1), 64)
    cfg = husky_scene.cfg
    for regime in hk.REGIMES:
        lay = jax.jit(jax.vmap(lambda k, r=regime: hk.sample_layout(k, cfg, r)))(keys)
        n_cones, n_bars = int(lay.cone_mask.sum()), int(lay.barrier_mask.sum())
        assert not np.any(np.asarray(lay.cone_mask & lay.barrier_mask))  # one per slot
        if regime == "none":
            assert n_cones == n_bars == 0
        elif regime == "cones":
            assert n_cones > 0 and n_bars == 0
        else:
            assert n_cones > 0 and n_bars > 0
        # Every cone lies on a walkway: outside the equipment block, inside the railings.
        xy = np.asarray(lay.cone_xy)[np.asarray(lay.cone_mask)]
        hx, hy = cfg.deck_half_m
        inside_deck = (np.abs(xy[:, 0]) < hx) & (np.abs(xy[:, 1]) < hy)
        in_block = (np.abs(xy[:, 0]) < hx - cfg.walkway_m) & (np.abs(xy[:, 1]) < hy - cfg.walkway_m)
        assert inside_deck.all() and not in_block.any()
    with pytest.raises(ValueError, match="unknown regime"):
        hk.sample_layout(keys[0], cfg, "rocks")


def test_loop_geometry(husky_scene):
    cfg = husky_scene.cfg
    c = hk.corners(cfg)
    starts = hk.side_starts(cfg)
    xy, heading = hk.loop_point(cfg, jnp.asarray(starts[:4]))
    np.testing.assert_allclose(xy, c, atol=1e-5)  # each side begins at its corner
    np.testing.assert_allclose(heading[0], np.pi / 2, atol=1e-6)  # first side goes up (clockwise)
    out, _ = hk.loop_point(cfg, 1.0, 0.5)  # outward on the left side is -x
    np.testing.assert_allclose(out, c[0] + np.array([-0.5, 1.0]), atol=1e-5)


def test_robot_to_pixel_matches_renderer(husky_scene):
    cfg = husky_scene.cfg
    pose = jnp.array([2.0, -1.0, 0.4])
    cam = hk.rd.egocentric_camera(pose[:2], pose[2], cfg.view_m)
    local = np.array([[2.0, 0.5], [4.0, -1.0]])
    c, s = np.cos(0.4), np.sin(0.4)
    world = np.asarray(pose[:2]) + local @ np.array([[c, s], [-s, c]])
    np.testing.assert_allclose(hk.robot_to_pixel(cfg, local, 64),
                               hk.rd.world_to_pixel(cam, world, 64, 64), atol=1e-3)


# ----------------------------------------------------------------------------- arm
def test_arm_ik_reaches_commanded_points_within_1cm(arm_scene):
    scene, cfg = arm_scene, arm_scene.cfg
    pts = jnp.array([[x, y, cfg.table_z_m + cfg.hover_m] for x in (-0.35, 0.0, 0.35)
                     for y in (-0.35, 0.0, 0.35)])
    layout = scene.sample_layout(jax.random.key(0))

    def settle(p):
        s = scene.reset(jax.random.key(0), layout)
        s = jax.lax.fori_loop(0, 60, lambda _, s: scene.step(s, p), s)  # 3 s
        return scene.ee(s)

    ee = jax.jit(jax.vmap(settle))(pts)
    err = np.linalg.norm(np.asarray(ee - pts), axis=-1)
    assert err.max() < 0.01, err


def _hop_reference(layout: am.Layout, delta: float):
    """The hop rule, written plainly in Python over one layout."""
    objs = [(float(x), float(y), False) for (x, y), m in zip(np.asarray(layout.cube_xy),
                                                            np.asarray(layout.cube_mask)) if m]
    objs.append((float(layout.target_xy[0]), float(layout.target_xy[1]), True))
    objs.sort(key=lambda o: o[0])
    pos, margin = np.asarray(layout.start_xy, float), np.inf
    for x, y, is_target in objs:
        d = float(np.hypot(x - pos[0], y - pos[1]))
        margin = min(margin, abs(d - delta))
        if d >= delta:
            return d, False, margin
        pos = np.array([x, y])
        if is_target:
            return 0.0, True, margin
    raise AssertionError("the target is always the last object")


def test_hop_chain_matches_python_reference(arm_scene):
    cfg = arm_scene.cfg
    keys = jax.random.split(jax.random.key(7), 40)
    layouts = jax.jit(jax.vmap(lambda k: am.sample_layout(k, cfg)))(keys)
    chains = jax.jit(jax.vmap(lambda l: am.hop_chain(l, cfg.delta_m)))(layouts)
    for i in range(40):
        lay = jax.tree.map(lambda a, i=i: a[i], layouts)
        out, reached, margin = _hop_reference(lay, cfg.delta_m)
        assert bool(chains["reached_target"][i]) == reached
        assert float(chains["outcome"][i]) == pytest.approx(out, abs=1e-5)
        assert float(chains["margin"][i]) == pytest.approx(margin, abs=1e-5)


def test_arm_sampler_reachability_and_simulated_outcome(arm_scene):
    scene, cfg = arm_scene, arm_scene.cfg
    want = jnp.arange(8) % 2 == 0
    keys = jax.random.split(jax.random.key(2), 8)
    layouts = jax.jit(jax.vmap(lambda k, w: am.sample_layout(k, cfg, w)))(keys, want)
    chains = jax.jit(jax.vmap(lambda l: am.hop_chain(l, cfg.delta_m)))(layouts)
    np.testing.assert_array_equal(chains["reached_target"], want)
    final = jax.jit(jax.vmap(scene.follow))(keys, layouts, chains["waypoints"])["final_xy"]
    sim = jax.vmap(lambda l, f: am.simulated_outcome(l, f, cfg.reach_tol_m))(layouts, final)
    np.testing.assert_array_equal(sim["reached_target"], want)
    np.testing.assert_allclose(sim["outcome"], chains["outcome"], atol=0.01)


def test_arm_config_rejects_bad_values():
    with pytest.raises(ValueError, match="delta_m"):
        am.ArmConfig(delta_m=0.0)
    with pytest.raises(ValueError, match="min_cubes"):
        am.ArmConfig(min_cubes=6)


def test_importing_the_scenes_prints_nothing():
    """mjx's notice about its absent optional Warp backend is kept off stdout."""
    import subprocess
    import sys
    out = subprocess.run([sys.executable, "-c",
                          "import cgen_jax.scenes.husky.sim, cgen_jax.scenes.arm.sim"],
                         capture_output=True, text=True, check=True)
    assert out.stdout == ""


def test_runs_of_one_config_share_one_scene_and_compile_once():
    """``shared_scene``: equal configs give the same scene object, so a jitted function that
    takes the scene as a static argument compiles once across runs (a ``--seeds`` loop)."""
    import dataclasses

    cfg = hk.HuskyConfig(image_size=16)
    a, b = hk.shared_scene(cfg), hk.shared_scene(dataclasses.replace(cfg))
    assert a is b
    assert hk.shared_scene(dataclasses.replace(cfg, image_size=24)) is not a
    f = jax.jit(lambda scene, lay: scene.mocap(lay)[0].sum(), static_argnums=0)
    lay = a.sample_layout(jax.random.key(0), "cones")
    f(a, lay)
    n = f._cache_size()
    f(b, lay)
    assert f._cache_size() == n == 1
    f(hk.HuskyScene(cfg), lay)  # an equal scene built again: hashed by identity, compiled again
    assert f._cache_size() == 2
    assert hk.shared_scene() is hk.shared_scene(hk.HuskyConfig())
