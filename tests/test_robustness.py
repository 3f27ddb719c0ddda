"""The noise baseline: η* against its definition, batched vs per instance, bad input."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cgen_jax import robustness as rb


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
    with pytest.raises(ValueError, match="float images"):
        rb.noise_baseline(linear, 1.0, np.zeros((2, 8, 8, 3), np.uint8), jax.random.key(0))
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        rb.noise_baseline(linear, 1.0, np.full((2, 8, 8, 3), 2.0, np.float32),
                          jax.random.key(0))
    with pytest.raises(ValueError, match="reduce"):
        rb.NoiseConfig(reduce="max")
