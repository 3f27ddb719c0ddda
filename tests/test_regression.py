"""The arm regression cGen: verification by execution, the modification counts, the hop rule's
left-to-right catch, the frozen surrogate, the denoising pass and the experiment end to end."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cgen_jax import cgen, losses, nets, train
from cgen_jax.control import predictors as pr
from cgen_jax.pipelines import regression
from cgen_jax.scenes import datasets as ds
from cgen_jax.scenes.arm import verify
from cgen_jax.scenes.arm import sim as am
from tests.test_experiments import _check_provenance, _load_script

SCENE = am.ArmScene()


def _layout(cubes, start=(-0.35, 0.0), target=(0.35, 0.0), k=5):
    cubes = np.asarray(cubes, np.float32).reshape(-1, 2)
    xy = np.zeros((k, 2), np.float32)
    xy[: len(cubes)] = cubes
    return am.Layout(start_xy=np.asarray(start, np.float32),
                     target_xy=np.asarray(target, np.float32), cube_xy=xy,
                     cube_yaw=np.zeros(k, np.float32), cube_color=np.arange(k) % 5,
                     cube_mask=np.arange(k) < len(cubes))


def _render(layout):
    return np.asarray(ds.to_uint8(SCENE.render(jax.tree.map(jnp.asarray, layout))))


@pytest.mark.slow
def test_parse_rebuild_execute_recovers_unmodified_scenes():
    """An unmodified scene, parsed from its image, rebuilt and driven in MJX, gives the scene's
    own simulated outcome on >= 99 % of scenes; nothing counts as added, moved or removed."""
    arrays, _ = ds.arm_scenes(SCENE, jax.random.key(3), 256, batch_size=256, progress=False)
    vscene = am.ArmScene(am.ArmConfig(max_cubes=8))
    v = verify.verify_arm(vscene, jax.random.key(1), arrays["images"], arrays["images"])
    assert v["realisable"].all()
    assert np.mean(v["mjx_success"] == arrays["sim_reached_target"]) >= 0.99
    assert 0.3 < arrays["sim_reached_target"].mean() < 0.7  # both outcomes are exercised
    assert v["added"].sum() == v["removed"].sum() == 0
    assert v["moved"].mean() < 0.02
    assert not v["failed_at_added"].any()


def test_an_added_cube_off_the_line_breaks_a_working_chain():
    """The hop rule visits objects left to right whatever their distance across the table: a
    cube added between two hops of a working chain but far off it stops the chain there, and
    the verification counts it as a failure at an added object."""
    works = _layout([(-0.12, 0.0), (0.12, 0.0)])
    broken = _layout([(-0.12, 0.0), (0.0, 0.38), (0.12, 0.0)])
    assert bool(am.hop_chain(works, 0.3)["reached_target"])
    chain = am.hop_chain(broken, 0.3)
    assert not bool(chain["reached_target"]) and int(chain["n_hops"]) == 1
    vscene = am.ArmScene(am.ArmConfig(max_cubes=8))
    images = np.stack([_render(works), _render(broken)])
    v = verify.verify_arm(vscene, jax.random.key(0), images[[0, 0]], images)
    assert v["mjx_success"].tolist() == [True, False]
    assert v["added"].tolist() == [0, 1]
    assert v["failed_at_added"].tolist() == [False, True]


def test_modifications_count_added_moved_removed():
    cfg = SCENE.cfg
    before = verify.parse_arm(_render(_layout([(-0.2, 0.1), (0.0, -0.1), (0.15, 0.1)])), cfg, 8)
    after = verify.parse_arm(_render(_layout([(-0.2, 0.1), (0.03, -0.1), (0.25, -0.25),
                                              (-0.05, 0.3)])), cfg, 8)
    assert len(before.cubes) == 3 and len(after.cubes) == 4
    mods = verify.modifications(before, after, match_m=0.045, move_m=0.02)
    # (0, -0.1) -> (0.03, -0.1) moved; (0.15, 0.1) removed; two added.
    assert (mods["added"], mods["moved"], mods["removed"]) == (2, 1, 1)
    assert mods["added_mask"].sum() == 2


def test_matching_keeps_a_match_that_a_far_pair_would_take():
    pairs, removed, added = verify.match_objects(np.array([[0.0, 0.0], [0.1, 0.0]]),
                                                 np.array([[0.04, 0.0], [-0.5, 0.0]]), 0.045)
    assert pairs == [(0, 0)] and removed.tolist() == [False, True]
    assert added.tolist() == [False, True]


@pytest.mark.slow
def test_arm_cube_game_runs_end_to_end(tmp_path):
    """The default's game (rendered cubes, shifted views, no denoising) on the tiny size."""
    cfg = regression.get_config("tiny", **regression.IMPROVED)
    res = regression.run(cfg, tmp_path / "cubes", progress=False, log=lambda *_: None)
    assert res["config"]["generator"] == "cubes" and "autoencoder_baseline" not in res
    assert res["before_denoising"]["mjx_success_rate"] == res["mjx_success_rate"]
    assert np.isfinite(res["loss_parts"]["l_p"]) and res["timings_s"]["total_s"] > 0


def test_unrealisable_scenes_are_counted_not_dropped():
    cfg = SCENE.cfg
    img = _render(_layout([(-0.2, 0.1), (0.0, -0.1)]))
    red = (img[..., 0] > 150) & (img[..., 1] < 90) & (img[..., 2] < 90)
    no_target = np.where(red[..., None], np.round(255 * np.asarray(am.TABLE)), img).astype(
        np.uint8)  # the red target painted over with the table
    p = verify.parse_arm(no_target, cfg, 8)
    assert not p.realisable and "target" in p.reason
    assert "more than" in verify.parse_arm(img, cfg, 1).reason
    with pytest.raises(ValueError, match="cannot rebuild"):
        verify.layout_from_parse(p, 8)
    v = verify.verify_arm(am.ArmScene(am.ArmConfig(max_cubes=8)), jax.random.key(0),
                          np.stack([img, img]), np.stack([img, no_target]))
    assert v["realisable"].tolist() == [True, False] and not v["mjx_success"][1]
    assert v["reasons"][1]


def test_a_faint_blob_is_not_a_cube():
    """The classical controller accepts any coloured blob of 3 pixels; the scene a
    counterfactual depicts holds only blobs of at least half a rendered cube's area."""
    cfg = SCENE.cfg
    img = _render(_layout([(-0.2, 0.1)])).astype(np.float32) / 255.0
    blob = img.copy()
    green = np.asarray(am.PALETTE[1], np.float32)
    blob[30:33, 40:43] = 0.3 * blob[30:33, 40:43] + 0.7 * green  # a faint 3x3 smudge
    from cgen_jax.scenes.arm import controller as classical
    assert len(classical.detect_objects(blob)["cubes"]) == 2
    p = verify.parse_arm(blob, cfg, 8)
    assert len(p.cubes) == 1 and p.faint == 1
    solid = img.copy()
    solid[29:33, 39:43] = green  # a cube-sized square
    assert len(verify.parse_arm(solid, cfg, 8).cubes) == 2


def test_edit_metrics_flag_one_pattern_for_every_scene(key):
    arrays, _ = ds.arm_scenes(SCENE, key, 32, batch_size=32, simulate=False, progress=False)
    x = arrays["images"].astype(np.float32) / 255.0
    same = x.copy()
    same[:, 30:34, 30:34] = np.asarray(am.PALETTE[2])  # one square pasted at one place
    res = regression._edit_metrics(x, same)
    assert res["collapsed"] and res["residual_universality_core"] > 0.8
    own = x.copy()
    for i in range(len(x)):  # a square at a place of each scene's own
        r, c = 8 + (7 * i) % 48, 8 + (13 * i) % 48
        own[i, r:r + 4, c:c + 4] = np.asarray(am.PALETTE[2])
    res = regression._edit_metrics(x, own)
    assert not res["collapsed"] and res["identity_retrieval_pixel"] == 1.0
    assert res["residual_universality_core"] < 0.5


def test_cube_generator_starts_as_identity_and_draws_whole_cubes(key):
    arch = nets.rgb64_arch(4, 8)
    G = am.CubeInsertionGenerator(arch, SCENE.cfg, n_slots=2)
    arrays, _ = ds.arm_scenes(SCENE, key, 4, batch_size=4, simulate=False, progress=False)
    x = arrays["images"].astype(np.float32) / 255.0
    params = G.init(jax.random.key(1), x)["params"]
    np.testing.assert_array_equal(np.asarray(G.apply({"params": params}, x)), x)
    # Both slots present: each adds one opaque cube of its palette colour, found as a cube.
    p_on = jax.tree.map(lambda a: a, params)
    bias = p_on["Dense_1"]["bias"].reshape(2, 4).at[:, 2].set(3.0)
    p_on["Dense_1"] = {**p_on["Dense_1"], "bias": bias.reshape(-1)}
    x_cf = np.asarray(G.apply({"params": p_on}, x))
    for i in range(len(x)):
        before = verify.parse_arm(x[i], SCENE.cfg, 8)
        after = verify.parse_arm(x_cf[i], SCENE.cfg, 8)
        mods = verify.modifications(before, after, match_m=0.045, move_m=0.02)
        assert mods["added"] + mods["removed"] >= 1 and after.faint == 0
    # Absent slots still get gradients (straight-through), and so do positions.
    def loss(p):
        return jnp.mean((G.apply({"params": p}, x) - 0.3) ** 2)

    g = jax.grad(loss)(params)["Dense_1"]["bias"].reshape(2, 4)
    assert np.all(np.abs(np.asarray(g[:, 2])) > 0)
    g_on = jax.grad(loss)(p_on)["Dense_1"]["bias"].reshape(2, 4)
    assert np.all(np.abs(np.asarray(g_on[:, :2])) > 0)


def test_cube_alternatives_flip_one_slot_each_and_match_the_drawn_output(key):
    """``alternatives``: x_drawn is G(x) (slot 0 on, slot 1 off), x_flipped[:, i] the image
    that ``draw`` gives with slot i's presence flipped; no gradient reaches the logits
    through them, positions still get one."""
    G = am.CubeInsertionGenerator(nets.rgb64_arch(4, 8), SCENE.cfg, n_slots=2)
    arrays, _ = ds.arm_scenes(SCENE, key, 3, batch_size=3, simulate=False, progress=False)
    x = arrays["images"].astype(np.float32) / 255.0
    params = G.init(jax.random.key(1), x)["params"]
    bias = params["Dense_1"]["bias"].reshape(2, 4).at[:, 2].set(jnp.array([3.0, -3.0]))
    params["Dense_1"] = {**params["Dense_1"], "bias": bias.reshape(-1)}
    drawn, flipped, logits = G.apply({"params": params}, x, method="alternatives")
    assert flipped.shape == (3, 2, 64, 64, 3) and logits.shape == (3, 2)
    np.testing.assert_allclose(np.asarray(drawn), np.asarray(G.apply({"params": params}, x)),
                               atol=1e-6)
    for i, flip in enumerate(([-3.0, -3.0], [3.0, 3.0])):
        b = bias.at[:, 2].set(jnp.array(flip))
        p_i = {**params, "Dense_1": {**params["Dense_1"], "bias": b.reshape(-1)}}
        np.testing.assert_allclose(np.asarray(flipped[:, i]),
                                   np.asarray(G.apply({"params": p_i}, x)), atol=1e-6)
    assert np.abs(np.asarray(flipped[:, 1]) - np.asarray(drawn)).max() > 0.5  # a cube drawn

    def loss(p):
        d, f, _ = G.apply({"params": p}, x, method="alternatives")
        return jnp.mean((d - 0.3) ** 2) + jnp.mean((f - 0.3) ** 2)

    g = np.asarray(jax.grad(loss)(params)["Dense_1"]["bias"].reshape(2, 4))
    assert np.all(g[:, 2] == 0) and np.all(np.abs(g[:, :2]) > 0)


def test_local_expectation_gives_each_choice_its_exact_loss_difference():
    """With ``alternatives``, a logit's gradient is σ'(l)·(ℓ(on) - ℓ(off)) / S averaged over
    the batch (one step of SGD at rate 1 reads it off), whichever way each choice is drawn:
    here two different examples whose logits differ, so a batch mixed up (tiled for repeated,
    a wrong reshape) fails; the logged parts are those of the drawn outputs."""
    import optax
    from flax.training.train_state import TrainState

    s_, h = 3, 4
    target = jnp.zeros((h, h, 1)).at[0, 0, 0].set(1.0)
    lights = jnp.zeros((s_, h, h, 1)).at[jnp.arange(s_), jnp.arange(s_), jnp.arange(s_),
                                          0].set(1.0)

    def logits_of(params, xi):  # the last pixel of an example shifts its logits
        return params["logit"] + params["shift"] * xi[h - 1, h - 1, 0]

    def draw(params, xi, presence):  # slot i lights pixel (i, i) by its presence
        return jnp.clip(xi + jnp.einsum("s,shwc->hwc", presence, lights) * params["v"], 0, 1)

    def g_apply(params, x):
        return jax.vmap(lambda xi: draw(params, xi, (logits_of(params, xi) > 0).astype(
            x.dtype)))(x)

    def alternatives(params, x):
        def one(xi):
            on = (logits_of(params, xi) > 0).astype(x.dtype)
            flips = jnp.where(jnp.eye(s_, dtype=bool), 1.0 - on, on)
            return jax.vmap(lambda p: draw(params, xi, p))(flips)
        return g_apply(params, x), jax.vmap(one)(x), jax.vmap(lambda xi: logits_of(params,
                                                                                  xi))(x)

    c_apply = lambda c, x: jnp.zeros((len(x), 1))  # noqa: E731  (a constant critic)
    p_apply = lambda p, x: jnp.sum(x * target, axis=(1, 2, 3))[:, None]  # noqa: E731
    x = jnp.zeros((2, h, h, 1)).at[1, h - 1, h - 1, 0].set(1.0)
    batch = {"x": x, "t_r": jnp.array([[1.0], [0.0]])}  # example 0 wants pixel (0, 0) lit
    params = {"logit": jnp.array([-0.5, 0.7, -0.2]), "shift": jnp.array([1.0, -1.5, 0.5]),
              "v": jnp.array(0.9)}
    w = losses.regression_weights(0.8, 0.1, 0.1)
    steps = cgen.make_cgen_steps(g_apply, c_apply, p_apply, alternatives=alternatives)
    state = TrainState.create(apply_fn=None, params=params, tx=optax.sgd(1.0))
    new, parts = steps.generator(state, batch, c_params=None, p_params=None, weights=w)

    def ell(b, presence):  # example b's loss with these presences, as the engine prices it
        xc = draw(params, x[b], presence)[None]
        l_g = losses.d_g(x[b], xc[0], "mse")
        l_c = losses.d_c(c_apply(None, xc)[0], 1.0, "mse")
        l_p = losses.d_p(p_apply(None, xc)[0], batch["t_r"][b])
        return w.w_g * l_g + w.w_c * l_c + w.w_p * l_p

    want, drawn = jnp.zeros(s_), []
    for b in range(2):
        lg = logits_of(params, x[b])
        on = (lg > 0).astype(jnp.float32)
        sig = jax.nn.sigmoid(lg)
        want += jnp.array([sig[i] * (1 - sig[i]) * (ell(b, on.at[i].set(1.0))
                                                  - ell(b, on.at[i].set(0.0)))
                           for i in range(s_)]) / (2 * s_)
        drawn.append(ell(b, on))
    np.testing.assert_allclose(np.asarray(params["logit"] - new.params["logit"]),
                               np.asarray(want), rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(float(parts["l_cgen"]), float(np.mean(drawn)), rtol=1e-5)
    with pytest.raises(ValueError, match="identity and prior"):
        cgen.make_cgen_steps(g_apply, c_apply, p_apply, alternatives=alternatives,
                             identity_weight=0.1)


def test_the_gpu_presets_presences_learn_by_their_local_expectation(key):
    """``regression.cgen_steps``: with presence_grad="local_expectation" the game's generator
    step descends the slots' local expectation (``alternatives``), which moves an absent
    slot's presence logit by another amount than the straight-through slope does."""
    import optax
    from flax.training.train_state import TrainState
    cfg = regression.get_config("tiny", **regression.IMPROVED)
    G = am.CubeInsertionGenerator(cfg.arch, SCENE.cfg, n_slots=2)
    C = nets.Classifier(cfg.arch, num_outputs=1)
    arrays, _ = ds.arm_scenes(SCENE, key, 2, batch_size=2, simulate=False, progress=False)
    x = arrays["images"].astype(np.float32) / 255.0
    g_params = G.init(jax.random.key(1), x)["params"]
    c_params = C.init(jax.random.key(2), x)["params"]
    p_apply = lambda p, xs: jnp.mean(xs[..., 1:2], axis=(1, 2))  # noqa: E731  (a toy P)
    batch = {"x": x, "t_r": jnp.ones((2, 1))}
    moved = {}
    for grad in ("straight_through", "local_expectation"):
        steps = regression.cgen_steps(dataclasses.replace(cfg, presence_grad=grad), G, C,
                                      p_apply)
        state = TrainState.create(apply_fn=None, params=g_params, tx=optax.sgd(1.0))
        new, parts = steps.generator(state, batch, c_params=c_params, p_params=None,
                                     weights=losses.regression_weights())
        assert np.isfinite(float(parts["l_cgen"]))
        moved[grad] = np.asarray(new.params["Dense_1"]["bias"] - g_params["Dense_1"]["bias"]
                                 ).reshape(2, 4)[:, 2]
    assert np.all(moved["local_expectation"] != 0)
    assert not np.allclose(moved["local_expectation"], moved["straight_through"])


def test_surrogate_is_frozen_structurally(key):
    """The regression game trains G only: P's params are an argument of the step, never in the
    optimiser state, and come out of the alternation bit for bit as they went in."""
    arch = nets.rgb64_arch(4, 8)
    x = np.asarray(jax.random.uniform(key, (32, 64, 64, 3)))
    G, C = nets.Autoencoder(arch), nets.Classifier(arch, num_outputs=1)
    pcfg = regression.PRESETS["tiny"].surrogate
    p_params = pr.module(pcfg).init(jax.random.key(2), x[:1])["params"]
    before = jax.tree.map(np.array, p_params)
    steps = cgen.make_cgen_steps(nets.apply_fn(G), nets.apply_fn(C), pr.apply_fn(pcfg))
    g_state = train.create_state(G, jax.random.key(3), x[:1], 1e-3)
    c_state = train.create_state(C, jax.random.key(4), x[:1], 1e-3)
    g_new, _, hist = cgen.train_cgen(steps, g_state, c_state, x, x, jax.random.key(5), rounds=2,
                                     weights=losses.regression_weights(), batch_size=16,
                                     p_params=p_params, t_r=np.zeros((32, 1)), progress=False)
    jax.tree.map(np.testing.assert_array_equal, before, jax.tree.map(np.array, p_params))
    adam_state = g_new.opt_state[0]  # optax.adam: (ScaleByAdamState, EmptyState)
    assert jax.tree.structure(adam_state.mu) == jax.tree.structure(g_new.params)
    assert all(np.isfinite(h["l_p"]) and h["l_p"] > 0 for h in hist)


def test_denoising_pass_removes_pixel_noise(key):
    """The pre-trained autoencoder, the paper's denoiser, maps a noisy scene closer to the
    clean one than the noisy input is."""
    arrays, _ = ds.arm_scenes(SCENE, key, 512, batch_size=256, simulate=False, progress=False)
    x = np.asarray(arrays["images"], np.float32) / 255.0
    cfg = regression.get_config("tiny", arch=nets.rgb64_arch(8, 64), ae_epochs=6)
    G, method = regression._generator(cfg)
    params, _ = regression._pretrain_generator(cfg, G, method, jax.random.key(1), x[:448], False)
    clean = x[448:]
    noisy = np.clip(clean + 0.15 * np.asarray(jax.random.normal(key, clean.shape)), 0, 1)
    denoised = train.make_predict(G, method=method)(params, noisy)
    assert np.mean((denoised - clean) ** 2) < 0.5 * np.mean((noisy - clean) ** 2)


def test_config_rejects_bad_settings():
    with pytest.raises(ValueError, match="gamma"):
        regression.get_config("tiny", gamma=1.5)
    with pytest.raises(ValueError, match="generator"):
        regression.get_config("tiny", generator="gan")
    with pytest.raises(ValueError, match="presence_grad must be one of"):
        regression.get_config("tiny", **regression.IMPROVED, presence_grad="reinforce")
    with pytest.raises(ValueError, match="is for generator 'cubes'"):
        regression.get_config("tiny", presence_grad="local_expectation")
    with pytest.raises(ValueError, match="unknown preset"):
        regression.get_config("huge")


@pytest.mark.slow
def test_arm_tiny_end_to_end_and_reuse(tmp_path):
    """experiments/arm.py on its tiny preset writes every field, the figure and the arrays; a
    second run into the same folder reuses the surrogate and the pre-trained generator."""
    out = tmp_path / "arm"
    script = _load_script("arm")
    assert script.main(["--preset", "tiny", "--out", str(out), "--no-progress"]) == 0
    res = json.loads((out / "results.json").read_text())
    _check_provenance(res)
    for k in ("n_failing", "classical_success_rate", "mjx_success_rate", "surrogate_success_rate",
              "realisable_rate", "proximity_l1", "ms_per_counterfactual"):
        assert np.isfinite(res[k]), k
    for f in ("added", "moved", "removed"):
        assert sum(res[f"objects_{f}"]["histogram"].values()) == res["n_failing"]
    assert set(res["loss_parts"]) == {"l_g", "l_c", "l_p", "l_cgen"}
    assert {"l_g", "l_c", "l_p", "c_acc", "c_real", "c_fake"} <= set(res["cgen_history"][0])
    # An unmodified failing scene is no success: the verification sees the failure.
    assert res["identity_baseline"]["mjx_success_rate"] == 0.0
    assert res["identity_baseline"]["objects_added"]["mean"] == 0.0
    arr = np.load(out / "counterfactuals.npz")
    assert arr["counterfactuals"].shape == arr["originals"].shape == (res["n_failing"], 64, 64, 3)
    assert arr["mjx_success"].mean() == pytest.approx(res["mjx_success_rate"])
    assert (out / "counterfactuals.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # The denoising pass: the reported counterfactual is D(G(x)), D the pre-trained G.
    cfg = regression.PRESETS["tiny"]
    G, method = regression._generator(cfg)
    from cgen_jax import checkpoint
    d_params = checkpoint.restore(out / "checkpoints" / "generator_pretrained")
    again = train.make_predict(G, method=method)(d_params, arr["before_denoising"])
    np.testing.assert_allclose(again, arr["counterfactuals"], atol=1e-5)
    assert script.main(["--preset", "tiny", "--out", str(out), "--no-progress"]) == 0
    res2 = json.loads((out / "results.json").read_text())
    assert res2["surrogate"]["reused_checkpoint"] and res2["generator_pretrain"][
        "reused_checkpoint"]
    assert res2["mjx_success_rate"] == res["mjx_success_rate"]
    # Same seed, same numbers: a run from nothing into another folder agrees with the first.
    from cgen_jax.pipelines.common import without_timings
    assert script.main(["--preset", "tiny", "--out", str(tmp_path / "again"),
                        "--no-progress"]) == 0
    assert without_timings(res) == without_timings(
        json.loads((tmp_path / "again" / "results.json").read_text()))
    # --seeds reads finished seeds back (no training: no checkpoints appear) and summarises them.
    seeds = tmp_path / "seeds"
    for s_, mjx in ((3, 0.25), (4, 0.75)):
        (seeds / f"seed_{s_}").mkdir(parents=True)
        (seeds / f"seed_{s_}" / "results.json").write_text(
            json.dumps({**res, "seed": s_, "mjx_success_rate": mjx}))
    assert script.main(["--preset", "tiny", "--seeds", "3", "4", "--out", str(seeds),
                        "--no-progress"]) == 0
    assert not list(seeds.rglob("checkpoints"))
    summ = json.loads((seeds / "seeds.json").read_text())
    assert summ["seeds"] == [3, 4] and summ["mjx_success_rate"]["per_seed"] == [0.25, 0.75]
    assert summ["mjx_success_rate"]["mean"] == 0.5
    lo, hi = summ["mjx_success_rate"]["ci"]
    assert lo == 0.0 and hi == 1.0  # the t-interval of two seeds, clipped to a rate's [0, 1]
    assert summ["identity_mjx_success_rate"]["mean"] == 0.0
    assert (seeds / "seeds.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_arm_seeds_must_be_distinct(tmp_path):
    with pytest.raises(ValueError, match="distinct"):
        regression.run_seeds(regression.PRESETS["tiny"], tmp_path, [0, 0], progress=False)
