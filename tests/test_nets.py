import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cgen_jax import nets

ARCHS = {"mnist": nets.mnist_arch(4, 8), "rgb64": nets.rgb64_arch(4, 8)}


@pytest.mark.parametrize("name", list(ARCHS))
def test_shapes_batched_and_single(name, key):
    arch = ARCHS[name]
    x = jax.random.uniform(key, (3,) + arch.image_shape)
    for module, out_tail in [
        (nets.Autoencoder(arch), arch.image_shape),
        (nets.Classifier(arch), (1,)),
        (nets.Classifier(arch, num_outputs=10), (10,)),
        (nets.Predictor(arch, out_dim=10), (10,)),
        (nets.Encoder(arch), (arch.latent_dim,)),
    ]:
        params = module.init(key, x[:1])
        y = module.apply(params, x)
        assert y.shape == (3,) + out_tail
        assert np.isfinite(np.asarray(y)).all()
        # One instance gives the same as its row of the batch.
        y0 = module.apply(params, x[0])
        np.testing.assert_allclose(y0, y[0], rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("name", list(ARCHS))
def test_decoder_output_in_unit_interval(name, key):
    arch = ARCHS[name]
    ae = nets.Autoencoder(arch)
    x = jax.random.uniform(key, (2,) + arch.image_shape)
    params = ae.init(key, x)
    y = np.asarray(ae.apply(params, x))
    assert y.min() >= 0.0 and y.max() <= 1.0


def test_vae_reparameterised(key):
    arch = ARCHS["mnist"]
    vae = nets.VAE(arch)
    x = jax.random.uniform(key, (2,) + arch.image_shape)
    k1, k2 = jax.random.split(key)
    params = vae.init(key, x, k1)
    r1, mean, logvar = vae.apply(params, x, k1)
    r2, _, _ = vae.apply(params, x, k2)
    assert r1.shape == x.shape and mean.shape == logvar.shape == (2, arch.latent_dim)
    assert not np.allclose(r1, r2)  # sampling depends on the key
    # Gradients flow through the sample (reparameterisation), not only through the mean.
    g = jax.grad(lambda p: jnp.sum(vae.apply(p, x, k1)[0]))(params)
    assert all(np.isfinite(np.asarray(l)).all() for l in jax.tree.leaves(g))
    z = jnp.zeros((arch.latent_dim,))
    assert vae.apply(params, z, method=nets.VAE.decode).shape == arch.image_shape


def test_wrong_image_shape_is_a_clear_error(key):
    clf = nets.Classifier(ARCHS["mnist"])
    with pytest.raises(ValueError, match=r"expected images \[\.\.\., 28, 28, 1\]"):
        clf.init(key, jnp.zeros((2, 32, 32, 1)))


def test_arch_rejects_bad_strides():
    with pytest.raises(ValueError, match="not divisible"):
        nets.ConvArch((30, 30, 1), (4, 4, 4, 4), (2, 2, 2, 2))
    with pytest.raises(ValueError, match="one stride per convolution"):
        nets.ConvArch((28, 28, 1), (4, 4), (2, 2, 1))


@pytest.mark.parametrize("arch", [nets.rgb_arch(32, 4, 8), nets.mnist_arch(4, 8)])
def test_matmul_convolutions_compute_the_same_networks(arch):
    """conv="matmul" (im2col, sub-pixel transposed convolutions): the same params (names,
    shapes, initial values) and the same outputs and input gradients as XLA's convolutions."""
    import dataclasses
    mm = dataclasses.replace(arch, conv="matmul")
    x = jax.random.uniform(jax.random.key(0), (3,) + arch.image_shape)
    for make in (nets.Autoencoder, nets.Classifier, nets.Predictor):
        p = make(arch).init(jax.random.key(1), x)
        assert jax.tree.all(jax.tree.map(lambda a, b: bool((a == b).all()), p,
                                         make(mm).init(jax.random.key(1), x)))
        np.testing.assert_allclose(make(mm).apply(p, x), make(arch).apply(p, x), atol=1e-5)
        grad = lambda a: jax.grad(lambda x: jnp.sum(make(a).apply(p, x) ** 2))(x)  # noqa: E731
        np.testing.assert_allclose(grad(mm), grad(arch), rtol=1e-4, atol=1e-6)
        one = make(mm).apply(p, x[0])  # an unbatched instance
        np.testing.assert_allclose(one, make(arch).apply(p, x[0]), atol=1e-5)
    z = jax.random.normal(jax.random.key(2), (arch.latent_dim,))
    dec = nets.Autoencoder(arch).init(jax.random.key(1), x)
    np.testing.assert_allclose(nets.Autoencoder(mm).apply(dec, z, method="decode"),
                               nets.Autoencoder(arch).apply(dec, z, method="decode"), atol=1e-5)
    with pytest.raises(ValueError, match="conv must be"):
        dataclasses.replace(arch, conv="fft")
    # The default is left out of the JSON specs that key checkpoints, so specs saved before
    # the field existed still match; another value is recorded.
    from cgen_jax.io import to_jsonable
    assert "conv" not in to_jsonable(arch) and to_jsonable(mm)["conv"] == "matmul"


def test_resnet_oracle_forms(key):
    x = jax.random.uniform(key, (3, 64, 64, 3))
    plain = nets.ResNetClassifier((64, 64, 3), (4, 8), 2)
    normed = nets.ResNetClassifier((64, 64, 3), (4, 8), 2, stem_stride=2, norm=True)
    p_plain, p_normed = plain.init(key, x[:1]), normed.init(key, x[:1])
    assert not any("GroupNorm" in k for k in p_plain["params"])
    assert sum("GroupNorm" in k for k in p_normed["params"]) == 9  # 2 per block, 1 at the head
    y = normed.apply(p_normed, x)
    assert y.shape == (3, 2) and np.isfinite(np.asarray(y)).all()
    # the norm is per image: one instance gives its row of the batch
    np.testing.assert_allclose(normed.apply(p_normed, x[0]), y[0], rtol=1e-5, atol=1e-5)
    # the stride-2 stem halves the resolution of every stage (a quarter of the activations)
    _, inter = normed.apply(p_normed, x[:1], capture_intermediates=True)
    first = inter["intermediates"]["Conv_0"]["__call__"][0]
    assert first.shape == (1, 32, 32, 4)
