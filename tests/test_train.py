"""The training loop `fit` and the trainers built on it."""

import os

import jax
import jax.numpy as jnp
import numpy as np
import optax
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


def _linear_problem(key, n=96):
    """y = x @ w_true: a least-squares problem whose optimum is known."""
    k1, k2 = jax.random.split(key)
    x = np.asarray(jax.random.normal(k1, (n, 3)))
    w_true = np.array([1.0, -2.0, 0.5], np.float32)
    return x, x @ w_true, w_true


@jax.jit
def _lsq_step(state, batch):
    def loss_fn(p):
        return jnp.mean((batch["x"] @ p["w"] - batch["y"]) ** 2)

    loss, g = jax.value_and_grad(loss_fn)(state.params)
    return state.apply_gradients(grads=g), {"loss": loss, "n": jnp.float32(len(batch["x"]))}


def test_fit_converges_and_reports_device_means(key):
    x, y, w_true = _linear_problem(key)
    state = train.new_state(None, {"w": jnp.zeros(3)}, tx=optax.sgd(0.2))
    seen = []
    state, hist = train.fit(_lsq_step, state, {"x": x, "y": y}, key, epochs=20, batch_size=32,
                            on_epoch=lambda e, s: seen.append(e) or {"w0": float(s.params["w"][0])},
                            progress=False)
    assert [r["epoch"] for r in hist] == list(range(1, 21)) and seen == list(range(1, 21))
    assert hist[-1]["loss"] < 1e-3 < hist[0]["loss"]
    assert hist[-1]["n"] == 32.0 and isinstance(hist[0]["loss"], float)
    np.testing.assert_allclose(np.asarray(state.params["w"]), w_true, atol=0.02)
    assert int(state.step) == 20 * 3  # 96 // 32 batches an epoch, last partial dropped
    assert _lsq_step._cache_size() == 1


def test_fit_same_key_same_result_and_step_keys_differ(key):
    x, y, _ = _linear_problem(key)
    keys_seen = []

    def step(state, batch, k):
        keys_seen.append(np.asarray(jax.random.key_data(k)).tobytes())
        return _lsq_step(state, batch)

    runs = []
    for _ in range(2):
        keys_seen.clear()
        st, hist = train.fit(step, train.new_state(None, {"w": jnp.zeros(3)}, 0.1),
                             {"x": x, "y": y}, key, epochs=2, batch_size=16, step_key=True,
                             progress=False)
        runs.append((np.asarray(st.params["w"]), hist, list(keys_seen)))
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    assert runs[0][1] == runs[1][1]
    assert len(set(runs[0][2])) == len(runs[0][2]) == 12  # a fresh key every step


def test_fit_rejects_misaligned_data(key):
    with pytest.raises(ValueError, match="differ in length"):
        train.fit(_lsq_step, None, {"x": np.zeros((4, 3)), "y": np.zeros(5)}, key, epochs=1,
                  batch_size=2, progress=False)
    with pytest.raises(ValueError, match="empty dataset"):
        train.fit(_lsq_step, None, {"x": np.zeros((0, 3))}, key, epochs=1, batch_size=2,
                  progress=False)


def test_fit_accepts_device_arrays_and_uint8(key, toy_images):
    x, _ = toy_images
    x8 = (x * 255 + 0.5).astype(np.uint8)
    s0 = train.create_autoencoder_state(nets.Autoencoder(ARCH), key, x, 3e-3)
    s_host, h_host = train.fit(train.ae_step, s0, {"x": x8}, key, epochs=2, batch_size=16,
                               progress=False)
    _, h_dev = train.fit(train.ae_step, s0, {"x": jnp.asarray(x8)}, key, epochs=2,
                             batch_size=16, progress=False)
    np.testing.assert_allclose(h_host[-1]["loss"], h_dev[-1]["loss"], rtol=1e-5)
    # uint8 and float inputs of the same images train alike (to the 1/255 quantisation).
    _, h_f = train.fit(train.ae_step, s0, {"x": np.round(x * 255) / 255}, key, epochs=2,
                         batch_size=16, progress=False)
    np.testing.assert_allclose(h_host[-1]["loss"], h_f[-1]["loss"], rtol=1e-3)


def test_autoencoder_training_lowers_loss(key, toy_images):
    x, _ = toy_images
    state = train.create_autoencoder_state(nets.Autoencoder(ARCH), key, x, 3e-3)
    state, hist = train.train_autoencoder(state, x, key, epochs=8, batch_size=16,
                                          progress=False)
    assert hist[-1] < 0.5 * hist[0]


def test_vae_training_lowers_loss_and_reports_parts(key, toy_images):
    x, _ = toy_images
    k1, k2 = jax.random.split(key)
    state = train.create_state(nets.VAE(ARCH), k1, x[:1], 3e-3, k2)
    state, hist = train.train_autoencoder(state, x, key, epochs=6, batch_size=16,
                                          progress=False, vae=True)
    assert hist[-1] < hist[0]
    _, m = train.vae_step(state, {"x": x[:16]}, k2, beta_kl=0.5)
    np.testing.assert_allclose(float(m["loss"]), float(m["recon"] + 0.5 * m["kl"]), rtol=1e-5)


def test_classifier_learns_and_balances(key, toy_images):
    a, b = toy_images
    x = np.concatenate([a, b[:16]])  # imbalanced 64 : 16
    y = np.concatenate([np.zeros(64, np.int32), np.ones(16, np.int32)])
    w = train.class_weights(y, 2)
    np.testing.assert_allclose([w[y == 0].sum(), w[y == 1].sum()], [40.0, 40.0])
    state = train.create_state(nets.Classifier(ARCH), key, x[:1], 3e-3)
    state, hist = train.train_classifier(state, x, y, key, epochs=5, batch_size=16,
                                         num_classes=2, noise_std=0.1, progress=False)
    assert hist[-1]["loss"] < hist[0]["loss"]
    logits = nets.Classifier(ARCH).apply({"params": state.params}, x)
    assert np.mean(np.asarray(train.predict_labels(logits)) == y) > 0.95


def test_classifier_loss_weights_match_optax():
    logits = jnp.array([[2.0], [-1.0], [0.5]])
    y = jnp.array([1, 0, 0])
    per = optax.sigmoid_binary_cross_entropy(logits[:, 0], y.astype(jnp.float32))
    w = jnp.array([1.0, 2.0, 0.0])
    np.testing.assert_allclose(train.classifier_loss(logits, y, w), (per[0] + 2 * per[1]) / 3,
                               rtol=1e-6)
    np.testing.assert_allclose(train.classifier_loss(logits, y), per.mean(), rtol=1e-6)


def test_make_predict_matches_apply_pads_and_compiles_once(key, toy_images):
    a, _ = toy_images
    G = nets.Autoencoder(ARCH)
    params = G.init(key, a[:1])["params"]
    pred = train.make_predict(G, batch_size=24)
    out = pred(params, a[:50])  # 24 + 24 + 2 (padded)
    np.testing.assert_allclose(out, G.apply({"params": params}, a[:50]), atol=1e-5)
    n = train.jit_apply._cache_size()
    params2 = jax.tree.map(lambda p: p + 0.01, params)
    train.make_predict(nets.Autoencoder(ARCH), batch_size=24)(params2, a[:30])  # equal module
    assert train.jit_apply._cache_size() == n  # new params, new wrapper: no new compilation


def test_fresh_states_share_one_compilation(key, toy_images):
    """A new state of an equal module with the same step size (a new run, an α sweep's fresh
    optimiser) reuses the compiled step: the optimiser is cached per step size."""
    x, _ = toy_images
    s1 = train.create_autoencoder_state(nets.Autoencoder(ARCH), key, x, 1e-3)
    train.fit(train.ae_step, s1, {"x": x}, key, epochs=1, batch_size=16, progress=False)
    n = train.ae_step._cache_size()
    s2 = train.create_autoencoder_state(nets.Autoencoder(ARCH), jax.random.key(1), x, 1e-3)
    for s in (s2, train.with_new_optimizer(s2, 1e-3)):
        train.fit(train.ae_step, s, {"x": x}, key, epochs=1, batch_size=16, progress=False)
    assert train.ae_step._cache_size() == n
    with pytest.raises(ValueError, match="no inputs"):
        train.make_predict(nets.Autoencoder(ARCH))(s1.params, x[:0])


_RECIPE = '''
import functools, os, signal, sys
import jax, numpy as np
from cgen_jax import nets, train
from cgen_jax.pipelines.common import cached

out, kill_at = sys.argv[1], int(sys.argv[2])
x = np.random.default_rng(0).random((96, 16, 16, 1), np.float32)
arch = nets.ConvArch((16, 16, 1), (4, 8), (2, 2), 4)

def die(epoch, state):
    with open(os.path.join(out, "epochs.log"), "a") as f:
        f.write(f"{epoch}\\n")
    if epoch == kill_at:
        os.kill(os.getpid(), signal.SIGKILL)  # as a crashed or pre-empted run: no clean-up
    return {}

def recipe():
    ae = nets.Autoencoder(arch)
    s = train.create_autoencoder_state(ae, jax.random.key(0), x, 1e-3)
    s, losses = train.train_autoencoder(s, x, jax.random.key(1), epochs=3, batch_size=16,
                                        progress=False)
    v = train.create_autoencoder_state(nets.VAE(arch), jax.random.key(2), x, 1e-3,
                                       jax.random.key(4))
    v, hist = train.fit(functools.partial(train.vae_step, beta_kl=1.0), v, {"x": x},
                        jax.random.key(3), epochs=4, batch_size=16, step_key=True,
                        on_epoch=die, progress=False)
    return {"ae": s.params, "vae": v.params}, {"ae_loss": losses, "vae": hist}

cached(os.path.join(out, "model"), {"recipe": 1}, recipe)
'''


@pytest.mark.slow
def test_killed_training_resumes_to_the_same_parameters(tmp_path):
    """SIGKILL in the second of two fits (after its 2nd epoch's checkpoint, before its 3rd),
    start again with the same command: the same final params, bit for bit, and the same
    report as a run never stopped."""
    import json
    import subprocess
    import sys

    from cgen_jax import checkpoint

    script = tmp_path / "recipe.py"
    script.write_text(_RECIPE)
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    run = lambda d, k: subprocess.run([sys.executable, str(script), str(tmp_path / d), str(k)],  # noqa: E731
                                      env=env, capture_output=True, text=True, timeout=600)
    r = run("whole", 0)
    assert r.returncode == 0, r.stderr[-2000:]
    r = run("killed", 3)
    assert r.returncode == -9, (r.returncode, r.stderr[-2000:])
    partial = tmp_path / "killed" / "model.partial"
    assert sorted(p.name for p in partial.iterdir() if p.is_dir()) == ["fit_0", "fit_1"]
    assert not (tmp_path / "killed" / "model").exists()
    log = tmp_path / "killed" / "epochs.log"
    assert log.read_text().split() == ["1", "2", "3"]
    log.unlink()
    r = run("killed", 0)  # the same command again
    assert r.returncode == 0, r.stderr[-2000:]
    # It went on from the last checkpoint: the first fit ran no epoch, the second 3 and 4 only.
    assert log.read_text().split() == ["3", "4"]
    assert not partial.exists()
    a, b = checkpoint.restore(tmp_path / "whole" / "model"), checkpoint.restore(
        tmp_path / "killed" / "model")
    for u, v in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(u), np.asarray(v))
    ra = json.loads((tmp_path / "whole" / "model.json").read_text())
    rb = json.loads((tmp_path / "killed" / "model.json").read_text())
    assert ra == rb


def test_the_test_run_has_no_persistent_compilation_cache():
    """conftest leaves JAX's persistent cache off: shared by the xdist workers, it went with four
    worker segfaults in full runs on jaxlib 0.10.2 (three while compiling an entry to write, one
    while deserialising one)."""
    assert not jax.config.jax_compilation_cache_dir


def test_cached_result_is_read_back_for_the_same_spec_only(tmp_path):
    import jax.numpy as jnp

    from cgen_jax.pipelines import common
    a = {"w": jnp.arange(3.0), "k": jax.random.key(0)}
    d = common.digest(a)
    assert d == common.digest({"w": np.arange(3.0, dtype=np.float32), "k": jax.random.key(0)})
    assert d != common.digest({"w": jnp.arange(3.0), "k": jax.random.key(1)})
    assert d != common.digest({"w": jnp.arange(3.0).astype(jnp.float16), "k": jax.random.key(0)})
    assert len(common.source_digest()) == 64
    calls = []

    def compute():
        calls.append(1)
        return {"x": np.arange(len(calls))}
    path = tmp_path / "sweeps" / "r.pkl"
    v, reused = common.cached_result(path, {"inputs": d}, compute)
    assert not reused and calls == [1]
    v2, reused = common.cached_result(path, {"inputs": d}, compute)
    assert reused and calls == [1] and np.array_equal(v2["x"], v["x"])
    _, reused = common.cached_result(path, {"inputs": d + "0"}, compute)  # another spec
    assert not reused and calls == [1, 1]
    path.write_bytes(b"truncated")
    _, reused = common.cached_result(path, {"inputs": d}, compute)
    assert not reused and len(calls) == 3
