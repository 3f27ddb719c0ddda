import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cgen_jax import nets, train

ARCH = nets.mnist_arch(4, 8)


@pytest.fixture
def toy_images(key):
    """Two tiny "classes": dark images with a bright square vs. uniform noise."""
    k1, k2 = jax.random.split(key)
    a = np.zeros((64,) + ARCH.image_shape, np.float32)
    a[:, 8:20, 8:20] = 1.0
    a += 0.05 * np.asarray(jax.random.uniform(k1, a.shape))
    b = np.asarray(jax.random.uniform(k2, a.shape), np.float32)
    return np.clip(a, 0, 1), b


def test_autoencoder_training_lowers_loss(key, toy_images):
    x, _ = toy_images
    state = train.create_autoencoder_state(nets.Autoencoder(ARCH), key, x, 3e-3)
    state, hist = train.train_autoencoder(state, x, key, epochs=8, batch_size=16,
                                          progress=False)
    assert hist[-1] < 0.5 * hist[0]


def test_vae_training_lowers_loss(key, toy_images):
    x, _ = toy_images
    k1, k2 = jax.random.split(key)
    state = train.create_state(nets.VAE(ARCH), k1, x[:1], 3e-3, k2)
    state, hist = train.train_autoencoder(state, x, key, epochs=6, batch_size=16,
                                          progress=False, vae=True)
    assert hist[-1] < hist[0]


def test_classifier_learns_and_balances(key, toy_images):
    a, b = toy_images
    x = np.concatenate([a, b[:16]])  # imbalanced 64 : 16
    y = np.concatenate([np.zeros(64, np.int32), np.ones(16, np.int32)])
    w = train.class_weights(y, 2)
    np.testing.assert_allclose([w[y == 0].sum(), w[y == 1].sum()], [40.0, 40.0])
    state = train.create_state(nets.Classifier(ARCH), key, x[:1], 3e-3)
    state, hist = train.train_classifier(state, x, y, key, epochs=5, batch_size=16,
                                         num_classes=2, progress=False)
    assert hist[-1]["loss"] < hist[0]["loss"]
    logits = nets.Classifier(ARCH).apply({"params": state.params}, x)
    assert np.mean(np.asarray(train.predict_labels(logits)) == y) > 0.95


def _cgen_setup(key, toy_images):
    a, b = toy_images
    G, C = nets.Autoencoder(ARCH), nets.Classifier(ARCH)
    kg, kc = jax.random.split(key)
    g_state = train.create_state(G, kg, a[:1], 1e-3)
    c_state = train.create_state(C, kc, a[:1], 1e-3)
    return G, C, g_state, c_state, a, b


def test_generator_step_freezes_classifier_structurally(key, toy_images):
    G, C, g_state, c_state, a, _ = _cgen_setup(key, toy_images)
    steps = train.make_cgen_steps(G, C)
    c_before = jax.tree.map(np.array, c_state.params)
    # The generator's optimiser state holds moments of G's params only, none of C's.
    adam = g_state.opt_state[0]
    assert jax.tree.structure(adam.mu) == jax.tree.structure(g_state.params)
    new_g, parts = steps.generator(g_state, c_state.params, a[:16], jnp.float32(0.8))
    for before, after in zip(jax.tree.leaves(c_before), jax.tree.leaves(c_state.params)):
        np.testing.assert_array_equal(before, after)
    changed = [not np.array_equal(u, v)
               for u, v in zip(jax.tree.leaves(g_state.params), jax.tree.leaves(new_g.params))]
    assert all(changed)
    assert set(parts) == {"l_g", "l_c", "l_p", "l_cgen"}


def test_discriminator_step_freezes_generator(key, toy_images):
    G, C, g_state, c_state, a, b = _cgen_setup(key, toy_images)
    steps = train.make_cgen_steps(G, C)
    g_before = jax.tree.map(np.array, g_state.params)
    new_c, m = steps.discriminator(c_state, g_state.params, b[:16], a[:16])
    for before, after in zip(jax.tree.leaves(g_before), jax.tree.leaves(g_state.params)):
        np.testing.assert_array_equal(before, after)
    assert not np.array_equal(jax.tree.leaves(new_c.params)[0],
                              jax.tree.leaves(c_state.params)[0])
    assert 0.0 <= float(m["c_acc"]) <= 1.0


def test_jitted_steps_do_not_recompile(key, toy_images):
    G, C, g_state, c_state, a, b = _cgen_setup(key, toy_images)
    steps = train.make_cgen_steps(G, C)
    g_state, _ = steps.generator(g_state, c_state.params, a[:16], jnp.float32(0.8))
    c_state, _ = steps.discriminator(c_state, g_state.params, b[:16], a[:16])
    n_g, n_c = steps.generator._cache_size(), steps.discriminator._cache_size()
    g_state, _ = steps.generator(g_state, c_state.params, a[16:32], jnp.float32(0.3))
    c_state, _ = steps.discriminator(c_state, g_state.params, b[16:32], a[16:32])
    assert steps.generator._cache_size() == n_g == 1
    assert steps.discriminator._cache_size() == n_c == 1


def test_cgen_alternation_raises_classifier_score(key, toy_images):
    """With α=0.8 the generator moves its outputs towards what C calls the target class.

    BCE for d_c here: C starts certain (sigmoid ≈ 0) and MSE's gradient vanishes there."""
    G, C, g_state, c_state, a, b = _cgen_setup(key, toy_images)
    y = np.concatenate([np.zeros(64, np.int32), np.ones(64, np.int32)])
    c_state, _ = train.train_classifier(c_state, np.concatenate([a, b]), y, key, epochs=3,
                                        batch_size=16, num_classes=2, progress=False)
    g_state = train.create_autoencoder_state(G, key, a, 3e-3)
    g_state, _ = train.train_autoencoder(g_state, a, key, epochs=8, batch_size=16,
                                         progress=False)
    steps = train.make_cgen_steps(G, C, kind_c="bce")
    g_new, c_new, hist = train.train_cgen(steps, g_state, c_state, a, b, key, rounds=3,
                                          alpha=0.8, batch_size=16, progress=False)
    assert len(hist) == 3 and {"l_g", "l_c", "l_cgen", "c_loss", "c_acc"} <= set(hist[0])
    score = lambda g: float(jnp.mean(jax.nn.sigmoid(  # noqa: E731
        C.apply({"params": c_state.params}, G.apply({"params": g}, a)))))
    assert score(g_state.params) < 0.5  # G starts as an autoencoder of the original class
    assert score(g_new.params) > score(g_state.params) + 0.2


def test_train_cgen_rejects_bad_alpha(key, toy_images):
    G, C, g_state, c_state, a, b = _cgen_setup(key, toy_images)
    with pytest.raises(ValueError, match="alpha must be a number in"):
        train.train_cgen(train.make_cgen_steps(G, C), g_state, c_state, a, b, key, rounds=1,
                         alpha=1.2, batch_size=16, progress=False)


def test_make_predict_matches_apply_and_pads(key, toy_images):
    a, _ = toy_images
    G = nets.Autoencoder(ARCH)
    params = G.init(key, a[:1])["params"]
    pred = train.make_predict(G, batch_size=24)
    out = pred(params, a[:50])  # 24 + 24 + 2 (padded)
    np.testing.assert_allclose(out, G.apply({"params": params}, a[:50]), atol=1e-5)
