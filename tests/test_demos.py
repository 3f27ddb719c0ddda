"""The scripted demonstrator and the simulated datasets."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cgen_jax.data.common import DataError
from cgen_jax.scenes import datasets as ds
from cgen_jax.scenes.husky import demos as dm
from cgen_jax.scenes.husky import sim as hk
from tests.test_experiments import _check_provenance


def test_future_positions_on_a_straight_drive():
    # Heading pi/2 (world +y) at 1 m/s, 5 steps per second: +k s is k metres straight ahead.
    t = np.arange(40)
    poses = jnp.stack([jnp.full(40, 2.0), 0.2 * t, jnp.full(40, np.pi / 2)], -1)
    labels = dm.future_positions(poses, 3, 5).reshape(5, 2)
    np.testing.assert_allclose(labels, np.stack([np.arange(1, 6), np.zeros(5)], -1), atol=1e-5)
    # Past the end the last pose is held.
    end = dm.future_positions(poses, 38, 5).reshape(5, 2)
    np.testing.assert_allclose(end[:, 0], [0.2] * 5, atol=1e-5)


def test_planned_path_keeps_clear_of_obstacles():
    cfg, dcfg = hk.HuskyConfig(), dm.DemoConfig()
    keys = jax.random.split(jax.random.key(4), 16)

    @jax.jit
    @jax.vmap
    def plan(k):
        layout = hk.sample_layout(k, cfg, "cones+barriers")
        path = dm.plan_path(jax.random.fold_in(k, 1), cfg, dcfg, layout)
        return path, dm.clearance(cfg, layout, path).min()

    path, clear = plan(keys)
    n = int(round(hk.loop_length(cfg) / dcfg.path_ds_m)) + 1
    assert path.shape == (16, n, 2)
    np.testing.assert_allclose(path[:, 0], path[:, -1], atol=1e-3)  # a closed tour
    # The robot's half width plus some room fits between the path and every obstacle.
    assert float(clear.min()) > cfg.robot_half_m[1] + 0.1


@pytest.mark.slow
def test_demonstrator_completes_the_tour_without_collisions():
    scene = hk.HuskyScene()
    cfg = dm.DemoConfig()
    keys = jax.random.split(jax.random.key(11), 4)
    layouts = jax.vmap(lambda k: scene.sample_layout(k, "cones+barriers"))(keys)
    r = dm.batch_rollout(scene, cfg, keys, layouts)
    assert r.pose.shape == (4, dm.n_steps(scene.cfg, cfg) + 1, 3)
    assert np.all(np.isfinite(np.asarray(r.pose)))
    assert bool(r.completed.all()), np.asarray(r.next_corner[:, -1])
    assert int(r.collisions.sum()) == 0
    # A single rollout equals its row of the batch (vmap = loop), and no recompilation.
    one = jax.jit(lambda k, l: dm.rollout(scene, cfg, k, l))(
        keys[1], jax.tree.map(lambda a: a[1], layouts))
    np.testing.assert_allclose(one.pose, r.pose[1], atol=1e-4)
    before = dm.batch_rollout._cache_size()
    keys2 = jax.random.split(jax.random.key(12), 4)  # new worlds, same shapes
    dm.batch_rollout(scene, cfg, keys2, hk.sample_layouts(scene, keys2, "cones"))
    assert dm.batch_rollout._cache_size() == before


def test_dataset_files_round_trip_and_errors(tmp_path):
    arrays = {"images": np.full((2, 4, 4, 3), 255, np.uint8), "outcome": np.array([0.0, 0.3])}
    path = ds.save_dataset(tmp_path / "d.npz", arrays, {"kind": "test", "delta_m": 0.3})
    got, meta = ds.load_dataset(path)
    assert meta == {"kind": "test", "delta_m": 0.3}
    np.testing.assert_array_equal(got["images"], arrays["images"])  # uint8, as stored
    assert got["images"].dtype == np.uint8
    np.testing.assert_array_equal(got["outcome"], arrays["outcome"])
    assert [p.name for p in tmp_path.iterdir()] == ["d.npz"]  # no temporary left behind
    with pytest.raises(DataError, match="no such dataset"):
        ds.load_dataset(tmp_path / "missing.npz")
    bad = tmp_path / "bad.npz"
    bad.write_bytes(path.read_bytes()[:100])
    with pytest.raises(DataError, match="corrupt"):
        ds.load_dataset(bad)
    np.savez(tmp_path / "foreign.npz", x=np.zeros(3))
    with pytest.raises(DataError, match="not a cgen_jax dataset"):
        ds.load_dataset(tmp_path / "foreign.npz")


def _husky_file(n=3, demos=2):
    a = {"images": np.zeros((n, 8, 8, 3), np.uint8), "waypoints": np.zeros((n, 10), np.float32),
         "pose": np.zeros((n, 3), np.float32), "demo": np.zeros(n, np.int32),
         "t": np.arange(n, dtype=np.int32), "demo_completed": np.ones(demos, bool),
         "demo_collisions": np.zeros(demos, int), "demo_done_s": np.ones(demos),
         "demo_path_error_m": np.zeros(demos)}
    lay = hk.empty_layout(hk.HuskyConfig())
    a.update(ds.layout_arrays(jax.tree.map(lambda v: np.stack([np.asarray(v)] * demos), lay)))
    return a, {"kind": "husky_demos", "n_samples": n}


@pytest.mark.parametrize("spoil, match", [
    (lambda a: a.pop("waypoints"), "missing arrays waypoints"),
    (lambda a: a.update(pose=a["pose"][:2]), "per-sample arrays of different lengths"),
    (lambda a: a.update(demo_done_s=a["demo_done_s"][:1]), "per-demo arrays of different"),
    (lambda a: a.update(images=a["images"].astype(np.float32)), "images must be uint8"),
    (lambda a: a.update(demo=a["demo"] + 5), "demo indices outside"),
])
def test_spoilt_demonstration_files_are_refused_in_one_line(tmp_path, spoil, match):
    arrays, meta = _husky_file()
    ds.save_dataset(tmp_path / "ok.npz", arrays, meta)
    ds.load_dataset(tmp_path / "ok.npz")  # the unspoilt file loads
    spoil(arrays)
    ds.save_dataset(tmp_path / "bad.npz", arrays, meta)
    with pytest.raises(DataError, match=match) as e:
        ds.load_dataset(tmp_path / "bad.npz")
    assert "\n" not in str(e.value) and "regenerate" in str(e.value)


@pytest.mark.slow
def test_make_data_tiny(tiny_data, tmp_path_factory):
    tmp_path, summary = tiny_data
    on_disk = json.loads((tmp_path / "summary.json").read_text())
    assert on_disk["husky"].keys() == set(hk.REGIMES)
    _check_provenance(on_disk)
    for regime in hk.REGIMES:
        s = summary["husky"][regime]
        assert s["demo_completion_rate"] == 1.0 and s["demo_collisions"] == 0
        arrays, meta = ds.load_dataset(tmp_path / ds.regime_filename(regime))
        assert meta["regime"] == regime and meta["seed"] == 1 and meta["image_size"] == 64
        n = meta["n_samples"]
        assert n > 0 and arrays["images"].shape == (n, 64, 64, 3)
        assert arrays["waypoints"].shape == (n, 10) and arrays["demo_completed"].shape == (2,)
        # Labels are about 1 m apart at the demonstrated speed, mostly ahead of the robot.
        step = np.linalg.norm(np.diff(arrays["waypoints"].reshape(n, 5, 2), axis=1), axis=-1)
        assert 0.6 < float(np.median(step)) < 1.1
    arm, meta = ds.load_dataset(tmp_path / "arm.npz")
    assert meta["delta_m"] == 0.3 and arm["images"].shape == (16, 64, 64, 3)
    assert summary["arm"]["sim_agreement"] == 1.0
    for png in ("gallery_husky.png", "gallery_arm.png"):
        assert (tmp_path / png).stat().st_size > 10_000
    # Same seed, same data: a second generation from nothing writes identical datasets.
    from cgen_jax.pipelines import make_data
    from cgen_jax.pipelines.common import without_timings
    again = tmp_path_factory.mktemp("data_tiny_again")
    assert without_timings(make_data.run(make_data.get_config("tiny"), again, seed=1,
                                         preset="tiny", progress=False)) == without_timings(
        json.loads(json.dumps(summary)))
    for f in make_data.files():
        a, b = ds.load_dataset(tmp_path / f)[0], ds.load_dataset(again / f)[0]
        assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a), f


@pytest.mark.slow
def test_perturbed_views_keep_label_meaning(tiny_data):
    data_dir, _ = tiny_data
    arrays, _ = ds.load_dataset(data_dir / ds.regime_filename("cones"))
    scene = hk.HuskyScene()
    # No perturbation: the recorded images and labels come back.
    im, lb = ds.husky_perturbed_views(scene, jax.random.key(0), arrays, lateral_m=0.0,
                                      yaw_rad=0.0, batch_size=64)
    assert im.dtype == np.uint8
    np.testing.assert_allclose(im.astype(int), arrays["images"].astype(int), atol=2)
    np.testing.assert_allclose(lb, arrays["waypoints"], atol=1e-4)
    # Moved poses: the same world points, seen from elsewhere (distances between them kept).
    n_compiled = ds._views._cache_size()
    im2, lb2 = ds.husky_perturbed_views(scene, jax.random.key(1), arrays, batch_size=64)
    assert im2.shape == im.shape and not np.allclose(lb2, lb)
    ds.husky_perturbed_views(scene, jax.random.key(2), arrays, batch_size=64)
    assert ds._views._cache_size() == n_compiled + 1  # new ranges once, then reused
    gaps = lambda w: np.linalg.norm(np.diff(w.reshape(len(w), 5, 2), axis=1), axis=-1)  # noqa: E731
    np.testing.assert_allclose(gaps(lb2), gaps(lb), atol=1e-4)


@pytest.mark.slow
def test_demos_on_given_layouts_and_joined_datasets(tiny_data):
    data_dir, _ = tiny_data
    arrays, _ = ds.load_dataset(data_dir / ds.regime_filename("cones+barriers"))
    scene = hk.HuskyScene()
    given = ds.stored_layouts(hk.Layout, arrays)
    new, meta = ds.husky_demos_on(scene, jax.random.key(5), given, regime="counterfactual",
                                  batch_size=2, record_every=10, progress=False)
    assert meta["regime"] == "counterfactual" and meta["n_demos"] == 2
    for f in ("cone_xy", "cone_mask", "barrier_xy", "barrier_yaw", "barrier_mask"):
        np.testing.assert_array_equal(new[f"layout_{f}"], arrays[f"layout_{f}"])
    assert new["demo_completed"].all() and len(new["images"]) > 0
    joined = ds.concat_demos([arrays, new])
    n0 = len(arrays["images"])
    assert len(joined["images"]) == n0 + len(new["images"])
    # Each frame still points at the deck it was recorded on.
    np.testing.assert_array_equal(joined["layout_cone_xy"][joined["demo"][n0:]],
                                  new["layout_cone_xy"][new["demo"]])
    np.testing.assert_array_equal(joined["layout_cone_xy"][joined["demo"][:n0]],
                                  arrays["layout_cone_xy"][arrays["demo"]])
    with pytest.raises(ValueError, match="differ in their arrays"):
        ds.concat_demos([arrays, {k: v for k, v in new.items() if k != "t"}])
