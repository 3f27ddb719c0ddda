"""The smallest failure-inducing deck edit: found by the search, confirmed in MJX, refused
where the deck is not drivable or the input is bad."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cgen_jax import search
from cgen_jax.pipelines import husky_failure as hf
from cgen_jax.pipelines import husky_scene
from cgen_jax.scenes.husky import sim as hk
from cgen_jax.scenes.husky import space as hs

HORIZON = 6.0  # s: 6 m up the first side (10 m long), short of its corner


def straight(params, images):
    """A controller that ignores what it sees: +1 .. +5 m straight ahead at 1 m/s."""
    wp = jnp.stack([jnp.arange(1.0, 6.0), jnp.zeros(5)], -1).reshape(-1)
    if images.ndim == 3:
        return wp
    return jnp.broadcast_to(wp, (images.shape[0], 10))


@pytest.fixture(scope="module")
def scene():
    return hk.HuskyScene(hk.HuskyConfig(image_size=16))


def _cone_ahead(layout, pose, metres=3.0):
    """``layout`` with the cone of the slot nearest ``metres`` ahead of ``pose`` put on the
    robot's line there (and that slot's barrier taken away)."""
    lay = jax.tree.map(np.array, layout)
    heading = np.array([np.cos(pose[2]), np.sin(pose[2])])
    slot = int(np.argmin(np.linalg.norm(lay.cone_xy - (pose[:2] + metres * heading), axis=-1)))
    t = float(np.dot(lay.cone_xy[slot] - pose[:2], heading))
    lay.cone_xy[slot], lay.cone_mask[slot], lay.barrier_mask[slot] = (
        pose[:2] + t * heading, True, False)
    return lay


def test_a_controller_blind_to_obstacles_is_broken_by_one_edit_and_confirmed_in_mjx(scene,
                                                                                 tmp_path):
    cfg = hf.FailureConfig(draws=24, keep=4, horizon_s=HORIZON)
    layouts = hk.sample_layouts(scene, jax.random.split(jax.random.key(0), 2), "none")
    res = hf.failure_edits(cfg, scene, straight, None, layouts, jax.random.key(1))
    assert res["min_edits"].shape == (2,) and not res["failed_before"].any()
    # on an empty walkway one added obstacle in its lane stops it; the expert drives round it
    assert res["found"].all() and (res["min_edits"] == 1).all(), res
    s = hf.summarise(res)
    assert s["broken_rate"] == 1.0 and s["min_edits_mean"] == 1.0 and s["decks"] == 2
    # each deck: the original and the kept edits driven, the expert on those that broke it
    assert (res["mjx_rollouts"] >= 1 + cfg.keep + 1).all()
    assert s["mjx_rollouts"] == int(res["mjx_rollouts"].sum()) <= 2 * (1 + 2 * cfg.keep)
    assert s["evaluations_per_deck"] == cfg.draws * round(HORIZON / scene.cfg.control_dt_s)
    # the chosen decks are the smallest failures, with the MJX drives from the same start
    steps = round(HORIZON / scene.cfg.control_dt_s)
    assert res["path_before"].shape == res["path_chosen"].shape == (2, steps + 1, 3)
    np.testing.assert_array_equal(res["edits_chosen"], res["min_edits"])
    np.testing.assert_allclose(res["path_chosen"][:, 0], res["pose_before"], atol=1e-5)
    assert (res["layout_chosen"].cone_mask.sum(1) + res["layout_chosen"].barrier_mask.sum(1)
            == 1).all()  # one obstacle added to the empty deck
    png = hf.figure(scene, res, tmp_path / "failure.png")
    assert png is not None and png.stat().st_size > 0


def test_a_deck_it_already_fails_costs_no_edit_and_the_score_ranks_failures_first(scene):
    layouts = hk.sample_layouts(scene, jax.random.split(jax.random.key(2), 1), "none")
    keys = jax.random.split(jax.random.split(jax.random.key(3))[0], 1)
    pose = hf.start_poses(scene, keys, layouts)[0]
    blocked = jax.tree.map(lambda a: a[None], _cone_ahead(jax.tree.map(lambda a: a[0],
                                                                       layouts), pose))
    cfg = hf.FailureConfig(draws=2, keep=1, horizon_s=HORIZON)
    res = hf.failure_edits(cfg, scene, straight, None, blocked, jax.random.key(3))
    assert res["failed_before"].all() and (res["min_edits"] == 0).all()
    # the score: the blocked deck itself (no edit) fails, ranked 0; the clear one passes
    space = husky_scene.scene_space(scene, cfg.space)
    score = hf.FailureScore(HORIZON)
    sp = search.SearchParams(None, None, None)
    for lay, want_fail in ((blocked, True), (layouts, False)):
        x = jax.tree.map(lambda a: a[0], hs.instances(space, jax.tree.map(jnp.asarray, lay),
                                                      pose[None]))
        v = float(score(space, None, straight, sp, None, x, None, None, x.vars0))
        assert (v < 1e-3) if want_fail else (hf._PASSED < v <= hf._PASSED + 10.0), v


def test_bad_failure_configs_are_refused_in_one_line():
    for kw, msg in (({"draws": 0}, "draws"), ({"keep": 5, "draws": 4}, "keep"),
                    ({"horizon_s": 0.0}, "horizon_s"),
                    ({"space": hs.SceneSpaceConfig()}, "obstacles only")):
        with pytest.raises(ValueError, match=msg) as e:
            hf.FailureConfig(**kw)
        assert "\n" not in str(e.value)
