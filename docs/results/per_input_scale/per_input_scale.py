"""Post-hoc: the latent shift's factor t chosen per input, the smallest of a grid at which the
explained classifier C calls the counterfactual the target, against the run's one t.

    python docs/results/per_input_scale/per_input_scale.py RUN_DIR [t ...]

RUN_DIR is a finished classification run with its ``checkpoints/`` (the generator, both oracles,
the IM autoencoders). C is pre-trained again from the run's seed (deterministic on one machine,
as ``mnist_code_prior_trials/cached_trial.py`` shows); the run's trained G is applied at each t
of the grid (default: the run's ``edit_scales``, else 1) to the validation and report originals.
Prints the scores of the run's t, and of the per-input rule at C thresholds 0.5 and 0.9, by
``classification._evaluate`` (the oracles and the autoencoders never see the rule).
"""
import dataclasses, functools, json, os, sys

import jax
import numpy as np

from cgen_jax import checkpoint, nets, train
from cgen_jax.pipelines import classification as c

src = sys.argv[1]
saved = json.load(open(os.path.join(src, "results.json")))
raw = dict(saved["config"])


def arch(d):
    return None if d is None else nets.ConvArch(**{k: tuple(v) if isinstance(v, list) else v
                                                   for k, v in d.items()})


for k in ("arch", "oracle_arch", "clf_arch"):
    raw[k] = arch(raw[k])
fields = {f.name for f in dataclasses.fields(c.Config)}
raw = {k: tuple(v) if isinstance(v, list) else v for k, v in raw.items() if k in fields}
cfg = c.Config(**raw)
seed = saved["seed"]
grid = tuple(float(t) for t in sys.argv[2:]) or cfg.edit_scales or (1.0,)
t_run = saved.get("edit_scale", 1.0)

task = c.load_task(cfg, None, seed=seed, progress=False)
if cfg.max_train is not None:
    task = task._replace(train_x=task.train_x[: cfg.max_train],
                         train_y=task.train_y[: cfg.max_train])
keys = c.run_keys(seed)
ck = os.path.join(src, "checkpoints")
x1 = task.train_x[:1]

# The judges, loaded (as cached_trial.py's).
oracle = nets.Classifier(cfg.oracle_arch, num_outputs=task.num_classes, hidden=128)
resnet = nets.ResNetClassifier(cfg.arch.image_shape, cfg.oracle2_widths, task.num_classes,
                               cfg.oracle2_stem_stride, cfg.oracle2_norm)
AE = nets.Autoencoder(cfg.arch)
params = {"oracle": checkpoint.restore(os.path.join(ck, "oracle"), like=train.create_state(
              oracle, keys["o_init"], x1, cfg.lr).params),
          "oracle2": checkpoint.restore(os.path.join(ck, "oracle2"), like=train.create_state(
              resnet, keys["o2_init"], x1, cfg.lr).params)}
ae_like = train.create_autoencoder_state(AE, keys["im_init"], x1, cfg.lr).params
for n in ("target", "original", "all"):
    params[f"ae_{n}"] = checkpoint.restore(os.path.join(ck, f"ae_{n}"), like=ae_like)


def labels_of(module, p):
    predict = train.make_predict(module)
    return lambda x: np.asarray(train.predict_labels(predict(p, x)))


ae_predict = train.make_predict(AE)
judges = c.Judges(labels_of(oracle, params["oracle"]), labels_of(resnet, params["oracle2"]),
                  {n: functools.partial(ae_predict, params[f"ae_{n}"])
                   for n in ("target", "original", "all")},
                  functools.partial(train.make_predict(AE, method="encode"), params["ae_all"]),
                  {}, params)

# G as trained, and C (the model the counterfactuals explain) pre-trained again.
G, ae_method = c._generator(cfg)
g_like = train.create_autoencoder_state(G, keys["g_init"], x1, cfg.lr).params
g_params = checkpoint.restore(os.path.join(ck, "generator"), like=g_like)
c_state, _ = c._pretrain_classifier(task, cfg, keys["c_init"], keys["c_pre"], False)
c_prob = train.make_predict(nets.Classifier(cfg.c_arch, num_outputs=1))
g0 = train.make_predict(G)
# G₀, the pre-trained G: the trained encoder and decoder (frozen in the game) with the shift as
# initialised, the reference of the residuals (as in classification._run).
g0_params = {**g_params, "shift": g_like["shift"]}


def scores(x):
    x_cf = {t: np.asarray(train.make_predict(G.clone(edit_scale=t))(g_params, x)) for t in grid}
    p = {t: np.asarray(jax.nn.sigmoid(c_prob(c_state.params, x_cf[t])))[:, 0] for t in grid}
    return x_cf, p


def per_input(x_cf, p, thr):
    stack = np.stack([x_cf[t] for t in grid])  # [T, N, ...]
    ok = np.stack([p[t] >= thr for t in grid])  # [T, N]
    first = np.where(ok.any(0), ok.argmax(0), len(grid) - 1)
    return stack[first, np.arange(stack.shape[1])], np.asarray(grid)[first], ok.any(0)


keep = ("validity", "validity_oracle2", "validity_both", "identity_retrieval_pixel",
        "identity_retrieval_latent", "residual_universality", "residual_universality_core",
        "transplant_validity", "diversity", "proximity_l2", "stroke_kept", "collapsed")
print(f"{src}: seed {seed}, α {saved['alpha']}, the run's t {t_run}, grid {grid}", flush=True)
out = {"run": src, "seed": seed, "alpha": saved["alpha"], "t_run": t_run, "grid": grid}
for split in ("val", "test"):
    x = c._to_numpy_float(c._report_originals(task, cfg, split=split))
    x_g0 = np.asarray(g0(g0_params, x))
    x_cf, p = scores(x)
    rows = {}
    for t in grid:
        rows[f"t={t:g}"] = (c._evaluate(x, x_cf[t], x_g0, task.target, judges),
                            float(np.mean(p[t] >= 0.5)))
    for thr in (0.5, 0.9, 0.99):
        xs, ts, flipped = per_input(x_cf, p, thr)
        ev = c._evaluate(x, xs, x_g0, task.target, judges)
        ev["t_mean"], ev["t_share"] = float(ts.mean()), {f"{t:g}": float(np.mean(ts == t))
                                                          for t in grid}
        rows[f"per-input, C ≥ {thr}"] = (ev, float(flipped.mean()))
    out[split] = {k: {**{m: v[0].get(m) for m in keep + ("t_mean", "t_share")}, "c_flipped": v[1]}
                  for k, v in rows.items()}
    print(f"-- {split} (n {len(x)})")
    for k, (ev, cf) in rows.items():
        print(f"  {k:>18}: both {ev['validity_both']:.3f} (CNN {ev['validity']:.3f}, ResNet "
              f"{ev['validity_oracle2']:.3f}), retrieval {ev['identity_retrieval_pixel']:.2f} / "
              f"{ev['identity_retrieval_latent']:.2f}, universality "
              f"{ev['residual_universality']:.3f} (core {ev['residual_universality_core']:.2f}), "
              f"transplant {ev['transplant_validity']:.2f}, L2 {ev['proximity_l2']:.2f}, C flipped "
              f"{cf:.2f}" + (f", t mean {ev['t_mean']:.3f}" if "t_mean" in ev else "")
              + f", collapsed {ev['collapsed']}", flush=True)
name = os.path.basename(os.path.normpath(src))
os.makedirs(os.environ.get("PIS_OUT", "/tmp/pis"), exist_ok=True)
with open(os.path.join(os.environ.get("PIS_OUT", "/tmp/pis"), f"{name}.json"), "w") as f:
    json.dump(out, f, indent=1, default=float)
