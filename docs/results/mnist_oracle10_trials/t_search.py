"""Prototype: per-input step t along G's latent shift, chosen by the frozen C only."""
# usage: TRIAL_ROOT=/tmp/cpu python THIS NAME SEED, after run_trial.sh has run NAME
import sys, json, dataclasses, numpy as np, jax, jax.numpy as jnp
from cgen_jax import nets, checkpoint, metrics
from cgen_jax.pipelines import classification as c
name, seed = sys.argv[1], int(sys.argv[2])
import os
out = os.path.join(os.environ.get("TRIAL_ROOT", "/tmp/cpu"), name)  # a trial run by run_trial.sh (checkpoints kept there)
r = json.load(open(f"{out}/results.json"))
S = dict(alpha_select=(0.7, 0.75, 0.8), sweep_alphas=(), ae_epochs=30, oracle_epochs=10, oracle2_epochs=10)
cfg = c.get_config("mnist", "improved", arch=dataclasses.replace(nets.mnist_arch(32, 64), conv="matmul"), clf_arch=nets.mnist_arch(16, 32), **S)
for k in ("class_loss", "class_margin", "oracle_epochs", "oracle2_epochs"):
    cfg = dataclasses.replace(cfg, **{k: r["config"][k]})
task = c.load_task(cfg, seed=seed)
keys = c.run_keys(seed)
c_state, _ = c._pretrain_classifier(task, cfg, keys["c_init"], keys["c_pre"], False)
C = nets.Classifier(cfg.c_arch, num_outputs=1)
G = nets.LatentShiftGenerator(cfg.arch)
w = lambda p: p if "params" in p else {"params": p}
gp = w(checkpoint.restore(f"{out}/checkpoints/generator"))
op = w(checkpoint.restore(f"{out}/checkpoints/oracle")); o2p = w(checkpoint.restore(f"{out}/checkpoints/oracle2"))
O = nets.Classifier(cfg.oracle_arch, num_outputs=10, hidden=128)
O2 = nets.ResNetClassifier(cfg.arch.image_shape, cfg.oracle2_widths, 10, cfg.oracle2_stem_stride, cfg.oracle2_norm)
def step(m, x, t):
    z = m.encoder(x); d = m.shift(z)
    return jnp.clip(x + m.decoder(z + t[:, None] * d) - m.decoder(z), 0, 1)
edit = jax.jit(lambda p, x, t: G.apply(p, x, t, method=step))
pc = jax.jit(lambda x: jax.nn.sigmoid(C.apply(w(c_state.params), x)[:, 0]))
lab = jax.jit(lambda x: (jnp.argmax(O.apply(op, x), -1), jnp.argmax(O2.apply(o2p, x), -1)))
def split(s):
    x, y = (task.test_x, task.test_y) if s == "test" else (task.val_x, task.val_y)
    return np.asarray(c._to_numpy_float(x[y == 0]))
ts = np.round(np.arange(0.25, 2.51, 0.125), 3)
for s in ("val", "test"):
    x = split(s); n = len(x)
    X = np.stack([np.asarray(edit(gp, x, np.full(n, t, np.float32))) for t in ts])  # [T,N,...]
    P = np.stack([np.asarray(pc(xx)) for xx in X])
    def ev(xcf, tag):
        l1, l2 = (np.asarray(a) for a in lab(xcf))
        print(s, tag, "both %.3f cnn %.3f res %.3f ret %.3f univ %.3f L2 %.2f" % (
            np.mean((l1 == 8) & (l2 == 8)), np.mean(l1 == 8), np.mean(l2 == 8), metrics.identity_retrieval(x, xcf),
            metrics.residual_universality(xcf, x), metrics.proximity_l2(x, xcf)), flush=True)
    [ev(X[list(ts).index(tt)], f"t={tt}") for tt in (1.0, 1.125, 1.25, 1.5)]
    for pstar in (0.99, 0.995, 0.999, 0.9999):
        ok = P >= pstar
        idx = np.where(ok.any(0), ok.argmax(0), len(ts) - 1)
        xcf = X[idx, np.arange(n)]
        ev(xcf, f"p*={pstar} (mean t {ts[idx].mean():.2f}, C-valid {ok.any(0).mean():.2f})")
