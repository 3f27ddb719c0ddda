"""Controllers: the classical arm controller, predictors, goals and the closed-loop MPC."""

from __future__ import annotations

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cgen_jax import checkpoint, nets, train
from cgen_jax.control import predictors as pr
from cgen_jax.io import DataError, dumps
from cgen_jax.pipelines import controllers
from cgen_jax.scenes.arm import controller as classical
from cgen_jax.scenes.arm import sim as am
from cgen_jax.scenes.husky import goals
from cgen_jax.scenes.husky import controller as mpc
from cgen_jax.scenes.husky import demos as dm
from cgen_jax.scenes.husky import sim as hk
from tests.test_experiments import _check_provenance


@pytest.fixture(scope="module")
def arm_batch():
    scene = am.ArmScene()
    keys = jax.random.split(jax.random.key(5), 48)
    want = jnp.arange(48) % 2 == 0

    @jax.jit
    @jax.vmap
    def make(k, w):
        layout = am.sample_layout(k, scene.cfg, w)
        return layout, scene.render(layout), am.hop_chain(layout, scene.cfg.delta_m)

    layouts, images, chains = make(keys, want)
    return scene, jax.device_get(layouts), np.asarray(images), jax.device_get(chains)


def test_classical_controller_agrees_with_the_hop_rule(arm_batch):
    scene, layouts, images, chains = arm_batch
    res = classical.batch_classical(images, scene.cfg.delta_m, scene.cfg.table_half_m)
    verdict = (res["outcome"] == 0) == chains["reached_target"]
    assert verdict.mean() >= 0.95
    close = np.abs(res["outcome"] - chains["outcome"]) < 0.01
    assert close.mean() >= 0.95
    assert (res["n_objects"] == layouts.cube_mask.sum(1)).mean() >= 0.95
    # uint8 images give the same verdicts.
    res8 = classical.batch_classical((images * 255 + 0.5).astype(np.uint8), scene.cfg.delta_m,
                                     scene.cfg.table_half_m)
    assert ((res8["outcome"] == 0) == (res["outcome"] == 0)).mean() >= 0.97


def test_detect_objects_finds_centroids(arm_batch):
    scene, layouts, images, _ = arm_batch
    det = classical.detect_objects(images[0])
    start = classical.pixels_to_table(det["start"], 64, scene.cfg.table_half_m)
    target = classical.pixels_to_table(det["target"], 64, scene.cfg.table_half_m)
    np.testing.assert_allclose(start, layouts.start_xy[0], atol=0.005)  # a third of a pixel
    np.testing.assert_allclose(target, layouts.target_xy[0], atol=0.005)
    with pytest.raises(ValueError, match=r"\[H, W, 3\]"):
        classical.detect_objects(images[0, ..., 0])
    blank = np.broadcast_to(np.asarray(am.TABLE, np.float32), (64, 64, 3))
    assert np.isnan(classical.classical_controller(blank, 0.3, 0.45)["outcome"])


def test_predictor_shapes_step_lowers_loss_and_no_recompile(key):
    cfg = pr.PredictorConfig(nets.rgb64_arch(4, 8), out_dim=10, hidden=(16,), epochs=1,
                             batch_size=8, noise_std=0.0, brightness=0.0)
    x = jax.random.uniform(key, (8, 64, 64, 3))
    y = jax.random.normal(jax.random.fold_in(key, 1), (8, 10))
    state = train.create_state(pr.module(cfg), key, x[:1], 1e-3)
    assert pr.apply_fn(cfg)(state.params, x).shape == (8, 10)
    assert pr.apply_fn(cfg)(state.params, x[0]).shape == (10,)
    assert pr.apply_fn(cfg) == pr.apply_fn(cfg) and hash(pr.apply_fn(cfg)) == hash(
        pr.apply_fn(cfg))  # equal configs: equal static arguments, one compilation
    step = pr.make_step(cfg)
    losses = []
    for i in range(30):
        state, m = step(state, {"x": x, "y": y}, jax.random.fold_in(key, i))
        losses.append(float(m["train_loss"]))
    assert losses[-1] < 0.5 * losses[0]
    n = pr._step._cache_size()
    pr.make_step(dataclasses.replace(cfg))(state, {"x": x, "y": y}, key)  # an equal config
    assert pr._step._cache_size() == n
    with pytest.raises(ValueError, match="columns"):
        pr.train_predictor(cfg, key, np.asarray(x), np.zeros((8, 3)), progress=False)
    with pytest.raises(ValueError, match="NaN"):
        pr.train_predictor(cfg, key, np.asarray(x), np.full((8, 10), np.nan), progress=False)


def test_learning_rate_schedule_and_fine_arch(key):
    cfg = pr.PredictorConfig(nets.rgb64_fine_arch(4, 8), out_dim=1, hidden=(8,), epochs=3,
                             batch_size=10, lr_schedule="cosine")
    lr = pr.learning_rate(cfg, 25)  # 2 full batches an epoch, 6 steps
    assert float(lr(0)) == pytest.approx(1e-3) and float(lr(6)) == pytest.approx(5e-5)
    assert pr.learning_rate(dataclasses.replace(cfg, lr_schedule="constant"), 25) == 1e-3
    with pytest.raises(ValueError, match="lr_schedule"):
        dataclasses.replace(cfg, lr_schedule="linear")
    x = np.asarray(jax.random.uniform(key, (25, 64, 64, 3)))
    state, hist = pr.train_predictor(cfg, key, x, np.ones((25, 1)), progress=False)
    assert int(state.step) == 6 and len(hist) == 3
    assert pr.apply_fn(cfg)(state.params, x[:2]).shape == (2, 1)


def test_goals():
    g = goals.ray_goal(0.0, 1.0)
    np.testing.assert_allclose(g, np.stack([np.arange(1, 6), np.zeros(5)], -1), atol=1e-6)
    left = goals.ray_goal(30.0, 0.9)
    assert left.shape == (5, 2) and float(left[0, 1]) > 0  # positive angles turn left
    np.testing.assert_allclose(np.linalg.norm(left, axis=-1), 0.9 * np.arange(1, 6), rtol=1e-5)
    thetas, grid = goals.goal_grid(7, 1.0)
    assert grid.shape == (7, 5, 2) and float(thetas[0]) == -45.0 and float(thetas[-1]) == 45.0
    assert float(goals.goal_loss(grid[2].reshape(-1), grid[2])) == 0.0
    with pytest.raises(ValueError, match="45"):
        goals.ray_goal(60.0, 1.0)
    with pytest.raises(ValueError, match="finite"):
        goals.ray_goal(float("nan"), 1.0)


def test_waypoint_action_and_progress():
    cfg = mpc.MPCConfig()
    ahead = mpc.waypoint_action(goals.ray_goal(0.0, 0.8).reshape(-1), cfg)
    np.testing.assert_allclose(ahead, [0.8, 0.0], atol=1e-6)
    left = mpc.waypoint_action(goals.ray_goal(30.0, 0.8).reshape(-1), cfg)
    assert float(left[1]) > 0 and 0 < float(left[0]) < 0.8
    scfg = hk.HuskyConfig()
    c = hk.corners(scfg)
    assert float(mpc.progress(scfg, jnp.asarray(c[0]), 0)) == pytest.approx(0.0)
    assert float(mpc.progress(scfg, jnp.asarray(c[1]), 1)) == pytest.approx(0.2)  # 10 m of 50
    assert float(mpc.progress(scfg, jnp.asarray(c[0]), 4)) == 1.0


def test_closed_loop_vmapped_matches_loop_and_compiles_once(key):
    scene = hk.HuskyScene()
    cfg = pr.PredictorConfig(nets.rgb64_arch(4, 8), out_dim=10, hidden=(16,))
    params = train.create_state(pr.module(cfg), key, jnp.zeros((1, 64, 64, 3)), 1e-3).params
    loop_cfg = mpc.MPCConfig(horizon_s=1.0)
    keys = jax.random.split(key, 2)
    layouts = hk.sample_layouts(scene, keys, "cones")
    out = mpc.batch_rollout(scene, pr.apply_fn(cfg), loop_cfg, params, keys, layouts)
    assert out["pose"].shape == (2, 6, 3) and out["waypoints"].shape == (2, 5, 10)
    assert np.all(np.isfinite(np.asarray(out["pose"])))
    one = jax.jit(lambda k, lay: mpc.rollout(scene, pr.apply_fn(cfg), loop_cfg, params, k, lay))(
        keys[1], jax.tree.map(lambda a: a[1], layouts))
    np.testing.assert_allclose(one["pose"], out["pose"][1], atol=1e-4)
    # A second call with a new predict wrapper of the same config, new params and new layouts
    # reuses the compiled loop.
    n = mpc.batch_rollout._cache_size()
    params2 = jax.tree.map(lambda p: p * 0.5, params)
    mpc.batch_rollout(scene, pr.apply_fn(dataclasses.replace(cfg)), loop_cfg, params2,
                      jax.random.split(jax.random.fold_in(key, 1), 2),
                      hk.sample_layouts(scene, jax.random.split(key, 2), "cones+barriers"))
    assert mpc.batch_rollout._cache_size() == n
    summary = mpc.summarize(out)
    assert set(summary) == {"completion_rate", "mean_collision_steps", "tours_with_collision",
                            "mean_progress"}


def test_kinematic_rollout_follows_the_mjx_drive_and_is_differentiable(key):
    """The unicycle loop the scene search differentiates through drives where MJX drives
    (off contacts), and its end pose has finite gradients in the start pose and the deck."""
    scene = hk.HuskyScene(hk.HuskyConfig(image_size=32))
    cfg = pr.PredictorConfig(nets.rgb_arch(32, 4, 8), out_dim=10, hidden=(16,))
    params = train.create_state(pr.module(cfg), key, jnp.zeros((1, 32, 32, 3)), 1e-3).params
    params = jax.tree.map(lambda p: p * 3.0, params)  # a predictor that turns and drives
    loop_cfg = mpc.MPCConfig(horizon_s=2.0)
    lay = jax.tree.map(lambda a: a[0], hk.sample_layouts(scene, key[None], "none"))
    pose = jnp.asarray([hk.corners(scene.cfg)[0, 0], 0.0, np.pi / 2], jnp.float32)
    policy = lambda im: pr.apply_fn(cfg)(params, im[None])[0]  # noqa: E731
    kin = mpc.kinematic_rollout(scene, policy, loop_cfg, lay, pose)
    ref = mpc.rollout(scene, pr.apply_fn(cfg), loop_cfg, params, key, lay, pose=pose)
    assert kin.shape == ref["pose"].shape == (11, 3)
    assert not bool(np.any(ref["collided"]))
    moved = float(np.linalg.norm(ref["pose"][-1, :2] - ref["pose"][0, :2]))
    assert moved > 0.2, moved
    np.testing.assert_allclose(kin[:, :2], ref["pose"][:, :2], atol=0.05)
    end = lambda p, lay: mpc.kinematic_rollout(  # noqa: E731
        scene, policy, loop_cfg, lay, p, softness=1.0)[-1, :2].sum()
    soft = lay.replace(cone_mask=lay.cone_mask.astype(jnp.float32),  # opacities
                       barrier_mask=lay.barrier_mask.astype(jnp.float32))
    g_pose, g_lay = jax.grad(end, argnums=(0, 1))(pose, soft)
    assert np.all(np.isfinite(np.asarray(g_pose))) and float(jnp.abs(g_pose).sum()) > 0
    assert all(np.all(np.isfinite(np.asarray(a))) for a in jax.tree.leaves(g_lay))


def _demo_path_predictor(path_and_speed, pose):
    """An oracle predictor that reads the demonstrator's planned path: the path points at
    +1..+5 s of the demonstrated speed ahead of the nearest one, in the robot frame, [10]."""
    path, ds_m, speed = path_and_speed
    i = jnp.argmin(jnp.sum((path - pose[:2]) ** 2, -1))
    ahead = path[(i + jnp.round(speed * jnp.arange(1, 6) / ds_m).astype(int)) % len(path)]
    rel = ahead - pose[:2]
    c, s = jnp.cos(pose[2]), jnp.sin(pose[2])
    return jnp.stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1]],
                     -1).reshape(-1)


def _observe_pose(scene, state):
    return scene.pose(state)


@pytest.mark.slow
def test_mpc_loop_completes_a_tour_with_the_demonstrators_path():
    """The closed loop itself works: fed the demonstrator's path instead of a learned
    prediction, it drives the whole tour without a collision."""
    scene = hk.HuskyScene()
    dcfg = dm.DemoConfig()
    keys = jax.random.split(jax.random.key(3), 1)
    layouts = hk.sample_layouts(scene, keys, "cones+barriers")
    path = jax.vmap(lambda k, lay: dm.plan_path(k, scene.cfg, dcfg, lay))(keys, layouts)
    params = (path[0], jnp.float32(dcfg.path_ds_m), jnp.float32(dcfg.speed))
    out = mpc.batch_rollout(scene, _demo_path_predictor, mpc.MPCConfig(), params, keys, layouts,
                            observe=_observe_pose)
    assert bool(out["completed"][0]) and int(out["collisions"][0]) == 0
    assert float(out["progress"][0]) == 1.0


def test_checkpoint_round_trip_and_errors(key, tmp_path):
    cfg = pr.PredictorConfig(nets.rgb64_arch(4, 8), out_dim=3, hidden=(8,))
    params = train.create_state(pr.module(cfg), key, jnp.zeros((1, 64, 64, 3)), 1e-3).params
    path = checkpoint.save(tmp_path / "p", params)
    back = checkpoint.restore(path, like=params)
    assert jax.tree.structure(back) == jax.tree.structure(params)
    for a, b in zip(jax.tree.leaves(params), jax.tree.leaves(back)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    with pytest.raises(FileNotFoundError, match="no checkpoint at"):
        checkpoint.restore(tmp_path / "absent", like=params)
    other = train.create_state(pr.module(dataclasses.replace(cfg, out_dim=4)), key,
                               jnp.zeros((1, 64, 64, 3)), 1e-3).params
    with pytest.raises(DataError, match="does not match"):
        checkpoint.restore(path, like=other)


@pytest.mark.slow
def test_controllers_experiment_tiny(tiny_data, tmp_path):
    data_dir, _ = tiny_data
    res = controllers.run(controllers.get_config("tiny"), tmp_path, data_dir=data_dir,
                          progress=False)
    on_disk = json.loads((tmp_path / "results.json").read_text())
    assert on_disk["arm"]["n_scenes"] == 16
    _check_provenance(on_disk)
    assert on_disk == json.loads(dumps(res))  # what is returned is what is written (7 digits)
    assert res["arm"]["n_train"] + res["arm"]["n_val"] <= 16
    bins = res["arm"]["accuracy_by_margin"]
    assert sum(b["n"] for b in bins) == res["arm"]["n_val"]
    assert sum(b["fraction"] for b in bins) == pytest.approx(1.0)
    assert set(res["husky"]["controllers"]) == {"a", "b", "c"}
    for name in "abc":
        errs = res["husky"]["controllers"][name]["held_out_error"]
        assert set(errs) == set(hk.REGIMES) and all(np.isfinite(e["mae_m"]) for e in errs.values())
    for regime in hk.REGIMES:
        assert set(res["husky"]["closed_loop"][regime]) == {"a", "b", "c"}
    for f in ("waypoints.png", "closed_loop.png", "surrogate_scatter.png"):
        assert (tmp_path / f).stat().st_size > 5_000
    assert (tmp_path / "checkpoints" / "mpc_a").exists()
    # Same seed, same numbers: a second run from nothing writes the same results.json.
    from cgen_jax.pipelines.common import without_timings
    again = controllers.run(controllers.get_config("tiny"), tmp_path / "again",
                            data_dir=data_dir, progress=False)
    assert without_timings(json.loads(dumps(again))) == without_timings(on_disk)
    with pytest.raises(ValueError, match="unknown preset 'huge'; choose one of quick, paper"):
        controllers.get_config("huge")
    with pytest.raises(ValueError, match="unknown config field"):
        controllers.get_config("tiny", epochs=3)
