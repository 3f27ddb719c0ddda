"""The noise baseline: η* against its definition, batched vs per instance, bad input; the
whole analysis and its augmentation on the tiny preset."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cgen_jax import robustness as rb
from cgen_jax.io import dumps


def linear(params, x):  # P(x) = w · mean(x) on ten outputs: Δ(η) is known in closed form
    return jnp.broadcast_to(params * jnp.mean(x, axis=(-3, -2, -1))[..., None],
                            x.shape[:-3] + (10,))


def test_critical_gain_matches_its_definition():
    cfg = rb.NoiseConfig(epsilon=0.1, max_eta=2.0, n_etas=201, draws=3, clip=False)
    x = jnp.full((8, 8, 1), 0.5)
    key = jax.random.key(0)
    eta, delta = rb.critical_gain(linear, 4.0, x, key, cfg)
    mu = jax.random.normal(key, x.shape)
    expected = 10 * (4.0 * np.asarray(cfg.etas) * float(jnp.mean(mu))) ** 2
    np.testing.assert_allclose(np.asarray(delta), expected, rtol=1e-4, atol=1e-7)
    first = cfg.etas[np.argmax(expected > 0.1)] if (expected > 0.1).any() else np.inf
    assert float(eta) == pytest.approx(first)


def test_batched_equals_per_instance_and_never_exceeded_is_inf():
    cfg = rb.NoiseConfig(draws=4)
    xs = jax.random.uniform(jax.random.key(1), (5, 8, 8, 3))
    res = rb.noise_baseline(linear, 40.0, xs, jax.random.key(2), cfg)
    assert res.eta_star.shape == (5, 4) and res.delta.shape == (5, 4, cfg.n_etas)
    keys = jax.random.split(jax.random.key(2), (5, 4))
    for s in range(5):
        for d in range(4):
            eta, _ = rb.critical_gain(linear, 40.0, xs[s], keys[s, d], cfg)
            assert float(res.eta_star[s, d]) == pytest.approx(float(eta))
    flat = rb.noise_baseline(linear, 0.0, xs, jax.random.key(2), cfg)  # P ignores its input
    assert np.all(np.isinf(np.asarray(flat.eta_star)))


def test_bad_inputs_and_configs_are_refused():
    with pytest.raises(ValueError, match="scenarios must be float in"):
        rb.noise_baseline(linear, 1.0, np.zeros((2, 8, 8, 3), np.uint8), jax.random.key(0))
    with pytest.raises(ValueError, match="NaN"):
        rb.noise_baseline(linear, 1.0, np.full((2, 8, 8, 3), np.nan, np.float32),
                          jax.random.key(0))
    with pytest.raises(ValueError, match=r"\[B, H, W, C\]"):
        rb.noise_baseline(linear, 1.0, np.zeros((8, 8, 3), np.float32), jax.random.key(0))
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        rb.noise_baseline(linear, 1.0, np.full((2, 8, 8, 3), 2.0, np.float32),
                          jax.random.key(0))
    with pytest.raises(ValueError, match="reduce"):
        rb.NoiseConfig(reduce="max")
    from cgen_jax.pipelines import robustness
    with pytest.raises(ValueError, match="decks must be 'failure' or 'goal'"):
        robustness.AugmentConfig(decks="random")
    with pytest.raises(ValueError, match="eval_layouts must be positive"):
        robustness.AugmentConfig(eval_layouts=0)
    tiny = robustness.get_config("tiny")
    for kw in ({"augment": "d"}, {"augment": "a", "space": "latent"}):
        with pytest.raises(ValueError, match="augment"):
            robustness.run(tiny, "/nonexistent/never_written", **kw)
    with pytest.raises(ValueError, match="augment 'a' is for the failure decks"):
        robustness.run(dataclasses.replace(tiny, augment=robustness.AugmentConfig(decks="goal")),
                       "/nonexistent/never_written", augment="a")


def test_cf_sweep_is_the_batched_search_on_the_scenario_goal_grid():
    from cgen_jax import nets, search
    arch = nets.ConvArch((16, 16, 3), (4, 8, 8, 8), (2, 2, 1, 1), 8)
    vae, cr, pr = nets.VAE(arch), nets.Classifier(arch), nets.Predictor(arch, 10, (16,))
    k = jax.random.key(0)
    x1 = jnp.zeros((1, 16, 16, 3))
    params = search.SearchParams(vae.init(k, x1, jax.random.key(9))["params"],
                                 cr.init(jax.random.key(1), x1)["params"],
                                 pr.init(jax.random.key(2), x1)["params"])
    fns = (nets.apply_fn(vae, "decode"), nets.apply_fn(cr), nets.apply_fn(pr))
    xs = jax.random.uniform(jax.random.key(3), (3, 16, 16, 3))
    goals = jax.random.normal(jax.random.key(4), (2, 5, 2))
    cfg = search.SearchConfig(steps=5)
    enc = nets.apply_fn(vae, "encode")
    res = rb.cf_sweep(*fns, params, xs, goals, jax.random.key(5), cfg=cfg, encode=enc)
    assert res.l_cgen.shape == (3, 2) and res.x_cf.shape == (3, 2, 16, 16, 3)
    idx, g = search.pairs(3, goals)
    flat = search.batch_search(*fns, params, xs[idx], g, jax.random.split(jax.random.key(5), 6),
                               cfg=cfg, encode=enc)
    np.testing.assert_allclose(np.asarray(res.l_cgen).ravel(), np.asarray(flat.parts.l_cgen),
                               rtol=1e-6)
    np.testing.assert_allclose(np.asarray(res.x_cf[1, 0]), np.asarray(flat.x_cf[2]), atol=1e-6)


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """The script itself, ``experiments/robustness.py --preset tiny --augment``, once for this
    module."""
    import importlib.util
    import json

    from cgen_jax.pipelines import robustness
    from tests.conftest import REPO
    out = tmp_path_factory.mktemp("robustness_tiny")
    spec = importlib.util.spec_from_file_location("robustness_script",
                                                  REPO / "experiments" / "robustness.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    assert script.main(["--preset", "tiny", "--out", str(out), "--augment", "--no-progress"]) == 0
    return robustness.get_config("tiny"), out, json.loads((out / "results.json").read_text())


@pytest.mark.slow
def test_robustness_tiny_end_to_end(tiny_run):
    import json

    _, tmp_path, res = tiny_run
    saved = json.loads((tmp_path / "results.json").read_text())
    assert saved["scenario_groups"][0] == "none" and saved["scenario_groups"].count(
        "barriers") >= 2
    for name in "abc":
        row = saved["controllers"][name]
        for key in ("noise_eta_star_mean", "noise_eta_star_std", "cf_loss", "cf_loss_g",
                    "cf_loss_p", "cf_loss_c", "modifications_mean",
                    "verified_improvement_rate", "per_scenario"):
            assert key in row, key
        assert len(row["per_scenario"]) == res["n_scenarios"]
    for f in ("noise.png", "cf_heatmap.png", "counterfactuals.png", "counterfactuals.npz"):
        assert (tmp_path / f).is_file(), f
    assert "peak_rss_gb" in saved["memory"] and "total_s" in saved["timings_s"]
    gt = saved["ground_truth"]  # every controller toured on fresh layouts of every regime
    assert gt["n_layouts"] == 2 and set(gt["regimes"]) == {"none", "cones", "cones+barriers"}
    assert sorted(gt["rank"]) == ["a", "b", "c"] and gt["overall"]["a"]["tours"] == 6
    # KING's scheme by default: b's failure-inducing edits of four fresh layouts
    aug = saved["augment"]
    assert aug["controller"] == "b" and aug["decks"] == "failure" and aug["pool"]["decks"] == 4
    assert aug["selected"] + sum(aug["not_selected"].values()) == 4
    if aug["selected"] == 0:
        assert "nothing retrained" in aug["result"]
    else:
        assert {"b+cf", "b+random", "b+source"} <= set(aug["models"])
    # (reuse of the checkpoints by a rerun: tests/test_husky.py, the same `husky.prepare`)


@pytest.mark.slow
def test_augmentation_retrains_on_demos_of_the_counterfactual_decks(tiny_run, monkeypatch):
    """The augmentation's plumbing with every deck made realisable (one cone taken away):
    demos on both deck sets, two retrained controllers, every model toured and swept."""
    from cgen_jax.scenes.husky import goals as gl
    from cgen_jax.pipelines import husky, robustness
    from cgen_jax.pipelines.common import Stages

    cfg, out, res = tiny_run
    real = robustness.vh.verify_husky

    def realisable(*args, **kw):
        v = real(*args, **kw)
        lay = args[4]
        v["realisable"] = np.ones_like(v["realisable"])
        v["layouts_after"] = dataclasses.replace(
            lay, cone_mask=np.asarray(lay.cone_mask).copy() & (np.arange(
                lay.cone_mask.shape[1]) > 0))
        return v

    monkeypatch.setattr(robustness.vh, "verify_husky", realisable)
    prep = husky.prepare(cfg.husky, out, seed=0, progress=False, log=lambda m: 0)
    sc = robustness.scenarios(cfg, prep)
    goals = np.asarray(gl.goal_grid(cfg.n_goals, prep.speed)[1])
    keys = tuple(jax.random.split(jax.random.key(3)))
    block = robustness.augment_controller(
        cfg, prep, out / "aug", seed=0, name="b", sc=sc, goals=goals,
        fns=husky.search_fns(prep), search_keys=keys, before=res["controllers"]["b"],
        stages=Stages("t", lambda m: 0), log=lambda m: 0, progress=False)
    assert block["selected"] == 4
    assert set(block["models"]) == {"b", "b+cf", "b+source", "a"}
    for m, row in block["models"].items():
        t = row["tours"]
        assert t["n_layouts"] == 2 and t["completion_ci"][0] <= t["completion_rate"] <= t[
            "completion_ci"][1]
        assert (row["cf_loss"] is None) == (m == "a")
    assert block["demos"]["cf"]["decks"] == block["demos"]["source"]["decks"] == 4
    for f in ("augment.png", "augment_decks.png"):
        assert (out / "aug" / f).is_file(), f
    # Retrained with the same key on more data: different weights from b's.
    from cgen_jax import checkpoint
    retrained = checkpoint.restore(out / "aug" / "checkpoints" / "controller_b_cf")
    diff = jax.tree.map(lambda a, b: float(np.abs(np.asarray(a) - np.asarray(b)).max()),
                        retrained, prep.controllers["b"])
    assert max(jax.tree.leaves(diff)) > 0


@pytest.mark.slow
def test_scene_augmentation_compares_counterfactual_random_and_source_decks(tiny_run,
                                                                            monkeypatch):
    """The scene-space augmentation's plumbing with every searched deck made verified (one
    cone taken away): demos on the counterfactual, random and source decks, three retrained
    controllers, every model toured on the same layouts, paired differences."""
    from cgen_jax.pipelines import husky, husky_scene, robustness
    from cgen_jax.pipelines.common import Stages

    cfg, out, _ = tiny_run
    real = husky_scene.counterfactual_decks

    def verified(*args, **kw):
        r = real(*args, **kw)
        lay = args[5]
        r["layout"] = dataclasses.replace(lay, cone_mask=np.asarray(lay.cone_mask) & (
            np.arange(lay.cone_mask.shape[1]) > 0))
        r["verified"] = np.ones_like(r["verified"])
        r["cones_removed"] = np.ones_like(r["cones_removed"])
        r.pop("pooled", None)
        return r

    monkeypatch.setattr(husky_scene, "counterfactual_decks", verified)
    prep = husky.prepare(cfg.husky, out, seed=0, progress=False, log=lambda m: 0)
    block = robustness.augment_scene(cfg, prep, out / "aug_scene", seed=0, name="b",
                                     stages=Stages("t", lambda m: 0), log=lambda m: 0,
                                     progress=False)
    # Four qualified (2 frames x 2 goals), one kept per source deck: every set holds distinct
    # decks, as many in each.
    n = block["selected"]
    assert block["qualified"] == 4 and n == block["source_decks"] >= 1
    assert block["not_selected"]["same_source_deck"] == 4 - n
    assert block["selected_edits"]["cones_removed"] == 1.0
    assert block["demos"]["cf"]["decks"] == block["demos"]["random"]["decks"] == n
    assert block["demos"]["source"]["decks"] == n
    assert set(block["models"]) <= {"b", "b+cf", "b+random", "b+source", "a"}
    assert {"b", "a"} <= set(block["models"])
    tours = {m: r["tours"] for m, r in block["models"].items()}
    assert all(t["n_layouts"] == 2 for t in tours.values())
    if {"b+cf", "b+random", "b+source"} <= set(tours):
        assert {"b+cf - b+random", "b+cf - b+source"} <= set(block["paired_progress"])
    assert (out / "aug_scene" / "augment.png").is_file()


@pytest.mark.slow
def test_failure_augmentation_adds_the_failure_decks_against_random_and_source_decks(
        tiny_run, monkeypatch):
    """KING's scheme's plumbing with every deck made a verified failure (one cone taken
    away; retraining stubbed, ``_retrain_on`` has its own test above): the demonstrator tours
    the failure decks, as many random decks and the decks before the edit; every model tours
    the held-out layouts and the failure decks of a fresh draw from the pose it failed at."""
    from cgen_jax.pipelines import husky, husky_failure, robustness
    from cgen_jax.pipelines.common import Stages

    cfg, out, _ = tiny_run
    real, toured = husky_failure.failure_edits, {}

    def broken(*args, **kw):
        r = real(*args, **kw)
        lay = r["layout_before"]
        r["layout_chosen"] = dataclasses.replace(lay, cone_mask=np.asarray(lay.cone_mask) & (
            np.arange(lay.cone_mask.shape[1]) > 0))
        n = len(r["found"])
        r["found"], r["failed_before"] = np.ones(n, bool), np.arange(n) == 0
        r["min_edits"] = np.where(r["failed_before"], 0.0, 1.0)
        return r

    def demos_on(scene, key, layouts, *, regime, **kw):
        toured[regime] = layouts
        return real_demos(scene, key, layouts, regime=regime, **kw)

    real_demos, real_tour, real_decks = (robustness.ds.husky_demos_on, robustness._tour,
                                         robustness._failure_decks)
    drawn, tours = [], []
    monkeypatch.setattr(robustness, "_failure_decks",
                        lambda *a: drawn.append(real_decks(*a)) or drawn[-1])
    monkeypatch.setattr(robustness, "_tour", lambda scene, predict, mpc_cfg, params, keys, lay: (
        tours.append((keys, lay)) or real_tour(scene, predict, mpc_cfg, params, keys, lay)))
    monkeypatch.setattr(husky_failure, "failure_edits", broken)
    monkeypatch.setattr(robustness.ds, "husky_demos_on", demos_on)
    monkeypatch.setattr(robustness, "_retrain_on", lambda cfg, prep, out, seed, name, extra,
                        *a: {f"{name}+{k}": prep.controllers[name] for k in extra})
    prep = husky.prepare(cfg.husky, out, seed=0, progress=False, log=lambda m: 0)
    block = robustness.augment_failure(cfg, prep, out / "aug_fail", seed=0, name="b",
                                       stages=Stages("t", lambda m: 0), log=lambda m: 0,
                                       progress=False)
    n = cfg.augment.failure_layouts - 1  # the deck failed unedited is not added
    assert block["decks"] == "failure" and block["selected"] == n
    assert block["not_selected"] == {"failed_unedited": 1, "no_failure_found": 0}
    assert block["selected_edits"]["counts"] == {1: n}
    # the counterfactual decks are the source decks less their first cone; random ones as many
    cf, src = toured["cf"], toured["source"]
    np.testing.assert_array_equal(np.asarray(cf.cone_xy), np.asarray(src.cone_xy))
    assert np.asarray(src.cone_mask)[:, 0].any() and not np.asarray(cf.cone_mask)[:, 0].any()
    assert len(np.asarray(toured["random"].cone_mask)) == n
    assert set(block["models"]) == {"b", "b+cf", "b+random", "b+source", "a"}
    ev = block["eval_decks"]["broken"]
    assert ev == cfg.augment.eval_layouts - 1
    for m, row in block["models"].items():
        assert row["tours"]["n_layouts"] == cfg.augment.tour_layouts
        assert row["failure_decks"]["n_layouts"] == ev
        assert len(row["failure_decks"]["progress"]) == ev
    # each tour of a failure deck starts where b failed on it (the same world key)
    ev_decks = drawn[1]
    keys, lay = tours[-1]
    np.testing.assert_allclose(husky_failure.start_poses(prep.scene, keys, lay),
                               np.asarray(ev_decks["pose_before"])[ev_decks["broken"]])
    assert "a - b" not in block["paired_progress_failure_decks"]  # b fails them by construction
    # the stub retrains nothing: every b+ model drives exactly as b on the same layouts
    for where, pairs in (("tours", "paired_progress"),
                         ("failure_decks", "paired_progress_failure_decks")):
        assert block[pairs]["b+cf - b+random"]["mean"] == 0.0
        assert block["models"]["b+cf"][where]["progress"] == block["models"]["b"][where][
            "progress"]
    s = robustness.augment_over_seeds([block, block])
    assert s["decks"] == "failure" and s["eval_decks"]["mean"] == ev
    assert "b+cf - b+source" in s["paired_progress_failure_decks"]
    assert "failure_decks" in s["models"]["a"]
    for f in ("augment.png", "augment_decks.png"):
        assert (out / "aug_fail" / f).is_file(), f


def test_ground_truth_tours_every_controller_on_the_same_fresh_layouts(tiny_run):
    from cgen_jax.scenes.husky import controller as mpc
    from cgen_jax.pipelines import husky, robustness
    from cgen_jax.scenes.husky import sim as hk

    cfg, out, _ = tiny_run
    prep = husky.prepare(cfg.husky, out, seed=0, progress=False, log=lambda m: 0)
    params = {"a": prep.controllers["a"], "b": prep.controllers["b"],
              "a again": prep.controllers["a"]}
    key = jax.random.key(4)
    gt = robustness.ground_truth(prep.scene, prep.predict, params, key, 3,
                                 regimes=("none", "cones+barriers"),
                                 mpc_cfg=mpc.MPCConfig(horizon_s=4.0))
    assert set(gt["regimes"]) == {"none", "cones+barriers"} and gt["n_layouts"] == 3
    # The same layouts and world keys for every controller: a controller against itself
    # differs by nothing, and a regime's row is the plain batched tour on that regime.
    for regime, r in gt["regimes"].items():
        assert r["controllers"]["a"] == r["controllers"]["a again"]
        assert r["paired_progress"]["a-a again"]["mean"] == 0.0
        lo, hi = r["controllers"]["b"]["completion_ci"]
        assert lo <= r["controllers"]["b"]["completion_rate"] <= hi
    k = jax.random.split(key, 2)[1]  # cones+barriers: the second regime's key
    k_lay, k_run = jax.random.split(k)
    ref = mpc.batch_rollout(prep.scene, prep.predict, mpc.MPCConfig(horizon_s=4.0),
                            params["b"], jax.random.split(k_run, 3),
                            hk.sample_layouts(prep.scene, jax.random.split(k_lay, 3),
                                              "cones+barriers"))
    assert gt["regimes"]["cones+barriers"]["controllers"]["b"]["mean_progress"] == (
        pytest.approx(float(np.mean(ref["progress"]))))
    o = gt["overall"]["b"]
    assert o["tours"] == 6 and o["mean_progress"] == pytest.approx(np.mean(
        [gt["regimes"][g]["controllers"]["b"]["mean_progress"] for g in gt["regimes"]]))
    assert sorted(gt["rank"]) == sorted(params)
    with pytest.raises(ValueError, match="n_layouts"):
        robustness.ground_truth(prep.scene, prep.predict, params, key, 0)


@pytest.mark.slow
def test_same_seed_same_results(tiny_run, tmp_path):
    """A second run from nothing with the same seed writes the same results.json, bit for bit
    but for the fields that time the machine."""
    import json

    from cgen_jax.pipelines import robustness
    from cgen_jax.pipelines.common import without_timings
    cfg, out, _ = tiny_run
    robustness.run(cfg, tmp_path, seed=0, progress=False, log=lambda m: 0, augment="b",
                   preset="tiny")
    a = json.loads((out / "results.json").read_text())
    b = json.loads((tmp_path / "results.json").read_text())
    assert "timings_s" in a and "timings_s" not in without_timings(a)
    # the commit and the tree's state may move between the two runs (a commit during the tests)
    prov_a, prov_b = a.pop("provenance"), b.pop("provenance")
    assert prov_a["versions"] == prov_b["versions"]
    assert without_timings(a) == without_timings(b)


@pytest.mark.slow
def test_variants_the_second_draw_latent_path_and_rank_agreement(tiny_run, tmp_path):
    """One run on the tiny run's checkpoints with an extra controller (``husky.VARIANTS``),
    a second draw, the failure edits and ``space="both"``: the variant gets every measure a /
    b / c get, the ground truth tours all of them, ``rank_agreement`` correlates each measure with it, the
    held-out pairs get the latent path beside the scene rows, and a's scene row is the
    tiny run's."""
    import dataclasses
    import json
    import shutil

    from cgen_jax.pipelines import robustness
    from cgen_jax.pipelines.common import without_timings
    cfg, out, _ = tiny_run
    shutil.copytree(out / "checkpoints", tmp_path / "checkpoints")
    shutil.copytree(out / "data", tmp_path / "data")
    from cgen_jax.pipelines import husky_failure
    small = husky_failure.FailureConfig(draws=2, keep=1, horizon_s=2.0)
    res = robustness.run(dataclasses.replace(cfg, variants=("a_plain",), second_draw=1,
                                             failure_decks=1, failure=small),
                         tmp_path, seed=0, progress=False, log=lambda m: 0, space="both",
                         preset="tiny")
    names = ["a", "b", "c", "a_plain"]
    assert list(res["controllers"]) == names
    assert res["controllers"]["a_plain"]["trained_on"] == "cones+barriers"
    rep = res["training"]["controllers"]["a_plain"]
    assert rep["base"] == "a" and rep["augmentation"] is False
    assert sorted(res["ground_truth"]["overall"]) == sorted(names)
    ra = res["rank_agreement"]
    assert ra["controllers"] == names and len(ra["ground_truth"]["completion_rate"]) == 4
    assert ra["ground_truth_cost"]["mjx_rollouts"] == 3 * cfg.truth_layouts
    for name in names:  # one deck a regime, the same for every controller
        f = res["controllers"][name]["failure"]
        assert f["decks"] == 3 and sorted(f["regimes"]) == sorted(("none", "cones",
                                                                   "cones+barriers"))
        assert 0.0 <= f["min_edits_mean"] <= f["censored_at"]
        assert f["failed_before_rate"] + f["broken_rate"] + f["held_rate"] == pytest.approx(1.0)
        decks = np.load(tmp_path / f"failure_{name}.npz")
        assert decks["cones/min_edits"].shape == (1,)
        assert decks["cones+barriers/layout_chosen/cone_mask"].shape[0] == 1
    f = ra["measures"]["failure_min_edits"]  # one deck a regime, one kept edit
    assert 3 * 2 <= f["mjx_rollouts"] <= 3 * 3 and f["simulated_s"] > 0
    for m in ("noise_eta_star", "cf_loss", "pose_verified_rate", "latent_cf_loss",
              "failure_min_edits"):
        row = ra["measures"][m]
        assert len(row["values"]) == 4
        assert row["kendall_tau"] is None or -1.0 <= row["kendall_tau"] <= 1.0
    assert ra["measures"]["cf_loss"]["mjx_rollouts"] == 0
    assert ra["measures"]["pose_verified_rate"]["mjx_rollouts"] > 0
    assert (tmp_path / "rank_agreement.png").stat().st_size > 1000
    first = json.loads((out / "results.json").read_text())["controllers"]["a"]
    assert (without_timings(json.loads(dumps(res["controllers"]["a"]["scene"])))
            == without_timings(first["scene"]))  # as written: 7 significant digits
    draw2 = res["second_draw"]
    assert draw2["n_scenarios"] == 3
    for name in "abc":
        row = draw2["controllers"][name]
        assert set(row) == set(cfg.husky.scene_search.modes) | {"latent"}
        lat = row["latent"]
        assert 0.0 <= lat["verified_rate"] <= lat["verified_improvement_rate"] <= 1.0
        assert 0.0 <= lat["unrealisable_rate"] <= 1.0 and np.isfinite(lat["cf_loss"])
    with pytest.raises(ValueError, match="unknown controller variants"):
        robustness.get_config("tiny", variants=("a_10",))


def test_variant_demos_are_nested_subsets_of_the_base_controllers():
    from cgen_jax.pipelines import husky
    demo = np.repeat(np.arange(12), 5)  # 12 demos of 5 frames, 3 held out
    held = np.isin(demo, [2, 7, 11])
    prep = husky.Prepared(None, {"cones+barriers": {"demo": demo}},
                          {"cones+barriers": held}, 0.9, None, {}, None, None, None, None, {})
    cfg = husky.get_config("tiny")
    m25, m50, mall = (husky.variant_train_mask(cfg, prep, n, 0)
                      for n in ("a_25", "a_50", "a_plain"))
    assert not (m50 & held).any() and (mall == ~held).all()
    assert len(np.unique(demo[m25])) == 2 and len(np.unique(demo[m50])) == 4  # of 9
    assert (m25 <= m50).all() and (m50 <= mall).all()


def test_fresh_scenarios_put_the_robot_on_the_walkway_clear_of_obstacles():
    from cgen_jax.pipelines import husky, robustness
    from cgen_jax.scenes.husky import sim as hk
    scene = hk.HuskyScene(husky.get_config("tiny").scene)
    sc = robustness.fresh_scenarios(scene, jax.random.key(0), 3)
    assert sc["images"].shape == (9, 16, 16, 3) and list(sc["group"][::3]) == [
        "none", "cones", "barriers"]
    c = hk.corners(scene.cfg)
    assert (np.linalg.norm(sc["pose"][:, None, :2] - c[None], axis=-1).min(1) >= 2.49).all()
    for xy, m in ((sc["layout"].cone_xy, sc["layout"].cone_mask),
                  (sc["layout"].barrier_xy, sc["layout"].barrier_mask)):
        d = np.linalg.norm(xy - sc["pose"][:, None, :2], axis=-1)
        assert (d[m] >= 1.0).all()
    i = 7
    lay = jax.tree.map(lambda a: a[i], sc["layout"])
    np.testing.assert_allclose(sc["images"][i], scene.render_pose(lay, jnp.asarray(sc["pose"][i])),
                               atol=1e-6)
    with pytest.raises(ValueError, match="corner_clear_m"):
        robustness.fresh_scenarios(scene, jax.random.key(0), 1, corner_clear_m=50.0)


@pytest.mark.slow
def test_controller_report_takes_any_predictor(tmp_path):
    """Bring your own controller: two controllers as plain (params, images) -> waypoints
    functions, the whole report (measures, ground truth, rank agreement, figures, JSON)."""
    import json

    from cgen_jax import search
    from cgen_jax.control import predictors as pr
    from cgen_jax.pipelines import husky, husky_scene, robustness
    from cgen_jax.scenes.husky import sim as hk
    cfg = husky.get_config("tiny")
    scene = hk.HuskyScene(cfg.scene)
    mod = pr.module(cfg.controller)
    x0 = jnp.zeros((1, 16, 16, 3))
    params = {n: mod.init(jax.random.key(i), x0)["params"] for i, n in enumerate(("mine", "yours"))}
    ss = husky_scene.SceneSearchConfig(search=search.SearchConfig(steps=3, lr=0.1, p_unit=0.5),
                                       restarts=2, random_budgets=(), screened_budgets=(1.0,),
                                       modes=("pose",))
    res = robustness.controller_report(pr.apply_fn(cfg.controller), params, tmp_path,
                                       scene=scene, key=jax.random.key(0), truth_layouts=1,
                                       scenarios_per_regime=1, n_goals=2, speed_mps=0.8,
                                       scene_search=ss, log=lambda m: 0)
    assert set(res["controllers"]) == {"mine", "yours"} and res["n_scenarios"] == 3
    row = res["controllers"]["mine"]
    assert row["scene"]["pose"]["n"] == 6 and "noise_eta_star_mean" in row
    assert res["ground_truth"]["overall"]["mine"]["tours"] == 3
    assert res["rank_agreement"]["controllers"] == ["mine", "yours"]
    assert json.loads((tmp_path / "results.json").read_text())["n_goals"] == 2
    assert (tmp_path / "scene_mine_pose.png").is_file()
    with pytest.raises(ValueError, match="params is empty"):
        robustness.controller_report(pr.apply_fn(cfg.controller), {}, scene=scene,
                                     key=jax.random.key(0))


def _fake_run(seed, eta, l_g, cf, removed=(1.0, 1.0, 2.0), added=(0.5, 0.5, 0.5)):
    ctl = {n: {"noise_eta_star_mean": eta[i], "cf_loss": cf[i], "cf_loss_g": l_g[i],
               "cf_loss_p": 0.05, "cf_loss_c": 0.03, "modifications_mean": 1.0,
               "verified_improvement_rate": 0.0, "unrealisable_rate": 0.5,
               "modifications": {"added": added[i], "removed": removed[i], "moved": 0.0},
               "per_scenario": [{"group": "barriers", "cf_loss": cf[i]}]}
           for i, n in enumerate("abc")}
    return {"seed": seed, "controllers": ctl}


def test_findings_and_their_summary_over_seeds():
    from cgen_jax.pipelines import robustness
    paper = _fake_run(0, (0.10, 0.11, 0.12), (0.1, 0.2, 0.3), (1.0, 2.0, 3.0))
    f = robustness.findings(paper)
    assert f == {"noise_similar": True, "cf_loss_a_lt_b_lt_c": True, "l_g_a_lt_b_lt_c": True,
                 "b_worse_l_g_than_a": True, "b_similar_l_p_to_a": True,
                 "b_worse_on_barriers": True, "c_removes_obstacles": True,
                 "obstacle_rate_a_gt_b_gt_c": None}  # no scene rows in these runs
    other = _fake_run(1, (0.10, 0.20, None), (0.3, 0.2, 0.1), (3.0, 2.0, 1.0), removed=(2, 1, 0))
    g = robustness.findings(other)
    assert g["noise_similar"] is None and not g["cf_loss_a_lt_b_lt_c"]
    assert not g["l_g_a_lt_b_lt_c"] and not g["c_removes_obstacles"]
    s = robustness.summarise_seeds([paper, other])
    assert s["seeds"] == [0, 1]
    ns = s["findings"]["noise_similar"]
    assert {k: ns[k] for k in ("holds_in", "fails_in", "of", "per_seed")} == {
        "holds_in": 1, "fails_in": 0, "of": 2, "per_seed": [True, None]}
    assert ns["verdict"] == "not resolved" and ns["n"] == 1  # one seed with all three η*
    assert s["findings"]["cf_loss_a_lt_b_lt_c"]["holds_in"] == 1
    c_eta = s["controllers"]["c"]["noise_eta_star_mean"]
    assert c_eta["mean"] == pytest.approx(0.12) and c_eta["per_seed"] == [0.12, None]
    assert s["controllers"]["b"]["cf_loss"]["mean"] == pytest.approx(2.0)
    # over five seeds the verdict comes from the intervals, not from counting signs
    runs = [_fake_run(i, (0.10, 0.11, 0.12), (0.1, 0.2 + 0.01 * i, 0.3),
                      (1.0, 2.0 - 0.1 * i, 3.0)) for i in range(5)]
    five = robustness.summarise_seeds(runs)["findings"]
    assert five["cf_loss_a_lt_b_lt_c"]["verdict"] == "holds"
    assert five["cf_loss_a_lt_b_lt_c"]["differences"][0]["mean"] == pytest.approx(0.8)
    flipped = robustness.summarise_seeds(
        [_fake_run(i, (0.1, 0.11, 0.12), (0.3, 0.2, 0.1), (3.0, 2.0, 1.0 + 0.1 * i))
         for i in range(5)])["findings"]
    assert flipped["cf_loss_a_lt_b_lt_c"]["verdict"] == "reversed"
    assert flipped["noise_similar"]["verdict"] == "holds"
    split = robustness.summarise_seeds(
        [_fake_run(i, (0.1, 0.11, 0.12), (0.1, 0.2, 0.3), (1.0, 1.0 + 2 * (-1) ** i, 5.0))
         for i in range(5)])["findings"]
    assert split["cf_loss_a_lt_b_lt_c"]["verdict"] == "not resolved"


def test_seed_summary_of_scene_rates_and_finished_runs_are_read_back(tmp_path):
    import json

    from cgen_jax.pipelines import robustness
    runs = [_fake_run(i, (0.1, 0.11, 0.12), (0.1, 0.2, 0.3), (1.0, 2.0, 3.0)) for i in range(3)]
    for i, r in enumerate(runs):  # scene rows of two modes; the pooled rate 0.1 above
        for n, c in r["controllers"].items():
            c["scene"] = {m: {"verified_rate": 0.5 + 0.1 * i,
                              "pooled": {"verified_rate": 0.6 + 0.1 * i}}
                          for m in ("pose", "environment")}
    assert robustness.findings(runs[0])["obstacle_rate_a_gt_b_gt_c"] is False  # a = b = c
    runs[1]["controllers"]["a"]["scene"]["environment"]["pooled"]["verified_rate"] = 0.9
    assert robustness.findings(runs[1])["obstacle_rate_a_gt_b_gt_c"] is False  # b = c
    runs[1]["controllers"]["c"]["scene"]["environment"]["pooled"]["verified_rate"] = 0.1
    assert robustness.findings(runs[1])["obstacle_rate_a_gt_b_gt_c"] is True
    s = robustness.summarise_seeds(runs)["scene"]
    assert set(s) == {"pose", "environment"}
    assert s["environment"]["a"]["pooled_verified_rate"]["per_seed"][1] == 0.9
    v = s["pose"]["b"]["pooled_verified_rate"]
    assert v["mean"] == pytest.approx(0.7) and v["std"] == pytest.approx(0.1)
    assert v["per_seed"] == pytest.approx([0.6, 0.7, 0.8])
    assert v["ci"][0] == pytest.approx(0.7 - 4.303 * 0.1 / 3 ** 0.5, abs=1e-3)
    cfg = robustness.get_config("tiny")
    path = tmp_path / "seed_2" / "results.json"
    assert robustness.finished_run(path, cfg, seed=2) is None  # nothing there
    path.parent.mkdir()
    from cgen_jax.io import write_json
    write_json(path, {"seed": 2, "space": "scene", "device": "cpu",
                      "config": dataclasses.asdict(cfg)})
    assert robustness.finished_run(path, cfg, seed=2)["device"] == "cpu"
    assert robustness.finished_run(path, cfg, seed=3) is None
    assert robustness.finished_run(path, cfg, seed=2, augment="b") is None
    assert robustness.finished_run(path, robustness.get_config("quick"), seed=2) is None
    # the augmentation's settings matter only to a run that augments
    other = dataclasses.replace(cfg, augment=dataclasses.replace(cfg.augment, eval_layouts=9))
    assert robustness.finished_run(path, other, seed=2)["device"] == "cpu"
    write_json(path, {"seed": 2, "space": "scene", "device": "cpu", "augment": {
        "controller": "b"}, "config": dataclasses.asdict(cfg)})
    assert robustness.finished_run(path, cfg, seed=2, augment="b")["device"] == "cpu"
    assert robustness.finished_run(path, other, seed=2, augment="b") is None
    path.write_text("{not json")
    assert robustness.finished_run(path, cfg, seed=2) is None
    write_json(path, {"seed": 2, "space": "scene", "device": "gpu",
                      "config": dataclasses.asdict(cfg)})
    for s_ in (1, 2):  # seed 2 is read back, seed 1 would run: stop it at run()
        (tmp_path / f"seed_{s_}").mkdir(exist_ok=True)
    calls = []

    def fake_run(cfg_, out, *, seed, **kw):
        calls.append(seed)
        r = json.loads(path.read_text()) | {"seed": seed}
        return r
    import unittest.mock
    with unittest.mock.patch.object(robustness, "run", fake_run), \
            unittest.mock.patch.object(robustness, "summarise_seeds",
                                       lambda rs: {"seeds": [r["seed"] for r in rs]}), \
            unittest.mock.patch.object(robustness.plots, "seed_summary", lambda *a, **k: 0):
        got = robustness.run_seeds(cfg, tmp_path, [1, 2], log=lambda m: 0)
    assert calls == [1] and got["seeds"] == [1, 2]


def test_paired_difference():
    from cgen_jax.pipelines import robustness
    a = np.array([1.0, 2.0, 3.0, np.inf])
    d = robustness.paired_difference(a, np.array([0.5, 1.5, 2.5, 1.0]))
    assert d["n"] == 3 and d["mean"] == pytest.approx(0.5) and d["ci"] == pytest.approx([0.5, 0.5])
    assert robustness.paired_difference([np.inf], [1.0])["mean"] is None


def test_one_per_group_keeps_the_cheapest_row_of_each_group():
    from cgen_jax.pipelines import robustness

    mask = np.array([1, 1, 0, 1, 1, 0, 1], bool)
    group = np.array([0, 0, 0, 1, 1, 2, 3])
    cost = np.array([3, 1, 0, 2, 2, 0, 5])
    keep = robustness.one_per_group(mask, group, cost)
    # group 0: row 1 (cost 1; row 2 is cheaper but masked); group 1: the first of two equals;
    # group 2: none qualified; group 3: its only row.
    assert keep.tolist() == [False, True, False, True, False, False, True]
    assert not robustness.one_per_group(np.zeros(3, bool), np.arange(3), np.zeros(3)).any()


def test_augmentation_over_seeds_gives_a_verdict_from_the_per_seed_differences():
    from cgen_jax.pipelines import robustness

    rng = np.random.default_rng(0)

    def block(shift):
        prog = {m: rng.uniform(0, 0.9, 16) for m in ("b", "b+cf", "b+random")}
        prog["b+cf"] = np.minimum(prog["b+random"] + shift, 1.0)
        models = {m: {"tours": {"completion_rate": float(np.mean(p > 0.8)),
                                "mean_progress": float(np.mean(p)), "progress": p.tolist()}}
                  for m, p in prog.items()}
        pairs = {k: robustness.paired_difference(prog[k.split(" - ")[0]],
                                                 prog[k.split(" - ")[1]])
                 for k in ("b+cf - b", "b+cf - b+random")}
        return {"controller": "b", "selected": 30, "held_out_layouts": 16, "models": models,
                "paired_progress": pairs}

    s = robustness.augment_over_seeds([block(0.05), block(0.04), block(0.06)])
    d = s["paired_progress"]["b+cf - b+random"]
    assert d["verdict"] == "holds" and d["n"] == 3 and d["ci"][0] > 0
    assert d["per_seed"] == pytest.approx([0.05, 0.04, 0.06], abs=1e-3)
    assert d["pooled_over_layouts"]["n"] == 48
    assert set(s["models"]) == {"b", "b+cf", "b+random"}
    flat = robustness.augment_over_seeds([block(0.05), block(-0.05), block(0.0)])
    assert flat["paired_progress"]["b+cf - b+random"]["verdict"] == "not resolved"
