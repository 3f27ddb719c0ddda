"""One MNIST trial of the game alone: G's pre-trained autoencoder, both oracles and the IM
autoencoders are loaded from an earlier run of the same seed and the same pre-training settings
(its ``checkpoints/``), C is pre-trained again (22 s), and the run goes on as
``classification.run``. On this CPU that saves the 33 of 40 minutes the pre-training takes.

    python docs/results/mnist_code_prior_trials/cached_trial.py NAME FROM_DIR 'EXTRA JSON'

writes $TRIAL_ROOT/NAME. EXTRA as for ``celeba_game_size_trials/trial.py`` (with "seed"); only
game settings (α, t, prices, rounds) may differ from FROM_DIR's run. The loaded G's encoder
and decoder are the frozen ones of FROM_DIR's generator; its shift is re-initialised from the
seed's key, as a fresh run's is (pre-training leaves the shift untouched).
"""
import dataclasses, functools, json, os, sys

import numpy as np

from cgen_jax import checkpoint, nets, train
from cgen_jax.io import to_jsonable
from cgen_jax.pipelines import classification as c

name, src, extra = sys.argv[1], sys.argv[2], json.loads(sys.argv[3])
seed = int(extra.pop("seed", 0))
saved = json.load(open(os.path.join(src, "results.json")))
assert saved["seed"] == seed, f"{src} ran seed {saved['seed']}, not {seed}"


def arch(v):
    a = nets.mnist_arch(v[1], v[2]) if v[0] == "mnist" else nets.rgb_arch(v[0], v[1], v[2])
    return dataclasses.replace(a, conv=v[3]) if len(v) > 3 else a


for k in ("arch", "oracle_arch", "clf_arch"):
    if k in extra:
        extra[k] = arch(extra[k])
for k in ("alpha_select", "sweep_alphas", "edit_scales"):
    if k in extra:
        extra[k] = tuple(extra[k])
cfg = c.get_config("mnist", "improved", **extra)
mine = to_jsonable(dataclasses.asdict(cfg))
for f in ("arch", "oracle_arch", "clf_arch", "ae_epochs", "oracle_epochs", "oracle2_epochs",
          "oracle2_widths", "im_ae_epochs", "im_ae_steps", "lr", "batch_size",
          "g_pretrain_data", "clf_epochs", "c_noise_std", "c_shift_px", "generator"):
    assert mine.get(f) == saved["config"].get(f), (f, mine.get(f), saved["config"].get(f))
print(cfg, flush=True)
ckpt = os.path.join(src, "checkpoints")


def _load(n, like):
    return checkpoint.restore(os.path.join(ckpt, n), like=like)


def cached_pretrain(task, cfg, G, ae_method, keys, stages, progress):
    g_state, _, c_state, c_hist, class_params = ORIG_PRETRAIN(
        task, dataclasses.replace(cfg, ae_epochs=0), G, ae_method, keys, stages, progress)
    p = dict(g_state.params)
    loaded = _load("generator", p)
    p["encoder"], p["decoder"] = loaded["encoder"], loaded["decoder"]
    return (g_state.replace(params=p), saved["generator_pretrain_loss"], c_state, c_hist,
            class_params)


def cached_judges(task, cfg, keys, progress):
    oracle = nets.Classifier(cfg.oracle_arch, num_outputs=task.num_classes, hidden=128)
    resnet = nets.ResNetClassifier(cfg.arch.image_shape, cfg.oracle2_widths, task.num_classes,
                                   cfg.oracle2_stem_stride, cfg.oracle2_norm)
    G = nets.Autoencoder(cfg.arch)
    x1 = task.train_x[:1]
    like = {"oracle": train.create_state(oracle, keys["o_init"], x1, cfg.lr).params,
            "oracle2": train.create_state(resnet, keys["o2_init"], x1, cfg.lr).params}
    ae_like = train.create_autoencoder_state(G, keys["im_init"], x1, cfg.lr).params
    params = {n: _load(n, like[n]) for n in like}
    params |= {f"ae_{n}": _load(f"ae_{n}", ae_like) for n in ("target", "original", "all")}

    def labels_of(module, p):
        predict = train.make_predict(module)
        return lambda x: np.asarray(train.predict_labels(predict(p, x)))

    g_predict, g_encode = train.make_predict(G), train.make_predict(G, method="encode")
    autoencoders = {n: functools.partial(g_predict, params[f"ae_{n}"])
                    for n in ("target", "original", "all")}
    return c.Judges(labels_of(oracle, params["oracle"]), labels_of(resnet, params["oracle2"]),
                    autoencoders, functools.partial(g_encode, params["ae_all"]),
                    {**saved["oracle"], "loaded_from": src}, params)


ORIG_PRETRAIN = c._pretrain
c._pretrain, c._train_judges = cached_pretrain, cached_judges
c.run(cfg, os.path.join(os.environ.get("TRIAL_ROOT", "/tmp"), name), seed=seed, progress=False)
