"""Husky counterfactual verification (parse, match, rebuild, drive) and the pipeline end to end."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cgen_jax.control import predictors as pr
from cgen_jax.pipelines import husky
from cgen_jax.scenes import datasets as ds
from cgen_jax.scenes.husky import verify as vh
from cgen_jax.scenes.husky import sim as hk

SIZE = 32


@pytest.fixture(scope="module")
def frames():
    scene = hk.HuskyScene(hk.HuskyConfig(image_size=SIZE))
    a, _ = ds.husky_demos(scene, jax.random.key(0), "cones+barriers", 4, batch_size=4,
                          record_every=10, progress=False)
    idx = np.arange(0, len(a["pose"]), 3)[:48]
    layouts = ds.stored_layouts(hk.Layout, a, a["demo"][idx])
    return scene, a["images"][idx], layouts, a["pose"][idx].astype(np.float64)


def _one(layouts, i):
    return jax.tree.map(lambda v: np.asarray(v[i]), layouts)


def _render(scene, layout, pose):
    return np.asarray(scene.render_pose(jax.tree.map(jnp.asarray, layout), jnp.asarray(
        pose, jnp.float32)))


def test_rendered_frames_parse_back_to_their_own_deck(frames):
    scene, images, layouts, poses = frames
    decks = vh.expected_decks(scene, poses)
    clean, seen, yaw_err = 0, 0, []
    for i in range(len(images)):
        parse = vh.parse_husky(images[i], decks[i], scene.cfg)
        lay, mods, reason = vh.rebuild(scene.cfg, _one(layouts, i), poses[i], parse)
        assert reason == "" and lay is not None
        clean += sum(mods.values()) == 0
        seen += len(parse.cones) + len(parse.barriers)
        # barriers well inside the view parse to their own yaw (mod 180 degrees: a rectangle)
        orig = _one(layouts, i)
        for j in np.nonzero(vh._in_view(scene.cfg, poses[i], orig.barrier_xy, -1.0)
                            & orig.barrier_mask)[0]:
            at = vh.robot_to_world(poses[i], parse.barriers[:, :2])
            k = np.argmin(np.linalg.norm(at - orig.barrier_xy[j], axis=1))
            d = (parse.barriers[k, 2] + poses[i][2] - orig.barrier_yaw[j]) % np.pi
            yaw_err.append(np.degrees(min(d, np.pi - d)))
    assert clean >= 0.95 * len(images) and seen > 0
    assert len(yaw_err) >= 10 and max(yaw_err) < 15  # measured: median 2.6, max 10.8 at 32 px


def _frame_with_a_cone(frames):
    scene, images, layouts, poses = frames
    for i in range(len(images)):
        lay = _one(layouts, i)
        view = vh._in_view(scene.cfg, poses[i], lay.cone_xy) & lay.cone_mask
        if view.any():
            return i, lay, int(np.nonzero(view)[0][0])
    pytest.skip("no frame with a cone in view")


def test_a_removed_and_an_added_cone_are_counted(frames):
    scene, _, _, poses = frames
    i, lay, j = _frame_with_a_cone(frames)
    deck = vh.expected_decks(scene, poses[i:i + 1])[0]
    gone = lay.replace(cone_mask=lay.cone_mask.copy())
    gone.cone_mask[j] = False
    _, mods, reason = vh.rebuild(scene.cfg, lay, poses[i], vh.parse_husky(
        _render(scene, gone, poses[i]), deck, scene.cfg))
    assert reason == "" and mods == {"added": 0, "removed": 1, "moved": 0}
    # a cone added 2 m ahead of the robot, on its walkway
    free = int(np.nonzero(~lay.cone_mask)[0][0]) if (~lay.cone_mask).any() else None
    if free is None:
        pytest.skip("no free cone slot")
    ahead = vh.robot_to_world(poses[i], np.array([[2.0, 0.0]]))[0]
    more = lay.replace(cone_mask=lay.cone_mask.copy(), cone_xy=lay.cone_xy.copy())
    more.cone_mask[free], more.cone_xy[free] = True, ahead
    new, mods, reason = vh.rebuild(scene.cfg, lay, poses[i], vh.parse_husky(
        _render(scene, more, poses[i]), deck, scene.cfg))
    assert reason == "" and mods["added"] == 1 and mods["removed"] == 0
    placed = new.cone_xy[new.cone_mask]
    assert np.min(np.linalg.norm(placed - ahead, axis=1)) < 0.35  # about a pixel


def test_a_moved_deck_and_a_cone_on_the_equipment_are_unrealisable(frames):
    scene, images, layouts, poses = frames
    i = 0
    deck = vh.expected_decks(scene, poses[i:i + 1])[0]
    shifted = poses[i] + np.array([0.0, 0.0, 0.6])  # the deck seen turned by 34 degrees
    parse = vh.parse_husky(_render(scene, _one(layouts, i), shifted), deck, scene.cfg)
    assert not parse.realisable and "deck moved" in parse.reason
    inside = vh.HuskyParse(cones=vh.world_to_robot(poses[i], np.array([[0.0, 0.0]])),
                           barriers=np.zeros((0, 3)), deck_mismatch=0.0)  # the deck's centre
    lay, _, reason = vh.rebuild(scene.cfg, _one(layouts, i), poses[i], inside)
    assert lay is None and "off the walkway" in reason


def test_unmodified_frames_drive_as_the_original_scene(frames):
    scene, images, layouts, poses = frames
    cfg = pr.PredictorConfig(husky.PRESETS["quick"].controller.arch, out_dim=10,
                             target_scale=3.0)
    params = pr.module(cfg).init(jax.random.key(0), jnp.zeros((1, SIZE, SIZE, 3)))["params"]
    n = 8
    goals = np.zeros((n, 5, 2), np.float32)
    goals[:, :, 0] = np.arange(1, 6)
    v = vh.verify_husky(scene, pr.apply_fn(cfg), params, images[:n].astype(np.float32) / 255,
                        jax.tree.map(lambda a: a[:n], layouts), poses[:n], goals)
    assert v["realisable"].all() and not v["improved"].any()
    np.testing.assert_allclose(v["error_after"], v["error_before"], atol=0.05)
    assert v["driven_before"].shape == (n, 5, 2)


def test_goal_errors_of_a_perfect_and_a_turned_drive():
    g = np.zeros((2, 5, 2))
    g[:, :, 0] = np.arange(1, 6)
    turned = g.copy()
    turned[1] = g[1] @ np.array([[0.0, 1.0], [-1.0, 0.0]])  # 90 degrees left
    err, head = vh.goal_errors(turned, g)
    assert err[0] == 0 and head[0] == 0
    np.testing.assert_allclose(head[1], 90.0, atol=1e-6)


@pytest.mark.slow
def test_pipeline_tiny_end_to_end_and_reuse(tmp_path):
    cfg = husky.get_config("tiny")
    res = husky.run(cfg, tmp_path, seed=0, controllers=("a",), progress=False, log=lambda m: 0,
                    space="latent")
    saved = json.loads((tmp_path / "results.json").read_text())
    for key in ("goal_error_before", "goal_error_after", "l_g", "l_c", "l_p", "l_cgen",
                "verified_improvement_rate", "unrealisable_rate", "modifications"):
        assert key in saved and key in saved["controllers"]["a"], key
    assert set(saved["modifications"]) == {"added", "removed", "moved"}
    assert res["controller"] == "a" and (tmp_path / "counterfactuals_a.png").is_file()
    with np.load(tmp_path / "counterfactuals.npz") as z:
        assert z["a_counterfactuals"].shape == (res["n"], 16, 16, 3)
    again = husky.run(cfg, tmp_path, seed=0, controllers=("a",), progress=False,
                      log=lambda m: 0, space="latent")
    assert again["training"]["vae"]["reused_checkpoint"]
    assert again["training"]["controllers"]["a"]["reused_checkpoint"]
    assert again["goal_error_before"] == pytest.approx(res["goal_error_before"])
    # Same seed, same numbers: a run from nothing in another folder writes the same results.
    from cgen_jax.pipelines.common import without_timings
    husky.run(cfg, tmp_path / "fresh", seed=0, controllers=("a",), progress=False,
              log=lambda m: 0, space="latent")
    assert without_timings(saved) == without_timings(
        json.loads((tmp_path / "fresh" / "results.json").read_text()))
    # The scene space (the default) on the same trained networks: every pair a deck driven in
    # MJX, both modes, the random baseline beside, the same numbers on a second run.
    scene = husky.run(cfg, tmp_path, seed=0, controllers=("a",), progress=False,
                      log=lambda m: 0)
    assert scene["space"] == "scene"
    for mode in ("pose", "environment"):
        row = scene["controllers"]["a"]["scene"][mode]
        assert row["n"] == res["n"] and 0 <= row["verified_rate"] <= 1
        lo, hi = row["verified_ci"]
        assert lo <= row["verified_rate"] <= hi
        assert row["mjx_rollouts_per_pair"] == cfg.scene_search.restarts
        assert row["evaluations_per_pair"] == cfg.scene_search.evaluations_per_pair
        assert set(row["random"]) == {"1x"} and row["random"]["1x"]["draws"] >= 1
        sc_ = row["screened"]["1x"]  # closed-loop screened draws at the same passes
        passes = int(round(5.0 / cfg.scene.control_dt_s))  # a draw's closed-loop drive
        assert sc_["draws"] == max(1, round(cfg.scene_search.evaluations_per_pair / passes))
        assert sc_["mjx_rollouts_per_pair"] == cfg.scene_search.restarts
        assert 0 <= sc_["verified_rate"] <= 1 and sc_["n"] == row["n"]
        pooled = row["pooled"]  # both sets driven: at least either's rate, costs added
        assert pooled["verified_rate"] >= max(row["verified_rate"], sc_["verified_rate"])
        assert pooled["mjx_rollouts_per_pair"] == 2 * cfg.scene_search.restarts
        assert len(row["per_goal"]["theta_deg"]) == cfg.n_goals  # columns, a row a goal
        assert len(row["per_goal"]["verified_rate"]) == cfg.n_goals
        assert (tmp_path / f"scene_a_{mode}.png").is_file()
    assert scene["controllers"]["a"]["scene"]["environment"]["edits"]["robot_turn_abs_deg"] == 0
    assert (tmp_path / "soft_hard_gap.png").is_file()
    again = husky.run(cfg, tmp_path, seed=0, controllers=("a",), progress=False,
                      log=lambda m: 0)
    assert without_timings(again["controllers"]) == without_timings(scene["controllers"])


def test_unknown_controller_is_refused(tmp_path):
    with pytest.raises(ValueError, match="unknown controller"):
        husky.run(husky.get_config("tiny"), tmp_path, controllers=("d",))


def test_obstacle_weight_marks_obstacle_pixels_and_unit_weights_are_the_plain_elbo():
    from cgen_jax import losses
    x = np.zeros((1, 4, 4, 3), np.float32) + np.asarray(hk.WALKWAY, np.float32)
    x[0, 1, 1], x[0, 2, 2], x[0, 3, 3] = hk.CONE, hk.BARRIER, hk.SEA
    w = np.asarray(husky.ObstacleWeight(20.0)(jnp.asarray(x)))[0, ..., 0]
    assert w[1, 1] == pytest.approx(21.0) and w[2, 2] == pytest.approx(21.0)
    assert w[0, 0] == pytest.approx(1.0) and w[3, 3] == pytest.approx(1.0)
    r = np.clip(x[0] + 0.1, 0, 1)
    m, lv = jnp.zeros(4), jnp.zeros(4)
    plain = losses.single_elbo_parts(x[0], r, m, lv)
    ones = losses.single_elbo_parts(x[0], r, m, lv, jnp.ones((4, 4, 1)))
    np.testing.assert_allclose(plain[0], ones[0], rtol=1e-5)


def test_overlapping_obstacles_are_found_by_their_footprints():
    cfg = hk.HuskyConfig()  # cone radius 0.25 m, barrier half extents 0.7 x 0.15 m
    none = np.zeros((0, 3))
    assert vh.overlapping(cfg, [[0, 0], [0.45, 0]], none) == "two cones overlap"
    assert vh.overlapping(cfg, [[0, 0], [0.55, 0]], none) == ""
    bar = np.array([[0.0, 0.0, 0.0]])  # along x
    assert vh.overlapping(cfg, [[0.8, 0.0]], bar) == "a cone overlaps a barrier"  # at its end
    assert vh.overlapping(cfg, [[0.0, 0.45]], bar) == ""  # beside its long side
    turned = np.array([[0.0, 0.0, np.pi / 2]])  # along y: now the cone at y 0.45 touches it
    assert vh.overlapping(cfg, [[0.0, 0.45]], turned) == "a cone overlaps a barrier"
    cross = np.array([[0, 0, 0], [0.5, 0.5, np.pi / 2]])  # a T: the second's end on the first
    assert vh.overlapping(cfg, np.zeros((0, 2)), cross) == "two barriers overlap"
    side_by_side = np.array([[0, 0, 0], [1.4, 0, 0]])  # end to end, touching: allowed
    assert vh.overlapping(cfg, np.zeros((0, 2)), side_by_side) == ""
    diagonal = np.array([[0, 0, np.pi / 4], [1.3, 0, -np.pi / 4]])  # a V, 10 cm apart: clear
    assert vh.overlapping(cfg, np.zeros((0, 2)), diagonal) == ""
    assert vh.overlapping(cfg, [[0, 0], [0.45, 0]], none, slack_m=0.1) == ""  # within slack


def test_a_cone_parsed_onto_a_barrier_is_unrealisable(frames):
    scene, _, layouts, poses = frames
    cfg = scene.cfg

    def cone_spot(lay, pose, j, turn):
        """A cone 0.6 m from barrier j's centre along its length (turn 0; the barrier is 0.7 m
        long each way, 0.15 wide) or across it (turn 90 degrees), on the walkway and off the
        robot, else None."""
        d = np.array([np.cos(lay.barrier_yaw[j] + turn), np.sin(lay.barrier_yaw[j] + turn)])
        for sign in (1.0, -1.0):
            at = lay.barrier_xy[j] + sign * 0.6 * d
            if vh._on_walkway(cfg, at, cfg.cone_radius_m) and np.linalg.norm(
                    at - pose[:2]) > cfg.robot_half_m[0] + cfg.cone_radius_m + 0.1:
                return at
        return None

    cases = [(i, j) for i in range(len(poses)) for j in np.nonzero(
        vh._in_view(cfg, poses[i], _one(layouts, i).barrier_xy) & _one(layouts, i).barrier_mask)[0]
        if all(cone_spot(_one(layouts, i), poses[i], j, t) is not None for t in (0, np.pi / 2))]
    if not cases:
        pytest.skip("no frame with a barrier in view")
    i, j = cases[0]
    lay = _one(layouts, i)
    robot = lambda xy: vh.world_to_robot(poses[i], np.asarray(xy)[None])  # noqa: E731
    bar = np.concatenate([robot(lay.barrier_xy[j]), [[lay.barrier_yaw[j] - poses[i][2]]]], 1)
    # on the barrier along its length; clear of it across (as it would be, were the rebuilt
    # barrier turned by 90 degrees: the yaw's convention is tested too)
    for turn, want in ((0.0, "a cone overlaps a barrier"), (np.pi / 2, "")):
        seen = vh.HuskyParse(cones=robot(cone_spot(lay, poses[i], j, turn)), barriers=bar,
                             deck_mismatch=0.0)
        new, _, reason = vh.rebuild(cfg, lay, poses[i], seen)
        assert reason == want and (new is None) == bool(want)
    alone = vh.HuskyParse(cones=np.zeros((0, 2)), barriers=bar, deck_mismatch=0.0)
    new, mods, reason = vh.rebuild(cfg, lay, poses[i], alone)
    assert reason == "" and new is not None and mods["moved"] == 0


def test_judge_asks_a_fall_of_a_tenth_of_a_metre_and_a_quarter_and_no_new_collision():
    e0 = np.array([1.0, 1.0, 0.3, 0.3, 1.0, 1.0, 1.0])
    e1 = np.array([0.7, 0.95, 0.19, 0.21, 0.5, 0.5, np.nan])
    c0 = np.array([False, False, False, False, False, True, False])
    c1 = np.array([False, False, False, False, True, True, False])
    ok = np.array([True, True, True, True, True, True, False])
    got = vh.judge(e0, e1, c0, c1, ok)
    # fell 0.3 (and 30 %): yes; 0.05: no; 0.11 and 37 %: yes; 0.09: no; a new collision: no;
    # a collision the original had too: yes; unrealisable: no.
    np.testing.assert_array_equal(got, [True, False, True, False, False, True, False])
    strict = vh.judge(e0, e1, c0, c1, ok, vh.HuskyVerifyConfig(improve_frac=0.5))
    np.testing.assert_array_equal(strict, [False, False, False, False, False, True, False])
