"""The batched latent search: batch == loop, determinism, one compilation, loss lowered,
chunked / sharded forms, a diverging instance isolated, bad input refused."""

import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cgen_jax import nets, search

ARCH = nets.ConvArch((16, 16, 3), (4, 8, 8, 8), (2, 2, 1, 1), 8)
VAE, CRITIC, PRED = nets.VAE(ARCH), nets.Classifier(ARCH), nets.Predictor(ARCH, 10, (16,))
ENC, DEC = nets.apply_fn(VAE, "encode"), nets.apply_fn(VAE, "decode")
C, P = nets.apply_fn(CRITIC), nets.apply_fn(PRED)
B = 6


@pytest.fixture(scope="module")
def setup():
    k = jax.random.key(0)
    x1 = jnp.zeros((1, 16, 16, 3))
    k1, k2, k3 = jax.random.split(k, 3)
    params = search.SearchParams(VAE.init(k1, x1, k1)["params"], CRITIC.init(k2, x1)["params"],
                                 PRED.init(k3, x1)["params"])
    xs = jax.random.uniform(jax.random.key(1), (B, 16, 16, 3))
    goals = jax.random.normal(jax.random.key(2), (B, 5, 2))
    keys = jax.random.split(jax.random.key(3), B)
    return params, xs, goals, keys


CFG = search.SearchConfig(steps=40, lr=0.05)


def _batch(setup, cfg=CFG, **kw):
    params, xs, goals, keys = setup
    return search.batch_search(DEC, C, P, params, xs, goals, keys, cfg=cfg, encode=ENC, **kw)


@pytest.mark.parametrize("loop", ["scan", "host"])
def test_batch_equals_loop_of_single_searches(setup, loop):
    params, xs, goals, keys = setup
    out = _batch(setup, search.SearchConfig(steps=40, lr=0.05, loop=loop))
    assert out.x_cf.shape == (B, 16, 16, 3) and out.z.shape == (B, 8)
    assert out.trace.l_cgen.shape == (B, CFG.steps) and out.parts.l_p.shape == (B,)
    single = jax.jit(lambda x, g, k: search.single_search(DEC, C, P, params, x, g, k, cfg=CFG,
                                                          encode=ENC))
    for i in range(B):
        one = single(xs[i], goals[i], keys[i])
        np.testing.assert_allclose(out.x_cf[i], one.x_cf, atol=1e-5)
        np.testing.assert_allclose(out.z[i], one.z, atol=1e-5)
        np.testing.assert_allclose(out.trace.l_cgen[i], one.trace.l_cgen, rtol=1e-5, atol=1e-6)
        assert int(out.best_step[i]) == int(one.best_step)


def test_search_lowers_the_loss_on_every_instance(setup):
    out = _batch(setup)
    assert np.all(np.asarray(out.parts.l_cgen) < np.asarray(out.parts0.l_cgen))
    assert not np.any(np.asarray(out.diverged))
    # the returned z is the best seen: never above any loss of the trace
    assert np.all(np.asarray(out.parts.l_cgen) <= np.asarray(out.trace.l_cgen).min(1) + 1e-6)


def test_deterministic_for_a_key_and_keys_matter_with_sampled_starts(setup):
    cfg = search.SearchConfig(steps=10, init="sample")
    a, b = _batch(setup, cfg), _batch(setup, cfg)
    np.testing.assert_array_equal(np.asarray(a.x_cf), np.asarray(b.x_cf))
    params, xs, goals, _ = setup
    other = search.batch_search(DEC, C, P, params, xs, goals,
                                jax.random.split(jax.random.key(99), B), cfg=cfg, encode=ENC)
    assert not np.allclose(np.asarray(other.z0), np.asarray(a.z0))
    mean = _batch(setup, search.SearchConfig(steps=10))  # init="mean": z0 is the encoder mean
    np.testing.assert_allclose(np.asarray(mean.z0), np.asarray(
        ENC(setup[0].generator, setup[1])[0]), atol=1e-6)


@pytest.mark.parametrize("loop", ["scan", "host"])
def test_no_recompilation_on_a_second_call(setup, loop):
    jitted = ((search._batch,) if loop == "scan" else
              (search._host_start, search._host_step, search._host_finish))
    _batch(setup, search.SearchConfig(steps=40, lr=0.05, loop=loop))
    n = [f._cache_size() for f in jitted]
    params, xs, goals, keys = setup
    search.batch_search(nets.apply_fn(VAE, "decode"), nets.apply_fn(CRITIC), nets.apply_fn(PRED),
                        params, xs + 0.0, goals * 2.0, jax.random.split(jax.random.key(5), B),
                        cfg=search.SearchConfig(steps=40, lr=0.05, loop=loop),  # equal
                        encode=nets.apply_fn(VAE, "encode"))
    assert [f._cache_size() for f in jitted] == n


def test_host_loop_equals_scan_and_auto_picks_host_on_the_cpu(setup):
    scan = _batch(setup, search.SearchConfig(steps=40, lr=0.05, loop="scan"))
    host = _batch(setup, search.SearchConfig(steps=40, lr=0.05, loop="host"))
    for a, b in zip(jax.tree.leaves(scan), jax.tree.leaves(host)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6)
    cfg = search.SearchConfig()
    assert cfg.resolved_loop("cpu") == "host" and cfg.resolved_loop("gpu") == "scan"
    assert search.SearchConfig(loop="scan").resolved_loop("cpu") == "scan"


@pytest.mark.parametrize("loop", ["scan", "host"])
def test_chunked_equals_vmapped(setup, loop):
    cfg = search.SearchConfig(steps=40, lr=0.05, loop=loop)
    full, chunked = _batch(setup, cfg), _batch(setup, cfg, chunk_size=4)
    np.testing.assert_allclose(np.asarray(chunked.x_cf), np.asarray(full.x_cf), atol=1e-6)
    np.testing.assert_allclose(np.asarray(chunked.parts.l_cgen), np.asarray(full.parts.l_cgen),
                               rtol=1e-6)


def test_a_diverging_instance_is_flagged_and_spoils_no_other(setup):
    params, xs, goals, keys = setup
    wild = goals.at[2].set(1e30)  # finite, but its squared error overflows float32
    out = search.batch_search(DEC, C, P, params, xs, wild, keys, cfg=CFG, encode=ENC)
    diverged = np.asarray(out.diverged)
    assert diverged[2] and not np.delete(diverged, 2).any()
    ref = _batch(setup)
    keep = np.arange(B) != 2
    np.testing.assert_allclose(np.asarray(out.x_cf)[keep], np.asarray(ref.x_cf)[keep],
                               atol=1e-6)
    assert np.all(np.isfinite(np.asarray(out.z)))
    np.testing.assert_array_equal(np.asarray(out.z[2]), np.asarray(out.z0[2]))  # never moved


@pytest.mark.parametrize("bad, match", [
    (lambda xs, g: (xs[0], g), "B, H, W, C"),
    (lambda xs, g: (xs.at[0, 0, 0, 0].set(jnp.nan), g), "NaN"),
    (lambda xs, g: (xs * 255.0, g), r"\[0, 1\]"),
    (lambda xs, g: ((xs * 255).astype(jnp.uint8), g), "float"),
    (lambda xs, g: (xs, g[:3]), "one per image"),
    (lambda xs, g: (xs, g.at[1, 0, 0].set(jnp.inf)), "goals contain"),
    (lambda xs, g: (xs, g[:, :3]), "predictor outputs 10"),
])
def test_bad_inputs_are_refused_in_one_line(setup, bad, match):
    params, xs, goals, keys = setup
    xs2, g2 = bad(xs, goals)
    with pytest.raises(ValueError, match=match):
        search.batch_search(DEC, C, P, params, xs2, g2, keys, cfg=CFG, encode=ENC)


@pytest.mark.parametrize("kw, match", [({"alpha": -0.1}, "alpha"), ({"steps": 0}, "steps"),
                                       ({"loop": "gpu"}, "loop"), ({"precision": "fp8"}, "precision"),
                                       ({"init": "zero"}, "init"), ({"kind_c": "l2"}, "kind_c")])
def test_bad_configs_are_refused(kw, match):
    with pytest.raises(ValueError, match=match):
        search.SearchConfig(**kw)


def test_pairs_cover_every_scenario_and_goal():
    idx, g = search.pairs(3, jnp.arange(4.0)[:, None] * jnp.ones((4, 10)))
    assert idx.tolist() == [0] * 4 + [1] * 4 + [2] * 4
    np.testing.assert_array_equal(np.asarray(g[:, 0]), np.tile(np.arange(4.0), 3))


def test_sharded_over_eight_cpu_devices_equals_one_device():
    code = textwrap.dedent("""
        import jax, jax.numpy as jnp, numpy as np
        from cgen_jax import nets, search
        assert jax.local_device_count() == 8
        arch = nets.ConvArch((16, 16, 3), (4, 8, 8, 8), (2, 2, 1, 1), 8)
        vae, cr, pr = nets.VAE(arch), nets.Classifier(arch), nets.Predictor(arch, 10, (16,))
        k = jax.random.key(0); x1 = jnp.zeros((1, 16, 16, 3))
        params = search.SearchParams(vae.init(k, x1, k)["params"], cr.init(k, x1)["params"],
                                     pr.init(k, x1)["params"])
        xs = jax.random.uniform(jax.random.key(1), (13, 16, 16, 3))
        goals = jax.random.normal(jax.random.key(2), (13, 5, 2))
        keys = jax.random.split(jax.random.key(3), 13)
        fns = (nets.apply_fn(vae, "decode"), nets.apply_fn(cr), nets.apply_fn(pr))
        for loop in ("scan", "host"):
            cfg = search.SearchConfig(steps=15, loop=loop)
            kw = dict(cfg=cfg, encode=nets.apply_fn(vae, "encode"))
            one = search.batch_search(*fns, params, xs, goals, keys, **kw)
            sh = search.batch_search(*fns, params, xs, goals, keys, shard=True, **kw)
            assert sh.x_cf.shape == (13, 16, 16, 3)
            assert len(sh.x_cf.sharding.device_set) == 8, sh.x_cf.sharding
            np.testing.assert_allclose(np.asarray(sh.x_cf), np.asarray(one.x_cf), atol=1e-5)
            np.testing.assert_allclose(np.asarray(sh.parts.l_cgen),
                                       np.asarray(one.parts.l_cgen), rtol=1e-5)
        print("OK")
    """)
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "XLA_FLAGS":  # conftest's compile flags kept
           f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count=8"}
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0 and "OK" in r.stdout, r.stderr[-2000:]


def test_residual_form_starts_at_the_original_and_colours_constrain_the_edit(setup):
    params, xs, goals, keys = setup
    cfg = search.SearchConfig(steps=30, form="residual")
    out = _batch(setup, cfg)
    first = search.batch_search(DEC, C, P, params, xs, goals, keys, encode=ENC,
                                cfg=search.SearchConfig(steps=1, form="residual", lr=1e-9))
    np.testing.assert_allclose(np.asarray(first.x_cf), np.asarray(xs), atol=1e-5)  # x' = x
    assert np.all(np.asarray(out.parts.l_cgen) < np.asarray(out.parts0.l_cgen))
    red = search.SearchConfig(steps=30, form="residual", edit_colours=((1.0, 0.0, 0.0),))
    mid = jnp.full_like(xs, 0.5)  # away from the clip bounds
    only_red = search.batch_search(DEC, C, P, params, mid, goals, keys, cfg=red, encode=ENC)
    delta = np.asarray(only_red.x_cf) - 0.5
    assert np.abs(delta[..., 0]).max() > 1e-4
    np.testing.assert_allclose(delta[..., 1:], 0.0, atol=1e-6)  # green and blue untouched
    with pytest.raises(ValueError, match="form='residual'"):
        search.SearchConfig(edit_colours=((1.0, 0.0, 0.0),))


def test_p_unit_scales_the_predictor_term(setup):
    params, xs, goals, keys = setup
    a = _batch(setup, search.SearchConfig(steps=1))
    b = _batch(setup, search.SearchConfig(steps=1, p_unit=2.0))
    np.testing.assert_allclose(np.asarray(b.parts0.l_p), np.asarray(a.parts0.l_p) / 4,
                               rtol=1e-5)


def test_bfloat16_runs_the_networks_in_bfloat16_and_keeps_the_search_in_float32(setup):
    params, xs, goals, keys = setup
    low = search.SearchConfig(steps=40, lr=0.05, precision="bfloat16")
    parts = lambda c: jax.make_jaxpr(lambda z: search.loss_parts(  # noqa: E731
        DEC, C, P, params, xs[0], goals[0].reshape(-1), z, c)[0].l_cgen)(jnp.zeros(8))
    assert "bf16" in str(parts(low)) and "bf16" not in str(parts(CFG))
    out, ref = _batch(setup, low), _batch(setup)
    assert out.z.dtype == jnp.float32 and out.x_cf.dtype == jnp.float32
    assert np.all(np.asarray(out.parts.l_cgen) <= np.asarray(out.trace.l_cgen[:, 0]))
    # the same search to bfloat16's 8 bits: every loss within 1 % of float32's
    np.testing.assert_allclose(out.trace.l_cgen, ref.trace.l_cgen, rtol=0.01)
    assert not np.array_equal(np.asarray(out.z), np.asarray(ref.z))
