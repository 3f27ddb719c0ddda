"""The classification cGen experiment as one library call: pre-train, alternate, evaluate, save.

``run(task, cfg, key, out_dir)`` trains the generator G (an autoencoder pre-trained on the
original class) against the binary classifier C (pre-trained "target vs rest"), then evaluates
counterfactuals of held-out originals with an independent oracle and IM1/IM2 autoencoders that
cGen never sees, sweeps α, and writes ``results.json``, ``counterfactuals.npz`` and the figures.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import time
from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np

from cgen_jax import checkpoint, metrics, nets, plots, train
from cgen_jax.losses import check_weight


class ClassTask(NamedTuple):
    """A labelled image dataset and the counterfactual question asked of it.

    Images float32 [N, H, W, C] in [0, 1]; labels int32 [N] in ``range(num_classes)`` (the
    oracle's classes). cGen turns ``original``-class images into ``target``-class ones.
    """

    name: str
    train_x: np.ndarray
    train_y: np.ndarray
    val_x: np.ndarray
    val_y: np.ndarray
    original: int
    target: int
    num_classes: int
    class_names: tuple[str, ...]


@dataclasses.dataclass(frozen=True)
class Config:
    """Hyper-parameters of one classification experiment (presets in ``PRESETS``)."""

    arch: nets.ConvArch  # G, C and the IM autoencoders
    oracle_arch: nets.ConvArch  # the independent oracle (wider, separately initialised)
    batch_size: int = 64
    lr: float = 1e-3
    ae_epochs: int = 10  # G pre-training on the original class
    clf_epochs: int = 3  # C pre-training, target vs rest
    oracle_epochs: int = 3
    im_ae_epochs: int = 5  # AE_target, AE_original, AE_all for IM1 / IM2
    rounds: int = 4  # (generator epochs, classifier epochs) rounds
    g_epochs: int = 3  # generator epochs per round (C frozen)
    c_epochs: int = 1  # classifier epochs per round (G frozen)
    g_lr: float = 3e-5  # Adam step of G in the alternation (small: stay near the original)
    c_lr: float = 3e-5  # Adam step of C in the alternation (small: G keeps a gradient)
    alpha: float = 0.8
    sweep_alphas: tuple[float, ...] = (0.0, 0.2, 0.5, 0.8, 0.95)
    sweep_rounds: int = 4
    kind_g: str = "mse"  # d_g: "mse" (the paper) or "bce"
    kind_c: str = "mse"  # d_c: "mse" (the paper) or "bce"
    c_noise_std: float = 0.0  # Gaussian noise augmentation of C's pre-training images
    n_figure: int = 10
    max_eval: int | None = None  # cap on held-out originals evaluated (None = all)

    def __post_init__(self):
        check_weight("alpha", self.alpha)
        for a in self.sweep_alphas:
            check_weight("sweep alpha", a)
        for f in ("kind_g", "kind_c"):
            if getattr(self, f) not in ("mse", "bce"):
                raise ValueError(f"{f} must be 'mse' or 'bce', got {getattr(self, f)!r}")
        for f in ("batch_size", "ae_epochs", "clf_epochs", "oracle_epochs", "im_ae_epochs",
                  "rounds", "g_epochs", "c_epochs", "n_figure"):
            if getattr(self, f) < (1 if f in ("batch_size", "n_figure", "rounds") else 0):
                raise ValueError(f"{f} must be a positive integer, got {getattr(self, f)}")


# "quick": CPU-sized, with d_g = BCE (the paper's loss option), which keeps the original's
# strokes: with MSE for both distances the (1-α) = 0.2 weight of a per-pixel-mean d_g is too
# weak at α = 0.8 and G erases parts of the digit (the README reports both). "paper": the
# paper's losses (MSE both) and larger networks, for a GPU. "tiny": tests and smoke runs.
PRESETS: dict[str, dict[str, Config]] = {
    "mnist": {
        "quick": Config(nets.mnist_arch(16, 32), nets.mnist_arch(24, 32), ae_epochs=30,
                        clf_epochs=3, oracle_epochs=4, im_ae_epochs=5, rounds=6,
                        kind_g="bce", c_noise_std=0.3),
        "paper": Config(nets.mnist_arch(32, 64), nets.mnist_arch(32, 64), ae_epochs=60,
                        clf_epochs=10, oracle_epochs=10, im_ae_epochs=30, rounds=4,
                        sweep_alphas=(0.0, 0.1, 0.2, 0.4, 0.6, 0.8, 0.9, 0.95, 1.0),
                        c_noise_std=0.3),
        "tiny": Config(nets.mnist_arch(4, 8), nets.mnist_arch(4, 8), batch_size=32,
                       ae_epochs=1, clf_epochs=1, oracle_epochs=1, im_ae_epochs=1, rounds=1,
                       g_epochs=1, sweep_alphas=(0.2, 0.8), sweep_rounds=1, n_figure=4,
                       max_eval=32, kind_g="bce", c_noise_std=0.3),
    },
    "celeba": {
        "quick": Config(nets.rgb64_arch(8, 64), nets.rgb64_arch(16, 64), ae_epochs=6,
                        clf_epochs=3, oracle_epochs=4, im_ae_epochs=2, rounds=3, g_epochs=2,
                        sweep_alphas=(0.2, 0.8, 0.95), sweep_rounds=3, kind_g="bce",
                        c_noise_std=0.1),
        "paper": Config(nets.rgb64_arch(32, 128), nets.rgb64_arch(32, 128), ae_epochs=40,
                        clf_epochs=10, oracle_epochs=10, im_ae_epochs=20, rounds=6,
                        sweep_alphas=(0.0, 0.2, 0.5, 0.8, 0.9, 0.95, 1.0), sweep_rounds=6,
                        c_noise_std=0.1),
        "tiny": Config(nets.rgb64_arch(4, 8), nets.rgb64_arch(4, 8), batch_size=16,
                       ae_epochs=1, clf_epochs=1, oracle_epochs=1, im_ae_epochs=1, rounds=1,
                       g_epochs=1, sweep_alphas=(0.8,), sweep_rounds=1, n_figure=4,
                       max_eval=16, kind_g="bce"),
    },
}


def get_config(dataset: str, preset: str, **overrides) -> Config:
    """A preset with fields overridden (``alpha=...``); unknown names give a clear error."""
    try:
        cfg = PRESETS[dataset][preset]
    except KeyError:
        raise ValueError(f"unknown preset {dataset}/{preset}; choose one of "
                         f"{', '.join(PRESETS.get(dataset, {}))}") from None
    return dataclasses.replace(cfg, **{k: v for k, v in overrides.items() if v is not None})


def _evaluate(x, x_cf, task: ClassTask, oracle_predict, ae_predict) -> dict:
    """All metrics of counterfactuals ``x_cf`` of originals ``x`` (see ``cgen_jax.metrics``)."""
    rec_t, rec_o, rec_a = (ae_predict[k](x_cf) for k in ("target", "original", "all"))
    return {
        "validity": metrics.validity(oracle_predict(x_cf), task.target),
        "proximity_l1": metrics.proximity_l1(x, x_cf),
        "proximity_l2": metrics.proximity_l2(x, x_cf),
        "sparsity": metrics.sparsity(x, x_cf),
        "im1": metrics.im1(x_cf, rec_t, rec_o),
        "im2": metrics.im2(x_cf, rec_t, rec_a),
    }


def _write_json(path: Path, obj) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(obj, indent=2))
    os.replace(tmp, path)


def _check_task(task: ClassTask) -> None:
    for name in ("train_x", "val_x"):
        x = getattr(task, name)
        if x.ndim != 4 or not np.isfinite(x).all() or x.min() < 0 or x.max() > 1:
            raise ValueError(f"{task.name}: {name} must be finite NHWC images in [0, 1], got "
                             f"shape {x.shape}; rescale the data")
    for split, y in (("train", task.train_y), ("val", task.val_y)):
        for c in (task.original, task.target):
            if not np.any(y == c):
                raise ValueError(f"{task.name}: no {task.class_names[c]!r} images in the {split} "
                                 "split; check the labels or the class choice")


def run(task: ClassTask, cfg: Config, key: jax.Array, out_dir: str | os.PathLike, *,
        progress: bool = True, log=print) -> dict:
    """Run the classification cGen experiment and write its outputs to ``out_dir``.

    Writes ``results.json``, ``counterfactuals.npz`` (``originals``, ``counterfactuals``: float32
    [N, H, W, C] in [0, 1]), ``counterfactuals.png``, ``alpha_tradeoff.png`` and orbax
    checkpoints under ``checkpoints/``.

    Returns:
      the results dictionary written to ``results.json``.
    """
    _check_task(task)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    timings: dict[str, float] = {}
    keys = dict(zip(
        ("g_init", "c_init", "o_init", "im_init", "g_pre", "c_pre", "o_train", "im_train",
         "cgen", "sweep"), jax.random.split(key, 10)))

    x_orig = task.train_x[task.train_y == task.original]
    x_tgt = task.train_x[task.train_y == task.target]
    x_eval = task.val_x[task.val_y == task.original][: cfg.max_eval]
    is_target = (task.train_y == task.target).astype(np.int32)
    sample = task.train_x[:1]
    G = nets.Autoencoder(cfg.arch)
    C = nets.Classifier(cfg.arch, num_outputs=1)
    O = nets.Classifier(cfg.oracle_arch, num_outputs=task.num_classes, hidden=128)
    bs = cfg.batch_size

    def phase(name):
        log(f"[{task.name}] {name}")
        return time.perf_counter()

    t = phase(f"pre-training G as an autoencoder on {len(x_orig)} "
              f"'{task.class_names[task.original]}' images")
    g_state = train.create_autoencoder_state(G, keys["g_init"], x_orig, cfg.lr)
    g_state, g_hist = train.train_autoencoder(g_state, x_orig, keys["g_pre"],
                                              epochs=cfg.ae_epochs, batch_size=bs,
                                              desc="G pre-train", progress=progress)
    timings["pretrain_generator_s"] = time.perf_counter() - t

    t = phase("pre-training C: target vs rest")
    c_augment = train.gaussian_noise_augment(cfg.c_noise_std) if cfg.c_noise_std else None
    c_state = train.create_state(C, keys["c_init"], sample, cfg.lr)
    c_state, c_hist = train.train_classifier(c_state, task.train_x, is_target, keys["c_pre"],
                                             epochs=cfg.clf_epochs, batch_size=bs,
                                             num_classes=2, desc="C pre-train",
                                             progress=progress, augment=c_augment)
    timings["pretrain_classifier_s"] = time.perf_counter() - t

    t = phase("training the independent oracle and the IM1/IM2 autoencoders")
    o_state = train.create_state(O, keys["o_init"], sample, cfg.lr)
    o_state, o_hist = train.train_classifier(o_state, task.train_x, task.train_y,
                                             keys["o_train"], epochs=cfg.oracle_epochs,
                                             batch_size=bs, num_classes=task.num_classes,
                                             desc="oracle", progress=progress)
    o_apply = train.make_predict(O)
    oracle_labels = lambda x: np.asarray(train.predict_labels(o_apply(o_state.params, x)))  # noqa: E731
    val_pred = oracle_labels(task.val_x)
    per_class = [float(np.mean(val_pred[task.val_y == c] == c))
                 for c in range(task.num_classes) if np.any(task.val_y == c)]
    oracle_report = {"val_accuracy": float(np.mean(val_pred == task.val_y)),
                     "val_balanced_accuracy": float(np.mean(per_class)),
                     "train_history": o_hist}
    g_apply = train.make_predict(G)
    im_states = {}
    im_data = {"target": x_tgt, "original": x_orig, "all": task.train_x}
    for (name, data), k_init, k_train in zip(im_data.items(),
                                             jax.random.split(keys["im_init"], 3),
                                             jax.random.split(keys["im_train"], 3)):
        s = train.create_autoencoder_state(G, k_init, data, cfg.lr)
        s, _ = train.train_autoencoder(s, data, k_train, epochs=cfg.im_ae_epochs,
                                       batch_size=bs, desc=f"AE_{name}", progress=progress)
        im_states[name] = s.params
    ae_predict = {name: functools.partial(g_apply, p) for name, p in im_states.items()}
    timings["oracle_and_im_autoencoders_s"] = time.perf_counter() - t

    steps = train.make_cgen_steps(G, C, cfg.kind_g, cfg.kind_c)

    g_adv = train.with_new_optimizer(g_state, cfg.g_lr)
    c_adv = train.with_new_optimizer(c_state, cfg.c_lr)

    def fit(alpha, rounds, k):
        return train.train_cgen(steps, g_adv, c_adv, x_orig, x_tgt, k, rounds=rounds,
                                alpha=alpha, batch_size=bs, g_epochs=cfg.g_epochs,
                                c_epochs=cfg.c_epochs, progress=progress,
                                desc=f"cGen α={alpha:g}")

    t = phase(f"cGen alternation at α={cfg.alpha:g}, {cfg.rounds} rounds")
    g_final, c_final, cgen_hist = fit(cfg.alpha, cfg.rounds, keys["cgen"])
    timings["cgen_train_s"] = time.perf_counter() - t

    x_cf = g_apply(g_final.params, x_eval)
    result = _evaluate(x_eval, x_cf, task, oracle_labels, ae_predict)
    gen_fn = jax.jit(lambda x: G.apply({"params": g_final.params}, x))
    result["ms_per_counterfactual"] = metrics.ms_per_item(gen_fn, x_eval)
    identity = _evaluate(x_eval, x_eval, task, oracle_labels, ae_predict)
    identity["ms_per_counterfactual"] = 0.0
    pretrained = _evaluate(x_eval, g_apply(g_state.params, x_eval), task, oracle_labels,
                           ae_predict)

    t = phase(f"α sweep {cfg.sweep_alphas}, {cfg.sweep_rounds} rounds each")
    sweep = []
    for alpha, k in zip(cfg.sweep_alphas, jax.random.split(keys["sweep"], len(cfg.sweep_alphas))):
        gs, _, _ = fit(alpha, cfg.sweep_rounds, k)
        ev = _evaluate(x_eval, g_apply(gs.params, x_eval), task, oracle_labels, ae_predict)
        sweep.append({"alpha": float(alpha), **ev})
        log(f"  α={alpha:g}: validity {ev['validity']:.3f}, L2 {ev['proximity_l2']:.3f}")
    timings["alpha_sweep_s"] = time.perf_counter() - t

    results = {
        "task": task.name,
        "original_class": task.class_names[task.original],
        "target_class": task.class_names[task.target],
        **result,
        "n": int(len(x_eval)),
        "alpha": float(cfg.alpha),
        "identity_baseline": identity,
        "pretrained_autoencoder_baseline": pretrained,
        "reference_l2_random_original_target_pairs": metrics.mean_pairwise_l2(
            x_eval, task.val_x[task.val_y == task.target]),
        "oracle": oracle_report,
        "classifier_pretrain_history": c_hist,
        "generator_pretrain_loss": g_hist,
        "cgen_history": cgen_hist,
        "alpha_sweep": sweep,
        "alpha_sweep_rounds": cfg.sweep_rounds,
        "config": dataclasses.asdict(cfg),
        "n_train_original": int(len(x_orig)),
        "n_train_target": int(len(x_tgt)),
        "timings_s": timings,
        "device": str(jax.devices()[0].device_kind),
    }

    ckpt = out / "checkpoints"
    checkpoint.save(ckpt / "generator", g_final.params)
    checkpoint.save(ckpt / "classifier", c_final.params)
    checkpoint.save(ckpt / "oracle", o_state.params)
    for name, p in im_states.items():
        checkpoint.save(ckpt / f"ae_{name}", p)

    npz_tmp = out / f".counterfactuals.{os.getpid()}.tmp.npz"
    np.savez_compressed(npz_tmp, originals=x_eval.astype(np.float32),
                        counterfactuals=x_cf.astype(np.float32))
    os.replace(npz_tmp, out / "counterfactuals.npz")
    k = min(cfg.n_figure, len(x_eval))
    names = task.class_names
    captions = [f"oracle: {names[c]}" for c in oracle_labels(x_cf[:k])]
    plots.counterfactual_grid(
        x_eval[:k], x_cf[:k], out / "counterfactuals.png", captions=captions,
        title=f"{task.name}: {names[task.original]} → {names[task.target]}, α={cfg.alpha:g} "
              f"(validity {result['validity']:.2f})")
    plots.alpha_tradeoff(sweep, out / "alpha_tradeoff.png",
                         title=f"{task.name}: validity vs proximity ({cfg.sweep_rounds} rounds)")
    _write_json(out / "results.json", results)
    log(f"[{task.name}] validity {result['validity']:.3f} (identity "
        f"{identity['validity']:.3f}), L2 {result['proximity_l2']:.3f} (random pairs "
        f"{results['reference_l2_random_original_target_pairs']:.3f}); wrote {out}")
    return results


def mnist_task(data, original: int = 0, target: int = 8) -> ClassTask:
    """The paper's MNIST question (0 -> 8 by default) from a ``cgen_jax.data.MNIST``."""
    return ClassTask("mnist", data.train_x, data.train_y, data.val_x, data.val_y, original,
                     target, 10, tuple(str(d) for d in range(10)))


def celeba_task(data) -> ClassTask:
    """No-attribute -> attribute (e.g. no glasses -> glasses) from a ``cgen_jax.data.CelebA``;
    the official validation partition is held out for evaluation."""
    a = data.attribute
    return ClassTask(f"celeba-{a.lower()}", data.train_x, data.train_y, data.val_x, data.val_y,
                     0, 1, 2, (f"no {a}", a))
