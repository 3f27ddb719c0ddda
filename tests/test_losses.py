import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cgen_jax import losses


def test_distances_against_numpy(key):
    k1, k2 = jax.random.split(key)
    x = jax.random.uniform(k1, (5, 4, 4, 1))
    y = jax.random.uniform(k2, (5, 4, 4, 1))
    np.testing.assert_allclose(losses.d_g(x, y), np.mean((np.asarray(x) - np.asarray(y)) ** 2),
                               rtol=1e-6)
    p = np.clip(np.asarray(y), 1e-6, 1 - 1e-6)
    xn = np.asarray(x)
    bce = np.mean(-(xn * np.log(p) + (1 - xn) * np.log(1 - p)))
    np.testing.assert_allclose(losses.d_g(x, y, "bce"), bce, rtol=1e-5)
    logit = jnp.array([0.3])
    sig = 1 / (1 + np.exp(-0.3))
    np.testing.assert_allclose(losses.d_c(logit, 1.0), (sig - 1) ** 2, rtol=1e-6)
    np.testing.assert_allclose(losses.d_c(logit, 1.0, "bce"), -np.log(sig), rtol=1e-5)
    np.testing.assert_allclose(losses.d_p(jnp.arange(10.0), jnp.zeros((5, 2))),
                               np.mean(np.arange(10.0) ** 2))


def test_classification_objective_weights():
    parts = losses.classification_objective(jnp.float32(2.0), jnp.float32(10.0), 0.8)
    np.testing.assert_allclose(parts.l_cgen, 0.2 * 2 + 0.8 * 10, rtol=1e-6)
    assert float(parts.l_p) == 0.0
    parts = losses.regression_objective(1.0, 2.0, 3.0)
    np.testing.assert_allclose(parts.l_cgen, 0.8 * 1 + 0.1 * 2 + 0.1 * 3, rtol=1e-6)


def test_batch_loss_is_mean_of_single_losses(key):
    k1, k2, k3 = jax.random.split(key, 3)
    x = jax.random.uniform(k1, (6, 8, 8, 1))
    x_cf = jax.random.uniform(k2, (6, 8, 8, 1))
    logits = jax.random.normal(k3, (6, 1))
    batch = losses.batch_classification_loss(x, x_cf, logits, 1.0, 0.7)
    loop = [losses.single_classification_loss(x[i], x_cf[i], logits[i], 1.0, 0.7)
            for i in range(6)]
    for field in ("l_g", "l_c", "l_cgen"):
        np.testing.assert_allclose(getattr(batch, field),
                                   np.mean([getattr(l, field) for l in loop]), rtol=1e-5)


@pytest.mark.parametrize("bad", [-0.1, 1.5, float("nan"), "x"])
def test_alpha_out_of_range_rejected(bad):
    with pytest.raises(ValueError, match="alpha must be a number in"):
        losses.classification_objective(1.0, 1.0, bad)


def test_traced_alpha_accepted_under_jit():
    f = jax.jit(lambda a: losses.classification_objective(1.0, 3.0, a).l_cgen)
    np.testing.assert_allclose(f(0.5), 2.0)


def test_elbo_kl_zero_at_prior():
    assert float(losses.gaussian_kl(jnp.zeros(4), jnp.zeros(4))) == 0.0
    assert float(losses.gaussian_kl(jnp.ones(4), jnp.zeros(4))) == pytest.approx(2.0)


class LossVariantsTest(chex.TestCase):
    """Each one-instance distance gives the same value jitted or not, and batched with vmap
    equals the per-instance loop."""

    @chex.variants(with_jit=True, without_jit=True)
    def test_distances_jit_and_vmap(self):
        k1, k2 = jax.random.split(jax.random.key(7))
        x = jax.random.uniform(k1, (4, 3, 3, 1))
        y = jax.random.uniform(k2, (4, 3, 3, 1))
        for kind in ("mse", "bce"):
            d = self.variant(lambda a, b, k=kind: losses.d_g(a, b, k))
            batched = jax.vmap(d)(x, y)
            chex.assert_shape(batched, (4,))
            chex.assert_trees_all_close(batched, jnp.stack([losses.d_g(x[i], y[i], kind)
                                                            for i in range(4)]), rtol=1e-6)
        w = losses.regression_weights(0.8, 0.1, 0.1)
        total = self.variant(lambda a, b, c: losses.weighted(
            losses.LossParts(a, b, c, jnp.float32(0)), w).l_cgen)
        chex.assert_trees_all_close(total(1.0, 2.0, 3.0), 0.8 + 0.2 + 0.3, rtol=1e-6)


def test_weights_helpers():
    w = losses.classification_weights(0.8)
    np.testing.assert_allclose(w, (0.2, 0.8, 0.0), rtol=1e-6)
    assert all(a.dtype == jnp.float32 for a in w)
    with pytest.raises(ValueError, match="gamma must be a number in"):
        losses.regression_weights(0.8, 0.1, -0.1)
    with pytest.raises(ValueError, match="w_p must be a number in"):
        losses.check_weights((0.1, 0.2, float("nan")))
