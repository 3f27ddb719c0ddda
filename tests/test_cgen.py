"""The cGen engine: steps from plain apply functions, both objectives, the alternation."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from cgen_jax import cgen, losses, nets, train
from cgen_jax.pipelines import classification

ARCH = nets.mnist_arch(4, 8)


# Plain JAX "networks" (no Flax): the engine takes any (params, x) -> y function.
def g_plain(p, x):
    return jax.nn.sigmoid(p["a"] * (x - 0.5) * 4.0 + p["b"])


def c_plain(p, x):
    return (jnp.mean(x, axis=(1, 2, 3)) * p["w"] + p["c"])[:, None]


def p_plain(p, x):  # a frozen "predictor": the image's mean brightness, twice
    return jnp.stack([jnp.mean(x, axis=(1, 2, 3))] * 2, -1) * p["s"]


@pytest.fixture
def batch(key):
    x = np.asarray(jax.random.uniform(key, (8, 6, 6, 1)), np.float32)
    return {"x": x, "t_r": np.full((8, 2), 0.9, np.float32)}


G_P = {"a": jnp.float32(1.0), "b": jnp.float32(0.0)}
C_P = {"w": jnp.float32(3.0), "c": jnp.float32(-1.0)}
P_P = {"s": jnp.float32(1.0)}


def _reference_parts(g_p, batch, with_p):
    x = batch["x"]
    x_cf = g_plain(g_p, x)
    l_g = jnp.mean((x - x_cf) ** 2)
    l_c = jnp.mean((jax.nn.sigmoid(c_plain(C_P, x_cf)) - 1.0) ** 2)
    l_p = jnp.mean((p_plain(P_P, x_cf) - batch["t_r"]) ** 2) if with_p else 0.0
    return l_g, l_c, l_p


def _sgd_state(params, lr=0.5):
    return train.new_state(None, params, tx=optax.sgd(lr))


@pytest.mark.parametrize("regression", [False, True])
def test_generator_step_matches_a_reference_update(batch, regression):
    """The step's parts and its SGD update equal those computed by hand from the formulas; only
    G moves (C and P are plain arguments, outside the optimiser)."""
    if regression:
        steps = cgen.make_cgen_steps(g_plain, c_plain, p_plain)
        weights = losses.regression_weights(0.8, 0.1, 0.1)
        kw = {"p_params": P_P}
    else:
        steps = cgen.make_cgen_steps(g_plain, c_plain)
        weights = losses.classification_weights(0.8)
        kw = {}
    state = _sgd_state(G_P)
    new, parts = steps.generator(state, batch, c_params=C_P, weights=weights, **kw)

    def ref_total(g_p):
        l_g, l_c, l_p = _reference_parts(g_p, batch, regression)
        return weights.w_g * l_g + weights.w_c * l_c + weights.w_p * l_p

    l_g, l_c, l_p = _reference_parts(G_P, batch, regression)
    np.testing.assert_allclose([parts["l_g"], parts["l_c"], parts["l_p"], parts["l_cgen"]],
                               [l_g, l_c, l_p, ref_total(G_P)], rtol=1e-5)
    grads = jax.grad(ref_total)(G_P)
    for k in G_P:
        np.testing.assert_allclose(new.params[k], G_P[k] - 0.5 * grads[k], rtol=1e-5)
    assert (parts["l_p"] > 0) == regression


def test_weights_change_without_recompiling(batch):
    steps = cgen.make_cgen_steps(g_plain, c_plain)
    state = _sgd_state(G_P)
    for alpha in (0.8, 0.3, 1.0, 0):
        state, _ = steps.generator(state, batch, c_params=C_P,
                                   weights=losses.classification_weights(alpha))
    assert steps.generator._cache_size() == 1


def test_discriminator_step_scores_and_update(batch, key):
    steps = cgen.make_cgen_steps(g_plain, c_plain)
    x_real = np.ones((5, 6, 6, 1), np.float32)  # any 8 draws of it are all-ones images
    state = _sgd_state(C_P, lr=0.1)
    new, m = steps.discriminator(state, {"x": batch["x"]}, key, g_params=G_P, x_real=x_real)
    x_fake = g_plain(G_P, batch["x"])
    logit_real = c_plain(C_P, x_real[:1])[0, 0]
    logit_fake = c_plain(C_P, x_fake)[:, 0]
    np.testing.assert_allclose(m["c_real"], jax.nn.sigmoid(logit_real), rtol=1e-5)
    np.testing.assert_allclose(m["c_fake"], jnp.mean(jax.nn.sigmoid(logit_fake)), rtol=1e-5)
    acc = (1 + jnp.sum(logit_fake <= 0) / 8) / 2 if logit_real > 0 else jnp.sum(
        logit_fake <= 0) / 16
    np.testing.assert_allclose(m["c_acc"], acc, rtol=1e-6)

    def ref_loss(c_p):
        lr_, lf = c_plain(c_p, x_real[:1])[0, 0], c_plain(c_p, x_fake)[:, 0]
        return (8 * optax.sigmoid_binary_cross_entropy(lr_, 1.0)
                + jnp.sum(optax.sigmoid_binary_cross_entropy(lf, 0.0))) / 16

    np.testing.assert_allclose(m["c_loss"], ref_loss(C_P), rtol=1e-5)
    g = jax.grad(ref_loss)(C_P)
    np.testing.assert_allclose(new.params["w"], C_P["w"] - 0.1 * g["w"], rtol=1e-5)


def test_flax_modules_plug_in_and_freeze_structurally(key):
    G, C = nets.Autoencoder(ARCH), nets.Classifier(ARCH)
    x = np.asarray(jax.random.uniform(key, (16,) + ARCH.image_shape))
    g_state = train.create_state(G, key, x[:1], 1e-3)
    c_state = train.create_state(C, key, x[:1], 1e-3)
    steps = cgen.make_cgen_steps(nets.apply_fn(G), nets.apply_fn(C))
    # The generator's optimiser holds moments of G's params only, none of C's.
    assert jax.tree.structure(g_state.opt_state[0].mu) == jax.tree.structure(g_state.params)
    _, parts = steps.generator(g_state, {"x": x}, c_params=c_state.params,
                               weights=losses.classification_weights(0.8))
    assert set(parts) == {"l_g", "l_c", "l_p", "l_cgen"} and float(parts["l_p"]) == 0.0
    with pytest.raises(ValueError, match="kind_g"):
        cgen.make_cgen_steps(nets.apply_fn(G), nets.apply_fn(C), kind_g="l1")


@pytest.fixture
def toy_classes(key):
    k1, k2 = jax.random.split(key)
    a = np.zeros((64,) + ARCH.image_shape, np.float32)
    a[:, 8:20, 8:20] = 1.0
    a = np.clip(a + 0.05 * np.asarray(jax.random.uniform(k1, a.shape)), 0, 1)
    b = np.asarray(jax.random.uniform(k2, a.shape), np.float32)
    return a, b


def test_alternation_raises_classifier_score(key, toy_classes):
    """With α=0.8 the generator moves its outputs towards what C calls the target class.

    BCE for d_c here: C starts certain (sigmoid ≈ 0) and MSE's gradient vanishes there."""
    a, b = toy_classes
    G, C = nets.Autoencoder(ARCH), nets.Classifier(ARCH)
    y = np.concatenate([np.zeros(64, np.int32), np.ones(64, np.int32)])
    c_state = train.create_state(C, key, a[:1], 1e-3)
    c_state, _ = train.train_classifier(c_state, np.concatenate([a, b]), y, key, epochs=3,
                                        batch_size=16, num_classes=2, progress=False)
    g_state = train.create_autoencoder_state(G, key, a, 3e-3)
    g_state, _ = train.train_autoencoder(g_state, a, key, epochs=8, batch_size=16,
                                         progress=False)
    steps = cgen.make_cgen_steps(nets.apply_fn(G), nets.apply_fn(C), kind_c="bce")
    g_new, _, hist = cgen.train_cgen(steps, g_state, c_state, a, b, key, rounds=3,
                                     weights=losses.classification_weights(0.8), batch_size=16,
                                     progress=False)
    assert len(hist) == 3
    assert {"l_g", "l_c", "l_p", "l_cgen", "c_loss", "c_acc", "c_real", "c_fake"} <= set(hist[0])
    score = lambda g: float(jnp.mean(jax.nn.sigmoid(  # noqa: E731
        C.apply({"params": c_state.params}, G.apply({"params": g}, a)))))
    assert score(g_state.params) < 0.5  # G starts as an autoencoder of the original class
    assert score(g_new.params) > score(g_state.params) + 0.2


def test_regression_alternation_moves_the_prediction_to_the_goal(key, batch):
    steps = cgen.make_cgen_steps(g_plain, c_plain, p_plain, kind_c="bce")
    x = np.asarray(jax.random.uniform(key, (64, 6, 6, 1)) * 0.4, np.float32)  # dark images
    t_r = np.full((64, 2), 0.9, np.float32)  # the goal: bright
    g_state = train.new_state(None, G_P, 0.05)
    c_state = train.new_state(None, C_P, 1e-3)
    g_new, _, hist = cgen.train_cgen(steps, g_state, c_state, x, np.ones((4, 6, 6, 1)), key,
                                     rounds=4, weights=losses.regression_weights(0.1, 0.1, 0.8),
                                     batch_size=16, p_params=P_P, t_r=t_r, progress=False)
    assert hist[-1]["l_p"] < 0.5 * hist[0]["l_p"]
    err = lambda g: float(jnp.mean((p_plain(P_P, g_plain(g, x)) - t_r) ** 2))  # noqa: E731
    assert err(g_new.params) < 0.5 * err(G_P)


def test_train_cgen_rejects_bad_arguments(key, batch):
    steps = cgen.make_cgen_steps(g_plain, c_plain, p_plain)
    g, c = _sgd_state(G_P), _sgd_state(C_P)
    with pytest.raises(ValueError, match="alpha must be a number in"):
        cgen.train_cgen(steps, g, c, batch["x"], batch["x"], key, rounds=1,
                        weights=losses.classification_weights(1.2), batch_size=4)
    with pytest.raises(ValueError, match="w_c must be a number in"):
        cgen.train_cgen(steps, g, c, batch["x"], batch["x"], key, rounds=1,
                        weights=losses.Weights(0.5, -0.1, 0.0), batch_size=4)
    with pytest.raises(ValueError, match="both p_params and t_r"):
        cgen.train_cgen(steps, g, c, batch["x"], batch["x"], key, rounds=1,
                        weights=losses.regression_weights(), batch_size=4, p_params=P_P)
    w = losses.classification_weights(0.8)
    bad_inputs = [
        (batch["x"] * np.nan, "x_orig contain NaN"),
        (batch["x"] * 3.0, r"x_orig must lie in \[0, 1\]"),
        (batch["x"][0], r"x_orig must be \[B, H, W, C\]"),
        (batch["x"].astype(np.int32), "x_orig must be float in"),
    ]
    for x, match in bad_inputs:
        with pytest.raises(ValueError, match=match):
            cgen.train_cgen(steps, g, c, x, batch["x"], key, rounds=1, weights=w, batch_size=4)
    with pytest.raises(ValueError, match="images of one size"):
        cgen.train_cgen(steps, g, c, batch["x"], batch["x"][:, :4], key, rounds=1, weights=w,
                        batch_size=4)
    with pytest.raises(ValueError, match="t_r must be finite goals"):
        cgen.train_cgen(steps, g, c, batch["x"], batch["x"], key, rounds=1,
                        weights=losses.regression_weights(0.8, 0.1, 0.1), batch_size=4,
                        p_params=P_P, t_r=batch["t_r"] * np.nan)


def test_hinge_critic_and_r1_penalty_against_formulas(key):
    lr_, lf = jnp.array([[2.0], [0.5]]), jnp.array([[-3.0], [0.2]])
    np.testing.assert_allclose(cgen.critic_loss(lr_, lf, "hinge"),
                               np.mean([0.0, 0.5]) + np.mean([0.0, 1.2]), rtol=1e-6)
    # A linear critic D(x) = <w, x>: its input gradient is w for every image, R1 = ||w||².
    w = jax.random.normal(key, (6, 6, 1))
    linear = lambda p, x: jnp.sum(x * p["w"], axis=(1, 2, 3))[:, None]  # noqa: E731
    np.testing.assert_allclose(cgen.r1_penalty(linear, {"w": w}, jnp.ones((4, 6, 6, 1))),
                               jnp.sum(w ** 2), rtol=1e-5)
    steps = cgen.make_cgen_steps(g_plain, linear, critic="hinge", r1_gamma=10.0)
    x = jax.random.uniform(key, (4, 6, 6, 1))
    _, m = steps.discriminator(train.new_state(None, {"w": w}, tx=optax.sgd(0.0)), {"x": x}, key,
                               g_params=G_P, x_real=np.ones((3, 6, 6, 1), np.float32))
    ref = cgen.critic_loss(linear({"w": w}, jnp.ones((4, 6, 6, 1))),
                           linear({"w": w}, g_plain(G_P, x)),
                           "hinge") + 5.0 * jnp.sum(w ** 2)
    np.testing.assert_allclose(m["c_loss"], ref, rtol=1e-5)
    with pytest.raises(ValueError, match="critic must be one of"):
        cgen.make_cgen_steps(g_plain, linear, critic="wgan")


def test_identity_price_against_a_loop_and_in_the_generator_loss(key, batch):
    """losses.identity_hinge is mean_i relu(D_ii - ρ·min_{j≠i} D_ij) (checked against a loop);
    zero for edits that keep their input, positive for swapped ones; the engine adds
    identity_weight times it to L_g, and refuses a bad weight or ratio."""
    x = batch["x"]
    cf = 0.45 * x + 0.55 * np.roll(x, 1, axis=0)  # halfway to another input
    d = np.array([[np.mean((cf[i] - x[j]) ** 2) for j in range(8)] for i in range(8)])
    ref = np.mean([max(0.0, d[i, i] - 0.7 * min(d[i, j] for j in range(8) if j != i))
                   for i in range(8)])
    assert ref > 0
    np.testing.assert_allclose(losses.identity_hinge(x, cf, 0.7), ref, rtol=1e-4)
    assert float(losses.identity_hinge(x, x)) == 0.0
    assert float(losses.identity_hinge(x, x[::-1])) > 0.0
    assert float(losses.identity_hinge(x[:1], cf[:1])) == 0.0  # no other original
    plain = cgen.make_cgen_steps(g_plain, c_plain).parts
    priced = cgen.make_cgen_steps(g_plain, c_plain, identity_weight=3.0,
                                  identity_ratio=0.5).parts
    w = losses.classification_weights(0.8)
    g_flat = {"a": jnp.float32(0.1), "b": jnp.float32(0.0)}  # nearly one grey image for all
    a, b = (f(g_flat, batch, c_params=C_P, weights=w) for f in (plain, priced))
    extra = 3.0 * losses.identity_hinge(jnp.asarray(x), g_plain(g_flat, x), 0.5)
    assert float(extra) > 0
    np.testing.assert_allclose(b["l_g"], a["l_g"] + extra, rtol=1e-5)
    np.testing.assert_allclose(b["l_c"], a["l_c"], rtol=1e-6)
    for kw, match in (({"identity_weight": -1.0}, "identity_weight must be"),
                      ({"identity_weight": np.nan}, "identity_weight must be"),
                      ({"identity_weight": "40"}, "identity_weight must be"),  # not a TypeError
                      ({"identity_ratio": 0.0}, "identity_ratio must be in"),
                      ({"identity_ratio": 1.5}, "identity_ratio must be in")):
        with pytest.raises(ValueError, match=match):
            cgen.make_cgen_steps(g_plain, c_plain, **kw)
        with pytest.raises(ValueError, match=match):  # the experiments' Config, at once
            classification.get_config("mnist", "tiny", **kw)
    with pytest.raises(ValueError, match="identity_weight must be"):  # get_config: None = default
        cgen.make_cgen_steps(g_plain, c_plain, identity_weight=None)


def test_code_prior_and_erase_price_against_loops_in_the_loss_and_the_game(key, batch):
    """losses.code_prior_hinge is mean_i relu(min_j D(z'_i, b_j) / s - 1) (checked against a
    loop) and code_scale the bank's median nearest-other distance; the engine adds
    prior_weight times the prior, and erase_weight times the ink taken away, to L_g; the
    classification game builds the prior from G's encoder and the real targets; bad weights
    and a prior without the latent-shift G are refused."""
    z = np.asarray(jax.random.normal(key, (6, 5)))
    bank = np.asarray(jax.random.normal(jax.random.fold_in(key, 1), (9, 5)))
    nn = [min(np.mean((z[i] - bank[j]) ** 2) for j in range(9)) for i in range(6)]
    own = [min(np.mean((bank[i] - bank[j]) ** 2) for j in range(9) if j != i) for i in range(9)]
    s = losses.code_scale(bank)
    np.testing.assert_allclose(s, np.median(own), rtol=1e-6)
    np.testing.assert_allclose(losses.code_prior_hinge(z, bank, s),
                               np.mean([max(0.0, n / s - 1.0) for n in nn]), rtol=1e-4)
    assert float(losses.code_prior_hinge(bank[:3], bank, s)) == 0.0  # real codes: no price
    with pytest.raises(ValueError, match="M >= 2"):
        losses.code_scale(bank[:1])
    big = np.asarray(jax.random.normal(key, (2100, 3)))  # more rows than one block
    full = ((big[:, None] - big[None]) ** 2).mean(-1) + np.diag(np.full(2100, np.inf))
    np.testing.assert_allclose(losses.code_scale(big), np.median(full.min(1)), rtol=1e-6)
    prior = lambda x_cf: jnp.mean(x_cf)  # noqa: E731
    w = losses.classification_weights(0.8)
    a, b = (cgen.make_cgen_steps(g_plain, c_plain, **kw).parts(G_P, batch, c_params=C_P,
                                                                weights=w)
            for kw in ({}, {"prior": prior, "prior_weight": 2.0}))
    extra = 2.0 * jnp.mean(g_plain(G_P, batch["x"]))
    np.testing.assert_allclose(b["l_g"], a["l_g"] + extra, rtol=1e-5)
    # The erase price: the original's ink taken away, a one-sided L1.
    c = cgen.make_cgen_steps(g_plain, c_plain, erase_weight=0.5).parts(G_P, batch, c_params=C_P,
                                                                      weights=w)
    x, x_cf = np.asarray(batch["x"]), np.asarray(g_plain(G_P, batch["x"]))
    np.testing.assert_allclose(c["l_g"], a["l_g"] + 0.5 * np.mean(np.maximum(x - x_cf, 0)),
                               rtol=1e-5)
    assert float(losses.erased(x[0], np.clip(x[0] + 0.3, 0, 1))) == 0.0  # adding ink is free
    for kw, match in (({"prior": prior, "prior_weight": -1.0}, "prior_weight must be"),
                      ({"prior_weight": 1.0}, "no prior is given"),
                      ({"erase_weight": np.inf}, "erase_weight must be")):
        with pytest.raises(ValueError, match=match):
            cgen.make_cgen_steps(g_plain, c_plain, **kw)
    # The game's prior: G's encoder on x' against the real targets' codes.
    x = np.asarray(jax.random.uniform(key, (12,) + ARCH.image_shape))
    g = nets.LatentShiftGenerator(ARCH, hidden=16)
    params = train.create_autoencoder_state(g, key, x, 1e-3).params
    fn = cgen.code_prior(g, params, x[:8])
    codes = g.apply({"params": params}, x, method="encode")
    want = losses.code_prior_hinge(codes[8:], codes[:8], losses.code_scale(np.asarray(codes[:8])))
    np.testing.assert_allclose(fn(x[8:]), want, rtol=1e-4)
    assert float(fn(x[:8])) == 0.0
    with pytest.raises(ValueError, match="code_prior_weight must be"):
        classification.get_config("mnist", "tiny", code_prior_weight=-0.5)
    with pytest.raises(ValueError, match="erase_weight must be"):
        classification.get_config("mnist", "tiny", erase_weight=-0.5)
    with pytest.raises(ValueError, match="latent-shift generator"):
        classification.get_config("mnist", "tiny", code_prior_weight=1.0)
    cfg = classification.get_config("mnist", "quick", generator="latent_shift",
                                    code_prior_weight=0.5)
    assert cfg.code_prior_weight == 0.5
    with pytest.raises(ValueError, match="real targets' codes lie 0.0 apart"):
        cgen.code_prior(g, params, np.repeat(x[:1], 3, axis=0))  # one code, thrice
    # a task with one training target: refused before any training
    y = np.array([0] * 11 + [8])
    task = classification.ClassTask("t", x, y, x, y, 0, 8, 10, tuple(map(str, range(10))))
    classification._check_task(task, classification.get_config("mnist", "tiny"))
    with pytest.raises(ValueError, match="needs at least 2 training '8' images"):
        classification._check_task(task, cfg)


def test_masked_residual_generator_starts_near_identity(key):
    x = np.asarray(jax.random.uniform(key, (4,) + ARCH.image_shape))
    g = nets.MaskedResidualGenerator(ARCH)
    params = train.create_autoencoder_state(g, key, x, 1e-3).params
    m = g.apply({"params": params}, x, method="mask")
    assert m.shape == (4, 28, 28, 1) and float(jnp.max(jnp.abs(m - 0.02))) < 0.01
    out = nets.apply_fn(g)(params, x)
    assert float(jnp.mean(jnp.abs(out - x))) < 0.03  # 2 % blend of a proposal


def test_latent_shift_generator_starts_as_identity_and_trains_only_its_shift(key):
    x = np.asarray(jax.random.uniform(key, (4,) + ARCH.image_shape))
    g = nets.LatentShiftGenerator(ARCH, hidden=16)
    params = train.create_autoencoder_state(g, key, x, 1e-3).params
    assert set(params) == {"encoder", "decoder", "shift"}
    np.testing.assert_array_equal(nets.apply_fn(g)(params, x), x)  # δ = 0: x' = x exactly
    assert g.apply({"params": params}, x, method="reconstruct").shape == x.shape
    moved = {**params, "shift": jax.tree.map(lambda a: a + 0.05, params["shift"])}
    grads = jax.grad(lambda p: jnp.sum(nets.apply_fn(g)(p, x) * x[::-1]))(moved)
    norm = {k: float(sum(jnp.sum(jnp.abs(v)) for v in jax.tree.leaves(t)))
            for k, t in grads.items()}
    assert norm["encoder"] == 0.0 and norm["decoder"] == 0.0 and norm["shift"] > 0.0
    # Pre-training (``reconstruct``) does train the autoencoder.
    rec = jax.grad(lambda p: jnp.sum(g.apply({"params": p}, x, method="reconstruct")))(params)
    assert float(jnp.sum(jnp.abs(rec["decoder"]["out"]["kernel"]))) > 0.0
    # edit_scale t: the same params, the shift times t (t = 1 as trained).
    dec = lambda z: nets.Decoder(ARCH).apply({"params": moved["decoder"]}, z)  # noqa: E731
    z = nets.Encoder(ARCH).apply({"params": moved["encoder"]}, x)
    d = g.apply({"params": moved}, z, method=lambda m, z: m.shift(z))
    for t in (0.5, 1.0, 2.0):
        want = jnp.clip(x + dec(z + t * d) - dec(z), 0.0, 1.0)
        got = nets.apply_fn(g.clone(edit_scale=t))(moved, x)
        np.testing.assert_allclose(got, want, atol=1e-5)
    np.testing.assert_array_equal(nets.apply_fn(g.clone(edit_scale=1.0))(moved, x),
                                  nets.apply_fn(g)(moved, x))


def test_add_only_latent_shift_keeps_every_pixel_and_still_learns(key):
    """add_only: x' = max(x, clip(x + edit)): never darker than x anywhere, equal to the signed
    form where that adds, and a gradient reaches the shift from its zero start."""
    x = np.asarray(jax.random.uniform(key, (4,) + ARCH.image_shape))
    g = nets.LatentShiftGenerator(ARCH, hidden=16, add_only=True)
    params = train.create_autoencoder_state(g, key, x, 1e-3).params
    np.testing.assert_array_equal(nets.apply_fn(g)(params, x), x)  # δ = 0: x' = x
    moved = {**params, "shift": jax.tree.map(lambda a: a + 0.05, params["shift"])}
    signed = np.asarray(nets.apply_fn(g.clone(add_only=False))(moved, x))
    added = np.asarray(nets.apply_fn(g)(moved, x))
    assert (added >= x).all() and (signed < x - 1e-3).any()  # the signed form erases here
    np.testing.assert_allclose(added, np.maximum(x, signed), atol=1e-6)
    grads = jax.grad(lambda p: jnp.sum(nets.apply_fn(g)(p, x)))(params)  # at δ = 0
    assert float(sum(jnp.sum(jnp.abs(v)) for v in jax.tree.leaves(grads["shift"]))) > 0.0
    with pytest.raises(ValueError, match="add_only is a form of the latent-shift"):
        classification.get_config("mnist", "tiny", add_only=True)


def test_class_margin_signal_is_the_logit_shortfall():
    from cgen_jax.cgen import ClassShortfall as _Shortfall

    logits = jnp.array([[-5.0], [0.0], [2.0], [9.0]])
    out = _Shortfall(lambda p, x: x, 2.0)(None, logits)
    np.testing.assert_allclose(out, jax.nn.softplus(2.0 - logits), rtol=1e-6)
    assert float(out[-1, 0]) < 1e-3 < float(out[0, 0])  # no push once C is sure enough
    # An ensemble (params stacked on a leading axis): the members' mean signal.
    from cgen_jax.cgen import ClassProbability as _Probability

    scaled = lambda p, x: x * p["w"]  # noqa: E731
    members = {"w": jnp.array([1.0, 3.0])}
    np.testing.assert_allclose(
        _Probability(scaled, ensemble=True)(members, logits),
        0.5 * (jax.nn.sigmoid(logits) + jax.nn.sigmoid(3.0 * logits)), rtol=1e-6)
    np.testing.assert_allclose(
        _Shortfall(scaled, 2.0, ensemble=True)(members, logits),
        0.5 * (jax.nn.softplus(2.0 - logits) + jax.nn.softplus(2.0 - 3.0 * logits)), rtol=1e-6)


def test_paper_presets_are_the_papers_game_and_nothing_added():
    from cgen_jax.pipelines import classification as cl

    for dataset in ("mnist", "celeba"):
        cfg = cl.get_config(dataset, "paper")
        assert (cfg.kind_g, cfg.kind_c, cfg.alpha, cfg.g_epochs, cfg.c_epochs) == (
            "mse", "mse", 0.8, 1, 1)
        assert cfg.c_noise_std == 0.0 and cfg.c_shift_px == 0 and cfg.g_lr == cfg.c_lr == cfg.lr
        assert (cfg.method, cfg.generator, cfg.proximity_ref) == ("paper", "autoencoder", False)
        assert (cfg.g_average, cfg.g_pretrain_data, cfg.class_loss, cfg.r1_gamma) == (
            None, "original", "probability", 0.0)
        assert (cfg.critic_loss, cfg.identity_weight, cfg.code_prior_weight, cfg.erase_weight,
                cfg.alpha_select, cfg.edit_scales) == ("bce", 0.0, 0.0, 0.0, (), ())
        assert cfg.report_split == "test"  # scored on the improved presets' originals
    with pytest.raises(ValueError, match="generator must be one of"):
        cl.get_config("mnist", "tiny", generator="gan")
    with pytest.raises(ValueError, match="g_average must be a decay in"):
        cl.get_config("mnist", "tiny", g_average=1.0)
    with pytest.raises(ValueError, match="n_classifiers must be 1, or more with method"):
        cl.get_config("mnist", "tiny", n_classifiers=3)  # tiny MNIST plays the paper game
    with pytest.raises(ValueError, match="c_shift_px must be >= 0"):
        cl.get_config("mnist", "tiny", c_shift_px=-1)
    for bad in (1, 2.5, True):
        with pytest.raises(ValueError, match="max_train must be an integer >= 2 or None"):
            cl.get_config("mnist", "tiny", max_train=bad)
    assert cl.get_config("mnist", "paper").max_train is None  # the full presets train on all


def test_alpha_is_chosen_on_validation_by_both_oracles_among_the_honest_candidates():
    from cgen_jax.pipelines import classification as cl

    def c(v, r, coll=False):
        return {"validity_both": v, "identity_retrieval_pixel": r, "collapsed": coll}

    # the most valid is collapsed, the next keeps too little identity: the third wins
    assert cl.choose_alpha([c(0.99, 0.95, True), c(0.9, 0.5), c(0.8, 0.95), c(0.7, 0.99)]) == 2
    assert cl.choose_alpha([c(0.9, 0.5), c(0.8, 0.6)]) == 0  # none keeps identity: not collapsed
    assert cl.choose_alpha([c(0.9, 0.5, True), c(0.8, 0.6, True)]) == 0  # all collapsed
    # all collapsed: those that keep identity first
    assert cl.choose_alpha([c(0.99, 0.6, True), c(0.8, 0.95, True)]) == 1
    assert cl.choose_alpha([c(0.8, 0.95), c(0.8, 0.99)]) == 0  # ties: the first
    assert cl.choose_alpha([c(0.8, 0.85), c(0.7, 0.95)], min_retrieval=0.8) == 0
    from cgen_jax import metrics
    assert cl.choose_alpha is metrics.choose_candidate  # the rule lives in the library
    with pytest.raises(ValueError, match="no candidates"):
        metrics.choose_candidate([])
    with pytest.raises(ValueError, match="set report_split='test'"):
        cl.get_config("mnist", "tiny", alpha_select=(0.5, 0.7))
    with pytest.raises(ValueError, match="give alpha or alpha_select, not both"):
        cl.get_config("mnist", "improved", alpha=0.5, alpha_select=(0.5, 0.7))
    with pytest.raises(ValueError, match=r"alpha_select value must be a number in \[0, 1\]"):
        cl.get_config("mnist", "improved", alpha_select=(0.5, 1.7))
    # a preset's α still wins where no selection is asked for, and old configs' specs hold
    assert cl.get_config("mnist", "quick").alpha_select == ()
    from cgen_jax.io import _asdict
    assert "alpha_select" not in _asdict(cl.get_config("mnist", "quick"))
    # the improved presets choose α; a given α replaces their choice
    for dataset, preset, alphas in (("mnist", "improved", (0.7, 0.75, 0.8)),
                                    ("mnist", "improved_gpu", (0.7, 0.75, 0.8)),
                                    ("celeba", "improved_gpu", (0.5, 0.6, 0.7))):
        assert cl.get_config(dataset, preset).alpha_select == alphas
        cfg = cl.get_config(dataset, preset, alpha=0.6)
        assert cfg.alpha == 0.6 and cfg.alpha_select == ()
    # the same through the CLI's flags
    import argparse
    p = argparse.ArgumentParser()
    cl.add_alpha_arguments(p)
    over = cl.alpha_overrides(p.parse_args(["--alpha", "0.6"]))
    cfg = cl.get_config("celeba", "improved_gpu", **over)
    assert cfg.alpha == 0.6 and cfg.alpha_select == ()
    over = cl.alpha_overrides(p.parse_args([]))
    assert cl.get_config("celeba", "improved_gpu", **over).alpha_select == (0.5, 0.6, 0.7)
    over = cl.alpha_overrides(p.parse_args(["--alpha-select", "0.4", "0.8"]))
    assert cl.get_config("celeba", "improved_gpu", **over).alpha_select == (0.4, 0.8)
    assert cl.get_config("celeba", "improved", **over).select_min_retrieval == 0.9
    assert cl.get_config("mnist", "improved", **over).select_min_retrieval == 0.95  # MNIST's
    over = cl.alpha_overrides(p.parse_args(["--select-min-retrieval", "0.97"]))
    assert cl.get_config("mnist", "improved", **over).select_min_retrieval == 0.97
    with pytest.raises(ValueError, match=r"select_min_retrieval must be in \[0, 1\]"):
        cl.get_config("mnist", "improved", **cl.alpha_overrides(
            p.parse_args(["--select-min-retrieval", "95"])))


def test_edit_scale_is_chosen_on_validation_and_is_what_the_run_applies(mnist_dir, tmp_path):
    from cgen_jax import checkpoint
    from cgen_jax.pipelines import classification as cl

    for bad, match in (({"generator": "masked_residual"}, "edit_scales scale the latent-shift"),
                       ({"edit_scales": (1.0, 0.0)}, "edit_scales must be positive"),
                       ({"report_split": "val"}, "set report_split='test'")):
        with pytest.raises(ValueError, match=match):
            cl.get_config("mnist", "tiny", **{"generator": "latent_shift", "method": "critic",
                                              "kind_c": "bce", "report_split": "test",
                                              "edit_scales": (1.0, 2.0), **bad})
    # one t, not 1, so that what is written must be G at t (a choice could fall on t = 1);
    # with MNIST's shape prices, so that the whole run builds and applies them
    cfg = cl.get_config("mnist", "tiny", generator="latent_shift", method="critic",
                        kind_c="bce", report_split="test", sweep_alphas=(0.5,), max_eval=16,
                        g_lr=3e-3,  # the tiny run's few G steps (max_train) move δ visibly
                        **cl.MNIST_SHAPE | {"edit_scales": (2.0,), "alpha_select": (0.2, 0.8)})
    assert cfg.code_prior_weight == 1.0 and cfg.erase_weight == 10.0
    res = cl.run(cfg, tmp_path, seed=1, data_dir=mnist_dir, download=False, progress=False,
                 log=lambda m: 0)
    sel = res["alpha_selection"]  # each (α, t) scored on validation
    assert [(c["alpha"], c["edit_scale"]) for c in sel] == [(0.2, 2.0), (0.8, 2.0)]
    chosen = sel[cl.choose_alpha(sel, cfg.select_min_retrieval)]  # the run's floor, 0.95
    assert (res["alpha"], res["edit_scale"]) == (chosen["alpha"], 2.0)
    assert [(c["alpha"], c["edit_scale"]) for c in res["alpha_sweep"]] == [(0.5, 2.0)]
    # the shape prices are logged per round, apart from l_g
    assert {"price_identity", "price_prior", "price_erase"} <= set(res["cgen_history"][0])
    # the counterfactuals written are G's at the chosen t, from the saved params
    params = checkpoint.restore(tmp_path / "checkpoints" / "generator")
    npz = np.load(tmp_path / "counterfactuals.npz")
    at = {t: np.asarray(nets.apply_fn(nets.LatentShiftGenerator(cfg.arch, edit_scale=t))(
        params, npz["originals"])) for t in (1.0, 2.0)}
    np.testing.assert_allclose(at[2.0], npz["counterfactuals"], atol=1e-5)
    # t = 2 is not t = 1: apart by well over the tolerance above (one tiny round moves δ little)
    assert np.abs(at[1.0] - npz["counterfactuals"]).max() > 1e-4


def test_alpha_figure_shows_the_sweep_or_else_the_selection(monkeypatch, tmp_path):
    from cgen_jax.pipelines import classification as cl

    seen = []
    monkeypatch.setattr(cl.plots, "alpha_tradeoff",
                        lambda points, path, title: seen.append((points, title)))
    sel, sweep = [{"alpha": 0.5}, {"alpha": 0.7}], [{"alpha": 0.3}]
    res = {"task": "t", "config": {"rounds": 8}, "alpha_sweep_rounds": 4}
    cl.plot_alpha_tradeoff({**res, "alpha_sweep": sweep, "alpha_selection": sel}, tmp_path)
    cl.plot_alpha_tradeoff({**res, "alpha_sweep": [], "alpha_selection": sel}, tmp_path)
    assert seen[0] == (sweep, "t: validity vs proximity (4 rounds)")
    assert seen[1] == (sel, "t: validity vs proximity (α selection, validation, 8 rounds)")


def test_improved_presets_play_the_critic_game():
    """Every improved preset: the critic game as docs/guide.md lists its deviations."""
    from cgen_jax.pipelines import classification as cl

    for dataset in ("mnist", "celeba"):
        for preset in ("improved", "improved_gpu"):
            cfg = cl.get_config(dataset, preset)
            assert (cfg.method, cfg.generator, cfg.g_pretrain_data, cfg.critic_real) == (
                "critic", "latent_shift", "all", "all")
            assert (cfg.kind_g, cfg.kind_c, cfg.critic_loss, cfg.r1_gamma) == (
                "l1+l2", "bce", "hinge", 1.0)
            assert (cfg.g_lr, cfg.c_lr, cfg.critic_weight, cfg.g_average) == (
                3e-4, 3e-4, 0.1, 0.8)
            assert (cfg.g_epochs, cfg.c_epochs, cfg.c_shift_px, cfg.report_split) == (
                1, 1, 2, "test")
            assert cfg.im_ae_steps is None  # equal steps, from the whole split's epochs


def test_im_autoencoders_take_equal_steps(key):
    """AE_target, AE_original and AE_all are fitted for the same number of steps, however few
    images a class has (the IM1 / IM2 comparison the issue asks for)."""
    rng = np.random.default_rng(0)
    x = rng.random((150, 28, 28, 1), np.float32)
    y = np.r_[np.zeros(100), np.full(10, 8), np.ones(40)].astype(np.int32)
    task = classification.ClassTask("mnist", x, y, x[:20], y[:20], 0, 8, 10,
                                    tuple(map(str, range(10))), None, None)
    cfg = dataclasses.replace(classification.get_config("mnist", "tiny"), im_ae_steps=None,
                              im_ae_epochs=2, batch_size=32)
    assert classification.im_autoencoder_steps(task, cfg) == 2 * (150 // 32)
    keys = dict(zip(("im_init", "im_train"), jax.random.split(key)))
    _, aes, encode, steps = classification.train_im_autoencoders(task, cfg, keys, False)
    assert steps == {"target": 8, "original": 8, "all": 8}  # 10 eights: 8 steps of 10 images
    assert aes["target"](x[:3]).shape == (3, 28, 28, 1) and encode(x[:3]).shape[0] == 3
    cfg = dataclasses.replace(cfg, im_ae_steps=3)
    assert classification.train_im_autoencoders(task, cfg, keys, False)[3] == dict.fromkeys(
        ("target", "original", "all"), 3)


def test_improved_mnist_presets_carry_the_measured_shape_prices():
    """Both MNIST improved presets: the identity price (with its 0.6 margin), the code prior and
    the erase price at the trials' weights (10 for the CPU preset, 3 for the GPU one), α and t
    chosen on validation with a retrieval floor of 0.95 (t up to 1.5, the GPU one's up to 2);
    the GPU one at the trials' widths."""
    from cgen_jax.pipelines import classification as cl

    for preset, erase, t_max in (("improved", 10.0, 1.5), ("improved_gpu", 3.0, 2.0)):
        cfg = cl.get_config("mnist", preset)
        assert (cfg.identity_weight, cfg.identity_ratio, cfg.code_prior_weight,
                cfg.erase_weight, cfg.select_min_retrieval) == (40.0, 0.6, 1.0, erase, 0.95)
        assert not cfg.add_only
        assert cfg.edit_scales[:5] == (1.0, 1.125, 1.25, 1.375, 1.5)
        assert max(cfg.edit_scales) == t_max
        assert cfg.generator == "latent_shift" and cfg.report_split == "test"
    gpu = cl.get_config("mnist", "improved_gpu")
    assert gpu.arch == nets.mnist_arch(32, 64) and gpu.clf_arch == nets.mnist_arch(16, 32)
    assert (gpu.ae_epochs, gpu.oracle_epochs, gpu.oracle2_epochs) == (30, 10, 10)
    # the paper preset adds none of them
    paper = cl.get_config("mnist", "paper")
    assert (paper.identity_weight, paper.code_prior_weight, paper.erase_weight) == (0, 0, 0)


def test_improved_celeba_presets_judge_with_the_normalised_resnet():
    from cgen_jax.pipelines import classification as cl

    for preset in ("improved", "improved_gpu"):
        cfg = cl.get_config("celeba", preset)
        assert (cfg.oracle2_stem_stride, cfg.oracle2_norm, cfg.oracle2_flip) == (2, True, True)
        assert cfg.oracle2_widths == (16, 32, 64, 128)
    assert cl.get_config("celeba", "improved").oracle2_epochs == 8
    # the CPU preset: the GPU preset's G, as matrix products; C and the critic narrower
    cpu, gpu = cl.get_config("celeba", "improved"), cl.get_config("celeba", "improved_gpu")
    assert dataclasses.replace(cpu.arch, conv="lax") == gpu.arch and cpu.arch.conv == "matmul"
    assert cpu.ae_epochs == gpu.ae_epochs == 40 and cpu.clf_arch.features == (8, 16, 32, 64)
    assert cpu.alpha_select == gpu.alpha_select == (0.5, 0.6, 0.7) and cpu.sweep_alphas == ()
    assert gpu.clf_arch is None  # C and the critic as G
    with pytest.raises(ValueError, match="clf_arch takes"):
        cl.get_config("celeba", "tiny", clf_arch=nets.mnist_arch(4, 8))
    # the earlier presets keep the plain form, so their results stand as recorded
    for dataset, preset in (("mnist", "improved"), ("celeba", "paper"), ("celeba", "quick")):
        cfg = cl.get_config(dataset, preset)
        assert (cfg.oracle2_stem_stride, cfg.oracle2_norm, cfg.oracle2_epochs) == (1, False, None)
    with pytest.raises(ValueError, match="oracle2_epochs must be a positive integer or None"):
        cl.get_config("celeba", "tiny", oracle2_epochs=0)
    with pytest.raises(ValueError, match="oracle2_stem_stride must be >= 1"):
        cl.get_config("celeba", "tiny", oracle2_stem_stride=0)


def test_generator_average_over_rounds_is_the_exponential_mean(key, batch):
    steps = cgen.make_cgen_steps(g_plain, c_plain, p_plain, kind_c="bce")
    x, x_real = batch["x"], np.ones((4, 6, 6, 1), np.float32)
    kw = dict(weights=losses.regression_weights(0.1, 0.1, 0.8), batch_size=4, p_params=P_P,
              t_r=batch["t_r"], progress=False)

    def run(rounds, **extra):
        g = cgen.train_cgen(steps, train.new_state(None, G_P, 0.05),
                            train.new_state(None, C_P, 1e-3), x, x_real, key, rounds=rounds,
                            **kw, **extra)[0]
        return g.params

    p1, p2 = run(1), run(2)  # the two-round run's first round is the one-round run
    averaged = run(2, g_average=0.25)
    for k in G_P:
        np.testing.assert_allclose(averaged[k], 0.25 * p1[k] + 0.75 * p2[k], rtol=1e-6)
        assert float(averaged[k]) != float(p2[k])
    with pytest.raises(ValueError, match="g_average must be a decay in"):
        run(1, g_average=1.0)


def test_mnist_report_half_is_disjoint_fixed_and_used_by_test_split():
    from types import SimpleNamespace

    from cgen_jax.pipelines import classification as cl

    rng = np.random.default_rng(0)
    y = np.tile(np.arange(10), 20).astype(np.int32)
    x = rng.random((200, 28, 28, 1)).astype(np.float32)
    x[:, 0, 0, 0] = np.arange(200) / 200  # an id per image, to check the split
    data = SimpleNamespace(train_x=x, train_y=y, val_x=x, val_y=y)
    plain, a, b = cl.mnist_task(data), cl.mnist_task(data, held_out=True), cl.mnist_task(
        data, held_out=True)
    assert plain.test_x is None and len(plain.val_x) == 200
    np.testing.assert_array_equal(a.test_x, b.test_x)  # one fixed draw
    ids_val, ids_test = set(a.val_x[:, 0, 0, 0]), set(a.test_x[:, 0, 0, 0])
    assert len(ids_val) == len(ids_test) == 100 and not ids_val & ids_test
    cfg = cl.get_config("mnist", "tiny", report_split="test", max_eval=None)
    got = cl._report_originals(a, cfg)
    np.testing.assert_array_equal(got, a.test_x[a.test_y == 0])
    with pytest.raises(ValueError, match="report_split='test' but the task has no test split"):
        cl._report_originals(plain, cfg)


def test_the_game_adds_its_prices_to_l_g_and_trains_only_the_shift(key):
    """``_game`` with the identity price, the code prior and the erase price on: G's loss is the
    plain game's plus each weight times its price (computed here apart), and one generator step
    moves the latent shift alone: no gradient reaches the frozen encoder or decoder, the code
    prior's included."""
    cl = classification
    x = np.asarray(jax.random.uniform(key, (16,) + ARCH.image_shape))
    y = np.array([0, 8] * 8)
    task = cl.ClassTask("t", x, y, x, y, 0, 8, 10, tuple(map(str, range(10))))
    g = nets.LatentShiftGenerator(ARCH, hidden=16)
    g_state = train.create_autoencoder_state(g, key, x, 1e-3)
    moved = {**g_state.params, "shift": jax.tree.map(lambda a: a + 0.05, g_state.params["shift"])}
    g_state = g_state.replace(params=moved)
    prices = dict(identity_weight=1.5, code_prior_weight=2.0, erase_weight=0.5)
    plain = cl.get_config("mnist", "tiny", generator="latent_shift")
    priced = dataclasses.replace(plain, **prices)
    c = train.create_state(nets.Classifier(plain.c_arch, num_outputs=1), key, x[:1], 1e-3)
    k = jax.random.fold_in(key, 7)
    a, b = (cl._game(cfg, task, g, moved, c, None, k, len(x)) for cfg in (plain, priced))
    batch = {"x": x[y == 0]}
    w = a.weights(0.8)
    pa, pb = (gm.steps.parts(moved, batch, c_params=c.params, weights=w) for gm in (a, b))
    x0, x_cf = batch["x"], np.asarray(nets.apply_fn(g)(moved, batch["x"]))
    want = (1.5 * losses.identity_hinge(x0, x_cf, plain.identity_ratio)
            + 2.0 * cgen.code_prior(g, moved, x[y == 8])(x_cf)
            + 0.5 * np.mean(np.maximum(x0 - x_cf, 0.0)))
    assert float(want) > 0
    np.testing.assert_allclose(pb["l_g"], pa["l_g"] + want, rtol=1e-4)
    np.testing.assert_allclose(pb["l_c"], pa["l_c"], rtol=1e-6)
    # each price is also logged apart, unweighted; the plain game logs none
    assert not any(k.startswith("price_") for k in pa)
    np.testing.assert_allclose(1.5 * pb["price_identity"] + 2.0 * pb["price_prior"]
                               + 0.5 * pb["price_erase"], want, rtol=1e-4)
    np.testing.assert_allclose(pb["price_identity"], losses.identity_hinge(
        x0, x_cf, plain.identity_ratio), rtol=1e-5)
    np.testing.assert_allclose(pb["price_prior"], cgen.code_prior(g, moved, x[y == 8])(x_cf),
                               rtol=1e-5)
    np.testing.assert_allclose(pb["price_erase"], np.mean(np.maximum(x0 - x_cf, 0.0)), rtol=1e-5)
    stepped, logged = b.steps.generator(g_state, batch, c_params=c.params, weights=w)
    assert {"price_identity", "price_prior", "price_erase"} <= set(logged)
    for part in ("encoder", "decoder"):
        for before, after in zip(jax.tree.leaves(moved[part]),
                                 jax.tree.leaves(stepped.params[part])):
            np.testing.assert_array_equal(before, after)
    assert any(float(jnp.max(jnp.abs(u - v))) > 0 for u, v in
               zip(jax.tree.leaves(moved["shift"]), jax.tree.leaves(stepped.params["shift"])))
