"""The Husky deck as a search space: the soft renderer tends to the exact one, gradients match
finite differences, z0 is the original deck, projection and the exact deck check, the MJX
build of a projected deck, the batched scene search, bad input refused."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cgen_jax import nets, search
from cgen_jax.scenes import render as rd
from cgen_jax.scenes.husky import sim as hk
from cgen_jax.scenes.husky import space as hs

SIZE = 16
ARCH = nets.rgb_arch(SIZE, 4, 8)
CRITIC, PRED = nets.Classifier(ARCH), nets.Predictor(ARCH, 10, (16,))
C, P = nets.apply_fn(CRITIC), nets.apply_fn(PRED)
CFG = search.SearchConfig(steps=20, lr=0.1)  # one config: every search compiles once
B = 3
# Poses near three corners, heading along the loop, a little off the lane's centre-line (a
# pixel centre on a box's diagonal sits on its signed distance's kink: no clean derivative).
POSES = np.array([[-7.3, -4.6, np.pi / 2 + 0.1], [-7.3, 4.9, -0.1],
                  [7.4, 4.8, -np.pi / 2 + 0.05]], np.float32)


@pytest.fixture(scope="module")
def scene():
    return hk.HuskyScene(hk.HuskyConfig(image_size=SIZE))


@pytest.fixture(scope="module")
def space(scene):
    return hs.SceneSpace(scene)


def _view_layout(scene) -> hk.Layout:
    """A deck whose slot 0 holds a cone and slot 9 a barrier: both in view from POSES[0]
    (slot 0 3 m ahead, slot 9 3 m to the right)."""
    lay = scene.sample_layout(jax.random.key(0), "cones+barriers")
    return lay.replace(cone_mask=lay.cone_mask.at[0].set(True).at[9].set(False),
                       barrier_mask=lay.barrier_mask.at[0].set(False).at[9].set(True))


def _row(tree, i):
    return jax.tree.map(lambda a: a[i], tree)


@pytest.fixture(scope="module")
def batch(scene, space):
    """B instances: the view deck, a "cones" deck and a "cones+barriers" deck."""
    lays = [_view_layout(scene), scene.sample_layout(jax.random.key(1), "cones"),
            scene.sample_layout(jax.random.key(2), "cones+barriers")]
    layouts = jax.tree.map(lambda *a: jnp.stack(a), *lays)
    xs = hs.instances(space, layouts, POSES)
    # goals: rays ahead (1..5 m), bending left or right
    t = np.arange(1, 6, dtype=np.float32)
    goals = np.stack([np.stack([t, b * t ** 2], -1) for b in (0.1, -0.15, 0.05)])
    keys = jax.random.split(jax.random.key(3), B)
    k1, k2 = jax.random.split(jax.random.key(4))
    x1 = jnp.zeros((1, SIZE, SIZE, 3))
    params = search.SearchParams(None, CRITIC.init(k1, x1)["params"],
                                 PRED.init(k2, x1)["params"])
    return layouts, xs, jnp.asarray(goals), keys, params


@pytest.fixture(scope="module")
def searched(space, batch):
    _, xs, goals, keys, params = batch
    return search.batch_search(space, C, P, params, xs, goals, keys, cfg=CFG)


# ----------------------------------------------------------------------------- the renderer
def test_soft_edge_coverage_tends_to_the_exact_box_filter():
    d = jnp.linspace(-3.0, 3.0, 6001)
    exact = rd.edge_coverage(d, 0)
    errs = []
    for s in (0.3, 0.1, 0.01):
        soft = rd.edge_coverage(d, s)
        assert float(soft.min()) >= 0.0 and float(soft.max()) <= 1.0 + 1e-6
        err = float(jnp.max(jnp.abs(soft - exact)))
        assert err <= s * np.log(2) + 1e-6, (s, err)
        errs.append(err)
    assert errs[0] > errs[1] > errs[2]
    assert errs[0] > 0.5 * 0.3 * np.log(2)  # the bound is nearly reached (at d = ±½)


def test_soft_render_tends_to_the_exact_render(scene):
    lay, pose = _view_layout(scene), jnp.asarray(POSES[0])
    exact = scene.render_pose(lay, pose)
    soft = jax.jit(lambda s: scene.render_pose(lay, pose, softness=s))
    err = {s: float(jnp.max(jnp.abs(soft(s) - exact))) for s in (1.0, 0.1, 0.01)}
    assert err[0.01] < 0.02 and err[0.01] < err[0.1] < err[1.0]
    assert err[1.0] > 0.05  # softness 1 px is visibly soft


def test_float_opacities_render_like_bool_masks_and_in_between(scene):
    lay, pose = _view_layout(scene), jnp.asarray(POSES[0])
    as_float = lay.replace(cone_mask=lay.cone_mask.astype(jnp.float32),
                           barrier_mask=lay.barrier_mask.astype(jnp.float32))
    ref = np.asarray(scene.render_pose(lay, pose))
    np.testing.assert_allclose(np.asarray(scene.render_pose(as_float, pose)), ref, atol=1e-7)
    img = lambda p: np.asarray(scene.render_pose(  # noqa: E731
        as_float.replace(cone_mask=as_float.cone_mask.at[0].set(p)), pose))
    on, off, half = img(1.0), img(0.0), img(0.5)
    assert np.abs(on - off).max() > 0.05  # the cone is in view
    assert np.all(half >= np.minimum(on, off) - 1e-6) and np.all(
        half <= np.maximum(on, off) + 1e-6)
    # "over" compositing is affine in one shape's opacity: half-way is the mean
    np.testing.assert_allclose(half, (on + off) / 2, atol=1e-6)


# ----------------------------------------------------------------------------- gradients
@pytest.fixture(scope="module")
def soft_objective(space, batch):
    """(z, its gradient, the float64 sum) of a fixed weighting of the soft frame of instance 0
    at softness 1 px, presences half-way (where their gradients are largest)."""
    x = _row(batch[1], 0)
    z = x.vars0
    z = z.replace(cone_logit=z.cone_logit.at[0].set(0.5),
                  barrier_logit=z.barrier_logit.at[9].set(-0.5))
    s0, s1 = space.cfg.softness
    frac = np.log(1.0 / s0) / np.log(s1 / s0) * space.cfg.anneal_frac
    assert float(space.softness(frac)) == pytest.approx(1.0, rel=1e-4)
    # random weights (positions) and a blue-channel term (presences: cone and barrier are
    # less blue than the walkway)
    w = jax.random.normal(jax.random.key(0), (SIZE, SIZE, 3)) - 2.0 * jnp.array([0, 0, 1.0])
    img = jax.jit(lambda z: space.render(None, x, z, None, frac, None))
    g = jax.jit(jax.grad(lambda z: jnp.sum(w * img(z))))(z)
    w64 = np.asarray(w, np.float64)
    return z, g, lambda z: float(np.sum(w64 * np.asarray(img(z), np.float64)))


@pytest.mark.parametrize("leaf, idx", [("cone_u", (0, 0)), ("cone_u", (0, 1)),
                                       ("barrier_u", (9, 0)), ("barrier_turn", (9,)),
                                       ("pose_u", (0,)), ("pose_u", (2,)),
                                       ("cone_logit", (0,)), ("barrier_logit", (9,))])
def test_gradients_match_central_differences(soft_objective, leaf, idx):
    z, g, f = soft_objective
    eps = 3e-3
    a = getattr(z, leaf)
    fd = (f(z.replace(**{leaf: a.at[idx].add(eps)}))
          - f(z.replace(**{leaf: a.at[idx].add(-eps)}))) / (2 * eps)
    analytic = float(getattr(g, leaf)[idx])
    assert abs(analytic) > 0.03, analytic  # the obstacle is in view: a real gradient
    assert analytic == pytest.approx(fd, rel=5e-2, abs=1e-3)


# ----------------------------------------------------------------------------- z0, projection
def test_z0_decodes_to_the_original_deck_and_frame(scene, space, batch):
    layouts, xs = batch[0], batch[1]
    for i in range(B):
        lay, x = _row(layouts, i), _row(xs, i)
        d = space.deck(x, x.vars0, hard=True)
        np.testing.assert_array_equal(np.asarray(d.cone_p > 0.5), np.asarray(lay.cone_mask))
        np.testing.assert_array_equal(np.asarray(d.barrier_p > 0.5),
                                      np.asarray(lay.barrier_mask))
        np.testing.assert_allclose(d.cone_xy, lay.cone_xy, atol=2e-3)
        np.testing.assert_allclose(d.barrier_xy, lay.barrier_xy, atol=2e-3)
        turn = hs._wrap_half_turn(d.barrier_yaw - lay.barrier_yaw)
        np.testing.assert_allclose(turn, 0.0, atol=2e-3)
        np.testing.assert_allclose(d.pose, POSES[i], atol=1e-6)
        exact = scene.render_pose(lay, jnp.asarray(POSES[i]))
        np.testing.assert_allclose(x.image, exact, atol=1e-5)  # jit vs eager
        hard = space.render(None, x, x.vars0, None, 1.0, CFG, hard=True)
        np.testing.assert_allclose(hard, x.image, atol=1e-2)


def test_projection_keeps_one_obstacle_a_slot_and_drops_weak_presences(space, batch):
    xs = batch[1]
    logit = lambda p: float(np.log(p / (1 - p)))  # noqa: E731
    cl, bl = xs.vars0.cone_logit, xs.vars0.barrier_logit
    cl = cl.at[0, 0].set(1.0).at[0, 9].set(3.0).at[0, 4].set(logit(0.4)).at[0, 5].set(
        logit(0.6))
    bl = bl.at[0, 0].set(2.0).at[0, 9].set(0.5).at[0, 4].set(-4.0).at[0, 5].set(-4.0)
    pj = hs.project_batch(space, xs, xs.vars0.replace(cone_logit=cl, barrier_logit=bl))
    lay = jax.tree.map(np.asarray, pj["layout"])
    assert lay.cone_mask.dtype == bool
    assert not (lay.cone_mask & lay.barrier_mask).any()
    assert lay.barrier_mask[0, 0] and not lay.cone_mask[0, 0]  # the larger: the barrier
    assert lay.cone_mask[0, 9] and not lay.barrier_mask[0, 9]  # the larger: the cone
    assert not lay.cone_mask[0, 4] and not lay.barrier_mask[0, 4]  # presence 0.4: absent
    assert lay.cone_mask[0, 5]  # presence 0.6: present
    np.testing.assert_array_equal(lay.cone_mask[1:], np.asarray(batch[0].cone_mask[1:]))


@pytest.mark.parametrize("regime", ["cones", "cones+barriers"])
def test_every_drawn_deck_projects_to_a_realisable_clean_deck(scene, space, regime):
    layouts = hk.sample_layouts(scene, jax.random.split(jax.random.key(11), B), regime)
    assert hs.check_decks(scene.cfg, layouts, POSES) == [""] * B
    xs = hs.instances(space, layouts, POSES)
    pj = hs.project_batch(space, xs, xs.vars0)
    assert hs.check_decks(scene.cfg, pj["layout"], pj["pose"]) == [""] * B
    np.testing.assert_array_equal(np.asarray(pj["layout"].cone_mask),
                                  np.asarray(layouts.cone_mask))
    np.testing.assert_array_equal(np.asarray(pj["layout"].barrier_mask),
                                  np.asarray(layouts.barrier_mask))
    np.testing.assert_allclose(pj["image"], xs.image, atol=1e-2)
    assert float(jnp.max(pj["plausibility"])) < 1e-6  # a drawn deck costs nothing
    for k in ("added", "removed", "robot_shift_m"):
        np.testing.assert_allclose(pj[k], 0.0, atol=1e-5)


def test_a_projected_deck_built_in_mjx_renders_the_searched_frame(scene, space, batch):
    xs = batch[1]
    z = xs.vars0
    # slot 0's cone (in view) becomes a barrier, and the robot shifts and turns
    z = z.replace(cone_logit=z.cone_logit.at[0, 0].set(-4.0),
                  barrier_logit=z.barrier_logit.at[0, 0].set(4.0),
                  pose_u=z.pose_u.at[0].set(jnp.array([0.4, -0.3, 0.5])))
    pj = _row(hs.project_batch(space, xs, z), 0)
    assert bool(pj["layout"].barrier_mask[0]) and not bool(pj["layout"].cone_mask[0])
    assert float(jnp.abs(pj["pose"] - POSES[0]).max()) > 0.1
    assert float(jnp.abs(pj["image"] - xs.image[0]).max()) > 0.1  # not the original frame
    assert hs.check_deck(scene.cfg, pj["layout"], pj["pose"]) == ""
    state = jax.jit(scene.reset)(jax.random.key(0), pj["layout"], pj["pose"])
    lay, pose = hs.layout_from_mjx(scene, state.data)
    np.testing.assert_array_equal(np.asarray(lay.cone_mask), np.asarray(pj["layout"].cone_mask))
    np.testing.assert_array_equal(np.asarray(lay.barrier_mask),
                                  np.asarray(pj["layout"].barrier_mask))
    np.testing.assert_allclose(scene.render_pose(lay, pose), pj["image"], atol=1e-4)


# ----------------------------------------------------------------------------- exact checks
def _edit(lay, **changes):
    """A numpy copy of ``lay`` with ``changes``: field -> {index: value}."""
    lay = jax.tree.map(lambda a: np.array(a), lay)
    for field, at in changes.items():
        a = getattr(lay, field)
        for i, v in at.items():
            a[i] = v
    return lay


@pytest.mark.parametrize("changes, pose, reason", [
    ({"cone_xy": {0: (-5.0, -2.0)}}, None, "a cone off the walkway"),  # on the equipment
    ({"cone_xy": {0: (-9.4, -2.0)}}, None, "a cone off the walkway"),  # in the sea
    ({"barrier_xy": {9: (-4.5, -6.2)}}, None, "a barrier off the walkway"),  # past the rail
    ({"barrier_yaw": {9: 0.0}, "barrier_xy": {9: (-4.5, -6.45)}}, None,
     "a barrier off the walkway"),  # turned along the railing, over it
    ({}, (-5.0, -2.0, np.pi / 2), "the robot off the walkway"),
    ({"cone_xy": {0: (-7.3, -4.3)}}, None, "a cone on the robot"),
    ({"barrier_xy": {9: (-7.3, -4.6)}}, None, "a barrier on the robot"),
    ({"cone_mask": {1: True}, "barrier_mask": {1: False}, "cone_xy": {1: "next to 0"}}, None,
     "two cones overlap"),
    ({"cone_mask": {9: True}}, None, "two obstacles in one slot"),
    ({"cone_xy": {0: (np.nan, 0.0)}}, None, "non-finite"),
])
def test_a_deck_off_the_walkway_or_overlapping_is_refused(scene, changes, pose, reason):
    lay0, pose0 = _view_layout(scene), POSES[0]
    assert hs.check_deck(scene.cfg, lay0, pose0) == ""
    if changes.get("cone_xy", {}).get(1) == "next to 0":
        changes["cone_xy"][1] = np.asarray(lay0.cone_xy[0]) + np.array([0.3, 0.1])
    got = hs.check_deck(scene.cfg, _edit(lay0, **changes), pose0 if pose is None else
                        np.asarray(pose))
    assert reason in got, got


def test_the_robot_across_the_equipment_corner_is_refused(scene):
    apex, n = np.array([-6.0, -3.5]), np.array([1.0, 1.0]) / np.sqrt(2)
    c = apex - 0.135 * n  # the corner 0.2 m inside the robot's side, its four corners out
    pose = np.array([c[0], c[1], -np.pi / 4])
    state = jax.jit(scene.reset)(jax.random.key(0), hk.empty_layout(scene.cfg),
                                 jnp.asarray(pose, jnp.float32))
    assert float(hk.contact_dist(state.data).min()) < -0.1  # MJX: the hull is in the equipment
    assert "off the walkway" in hs.check_deck(scene.cfg, hk.empty_layout(scene.cfg), pose)


def test_the_bounds_keep_any_decoded_deck_on_the_walkway(scene, space, batch):
    xs = batch[1]
    leaves, tree = jax.tree.flatten(xs.vars0)
    reasons = []
    for k in range(4):
        keys = jax.random.split(jax.random.key(100 + k), len(leaves))
        z = jax.tree.unflatten(tree, [10.0 * jax.random.normal(kk, a.shape)
                                      for kk, a in zip(keys, leaves)])
        pj = hs.project_batch(space, xs, z)
        assert int(pj["layout"].cone_mask.sum() + pj["layout"].barrier_mask.sum()) > B * 5
        reasons += hs.check_decks(scene.cfg, pj["layout"], pj["pose"])
    assert not [r for r in reasons if "off the walkway" in r or "one slot" in r], reasons


def test_plausibility_is_zero_for_the_original_and_prices_a_cone_on_the_robot(space, batch):
    xs = batch[1]
    for i in range(B):
        x = _row(xs, i)
        d = space.deck(x, x.vars0, hard=True)
        assert float(hs.plausibility(space, d)) < 1e-6
    x = _row(xs, 0)
    d = space.deck(x, x.vars0, hard=True)
    ahead = x.pose[:2] + 0.3 * jnp.array([jnp.cos(x.pose[2]), jnp.sin(x.pose[2])])
    on = lambda p: float(hs.plausibility(space, d.replace(  # noqa: E731
        cone_xy=d.cone_xy.at[0].set(ahead), cone_p=d.cone_p.at[0].set(p))))
    assert on(1.0) > on(0.5) > 0.1  # weighted by the presence


# ----------------------------------------------------------------------------- the search
def test_batch_search_equals_a_loop_of_single_searches(space, batch, searched):
    _, xs, goals, keys, params = batch
    out = searched
    assert out.objective.shape == (B,) and out.prediction.shape == (B, 10)
    assert out.x_cf.shape == (B, SIZE, SIZE, 3) and out.z.cone_u.shape == (B, 10, 2)
    single = jax.jit(lambda x, g, k: search.single_search(space, C, P, params, x, g, k,
                                                          cfg=CFG))
    for i in range(B):
        one = single(_row(xs, i), goals[i], keys[i])
        np.testing.assert_allclose(out.objective[i], one.objective, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(out.prediction[i], one.prediction, atol=1e-5)
        for a, b in zip(jax.tree.leaves(_row(out.z, i)), jax.tree.leaves(one.z)):
            np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-5)
        assert int(out.best_step[i]) == int(one.best_step)


def test_restarts_return_the_best_of_their_objectives(space, batch, searched):
    _, xs, goals, keys, params = batch
    # one instance, three restarts: the same search shapes as the B = 3 batch (no compile)
    out = search.batch_search(space, C, P, params, _row(xs, slice(0, 1)), goals[:1],
                              keys[:1], cfg=CFG, restarts=3)
    assert out.restart_objective.shape == (1, 3) and out.objective.shape == (1,)
    assert 0 <= int(out.restart[0]) < 3
    ro = np.asarray(out.restart_objective)
    assert np.all(np.isfinite(ro))
    np.testing.assert_allclose(out.objective, ro.min(1), rtol=1e-6)
    np.testing.assert_allclose(out.objective[0], ro[0, int(out.restart[0])], rtol=1e-6)
    # restart 0 starts at z0: it is the plain search of that instance
    np.testing.assert_allclose(ro[0, 0], searched.objective[0], rtol=1e-5)
    assert len(set(np.round(ro[0], 5))) == 3  # the random starts lead elsewhere


def test_search_lowers_the_objective_and_returns_what_projects(space, batch, searched):
    xs = batch[1]
    out = searched
    obj, obj0 = np.asarray(out.objective), np.asarray(out.objective0)
    assert np.all(np.isfinite(obj)) and not np.asarray(out.diverged).any()
    assert np.all(obj <= obj0 + 1e-6), (obj, obj0)
    assert np.any(obj < obj0 - 1e-3)  # and it found something better somewhere
    # the result is the projected deck: its exact frame is x_cf
    pj = hs.project_batch(space, xs, out.z)
    np.testing.assert_allclose(pj["image"], out.x_cf, atol=1e-5)
    # z0 is the original deck: objective0 is scored on the original frame
    np.testing.assert_allclose(out.z0.cone_logit, xs.vars0.cone_logit)


def test_random_search_improves_with_the_budget(space, batch):
    _, xs, goals, keys, params = batch
    r = search.random_search(space, C, P, params, xs, goals, keys, cfg=CFG, budgets=(2, 8),
                             keep=3)
    obj = np.asarray(r.objective)  # [B, budgets, keep], best first
    assert obj.shape == (B, 2, 3) and np.all(np.isfinite(obj[:, 1]))
    assert np.all(obj[:, 1, 0] <= obj[:, 0, 0])
    assert np.all(np.diff(obj[:, 1], axis=-1) >= 0)  # sorted, best first
    assert np.all(np.isinf(obj[:, 0, 2]))  # two draws cannot fill three places
    idx = np.asarray(r.index)
    assert np.all((idx[:, 1] >= 0) & (idx[:, 1] < 8)) and np.all(idx[:, 0, :2] < 2)
    assert len({int(i) for i in idx[0, 1]}) == 3  # three different draws kept
    assert r.evaluations.tolist() == [2, 8]
    assert r.z.cone_logit.shape == (B, 2, 3, 10)


def test_screened_draws_are_their_closed_loop_errors_best_first(space, batch):
    """``random_search`` scored by the closed loop keeps the draws with the lowest kinematic
    drive error, and that error is the closed loop's on the kept draw's projected deck."""
    _, xs, goals, keys, params = batch
    r = search.random_search(space, C, P, params, xs, goals, keys, cfg=CFG, budgets=(2, 6),
                             keep=3, score=hs.closed_loop_score,
                             evaluations_per_draw=space.closed_loop_passes)
    err = np.asarray(r.objective)
    assert err.shape == (B, 2, 3) and np.isfinite(err[:, 1, 0]).all()
    ranked = np.where(np.isinf(err), 1e9, err)  # refused places (inf) last
    assert np.all(np.diff(ranked, axis=-1) >= 0)
    assert r.evaluations.tolist() == [2 * space.closed_loop_passes, 6 * space.closed_loop_passes]
    policy = lambda im: P(params.predictor, im[None])[0]  # noqa: E731
    for i in range(B):
        d = space.deck(_row(xs, i), jax.tree.map(lambda a: a[i, 1, 0], r.z), hard=True)
        e = np.linalg.norm(np.asarray(space.closed_loop_points(policy, d))
                           - np.asarray(goals[i]).reshape(5, 2), axis=-1).mean()
        assert e == pytest.approx(err[i, 1, 0], rel=1e-4, abs=1e-5)
    # Two draws for three places: the third holds the original deck at error inf.
    assert np.all(np.isinf(err[:, 0, 2]))
    for leaf, leaf0 in zip(jax.tree.leaves(r.z), jax.tree.leaves(xs.vars0)):
        np.testing.assert_array_equal(np.asarray(leaf)[:, 0, 2], np.asarray(leaf0))


def test_pool_keeps_each_pairs_best_verified_deck():
    from cgen_jax.pipelines import husky_scene
    n = 4

    def drove(ver, err, tag):
        return {"verified": np.array(ver), "error_after": np.array(err, float),
                "candidates_unrealisable": np.array([0, 1, 2, 0]) * (tag == "b"),
                "verified_first": np.array(ver) * (tag == "a"),
                "realisable": np.ones(n, bool), "error_before": np.full(n, 2.0),
                "reason": [tag] * n, "layout": {"xy": np.full((n, 2), tag == "b", float)},
                "mjx_rollouts_per_pair": 8, "evaluations_per_pair": 100,
                "candidate_reasons": [tag], "draws": 3}
    a = drove([1, 1, 0, 0], [0.5, 0.2, 0.1, 0.9], "a")
    b = drove([1, 0, 1, 0], [0.3, 0.1, 0.4, 0.1], "b")
    p = husky_scene.pool([a, b])
    assert p["source"].tolist() == [1, 0, 1, 0]  # lower verified error; neither: the first
    assert p["verified"].tolist() == [1, 1, 1, 0]
    assert p["error_after"].tolist() == [0.3, 0.2, 0.4, 0.9]
    assert p["reason"] == ["b", "a", "b", "a"] and p["layout"]["xy"][:, 0].tolist() == [1, 0, 1, 0]
    assert p["mjx_rollouts_per_pair"] == 16 and p["evaluations_per_pair"] == 200
    assert p["candidate_reasons"] == ["a", "b"] and "draws" not in p
    assert p["candidates_unrealisable"].tolist() == [0, 1, 2, 0]  # summed over both sets
    assert p["verified_first"].tolist() == [1, 1, 0, 0]  # the first set's


def test_by_mode_keeps_each_sweep_and_reads_it_back_for_the_same_inputs(scene, tmp_path,
                                                                       monkeypatch):
    from cgen_jax.pipelines import husky_scene
    from cgen_jax.pipelines.common import Stages
    calls = []

    def decks(cfg, scene_, predict, critic, params, layouts, poses, goals, key, *, mode,
              verify, thetas):
        calls.append(mode)
        return {"verified": np.ones(len(poses), bool), "mode": mode}
    monkeypatch.setattr(husky_scene, "counterfactual_decks", decks)
    layout = scene.sample_layout(jax.random.key(0), "cones")
    layouts = jax.tree.map(lambda a: np.stack([np.asarray(a)] * 2), layout)
    poses, goals = np.zeros((2, 3), np.float32), np.zeros((2, 5, 2), np.float32)
    cfg = husky_scene.SceneSearchConfig()
    params = search.SearchParams(None, {"w": np.ones(2)}, {"w": np.zeros(3)})

    def sweep(key, params=params):
        return husky_scene.by_mode(cfg, scene, None, None, params, layouts, poses, goals, key,
                                   verify=husky_scene.vh.HuskyVerifyConfig(), thetas=np.zeros(2),
                                   stages=Stages("t", lambda m: 0), name="a",
                                   cache_dir=tmp_path)
    first = sweep(jax.random.key(1))
    assert calls == ["pose", "environment"] and not first["pose"]["reused"]
    again = sweep(jax.random.key(1))
    assert calls == ["pose", "environment"] and again["environment"]["reused"]
    assert again["environment"]["mode"] == "environment"
    sweep(jax.random.key(2))  # another key: searched again
    sweep(jax.random.key(2), search.SearchParams(None, {"w": np.ones(2)}, {"w": np.ones(3)}))
    assert len(calls) == 6  # and another controller


# ----------------------------------------------------------------------------- bad input
@pytest.mark.parametrize("kw, match", [
    ({"barrier_lateral_m": (0.9, 0.5)}, "barrier_lateral_m"),
    ({"softness": (0.1, 1.0)}, "softness"),
    ({"price_obstacle": -0.01}, "price_obstacle"),
    ({"cone_band_m": 0.0}, "cone_band_m"),
    ({"lookahead_s": (5,)}, "lookahead_s"),
])
def test_bad_space_configs_are_refused(kw, match):
    with pytest.raises(ValueError, match=match):
        hs.SceneSpaceConfig(**kw)


@pytest.mark.parametrize("bad, match", [
    (lambda xs: xs.replace(pose=xs.pose.at[0, 0].set(jnp.nan)), "NaN"),
    (lambda xs: xs.replace(pose=xs.pose[:, :2]), "poses"),
])
def test_bad_scene_instances_are_refused_in_one_line(space, batch, bad, match):
    _, xs, goals, keys, params = batch
    with pytest.raises(ValueError, match=match):
        search.batch_search(space, C, P, params, bad(xs), goals, keys, cfg=CFG)


def test_zero_restarts_are_refused(space, batch):
    _, xs, goals, keys, params = batch
    with pytest.raises(ValueError, match="restarts"):
        search.batch_search(space, C, P, params, xs, goals, keys, cfg=CFG, restarts=0)


def test_a_plain_image_batch_is_refused_by_the_scene_space(space, batch):
    _, xs, goals, keys, params = batch
    with pytest.raises(ValueError, match="SceneInstance"):
        search.batch_search(space, C, P, params, xs.image, goals, keys, cfg=CFG)
