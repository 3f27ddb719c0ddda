"""The classification cGen experiment: pre-train, alternate, evaluate, sweep α, save.

``run(cfg, out_dir, *, seed)`` loads the task the config names (MNIST digits or a CelebA
attribute; or takes ``task=``), trains the generator G (an autoencoder pre-trained on the
original class) against the binary classifier C (pre-trained "target vs rest") with the cGen
engine (``cgen_jax.cgen``), then evaluates counterfactuals of held-out originals with an
independent oracle and IM1/IM2 autoencoders that cGen never sees, sweeps α, and writes
``results.json``, ``counterfactuals.npz``, the figures and the checkpoints.
"""

from __future__ import annotations

import dataclasses
import functools
import os
from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np

from cgen_jax import cgen, checkpoint, losses, metrics, nets, plots, train
from cgen_jax.io import write_json, write_npz
from cgen_jax.losses import check_weight
from cgen_jax.pipelines.common import Stages, device_kind, pick


class ClassTask(NamedTuple):
    """A labelled image dataset and the counterfactual question asked of it.

    Images [N, H, W, C], float32 in [0, 1] or uint8; labels int32 [N] in ``range(num_classes)``
    (the oracle's classes). cGen turns ``original``-class images into ``target``-class ones.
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
    dataset: str = "mnist"  # "mnist" or "celeba"
    original: int = 0  # MNIST: the original digit
    target: int = 8  # MNIST: the target digit
    attribute: str = "Eyeglasses"  # CelebA: the attribute to add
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
        if self.dataset not in ("mnist", "celeba"):
            raise ValueError(f"dataset must be 'mnist' or 'celeba', got {self.dataset!r}")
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
        "quick": Config(nets.rgb64_arch(8, 64), nets.rgb64_arch(16, 64), "celeba", ae_epochs=6,
                        clf_epochs=3, oracle_epochs=4, im_ae_epochs=2, rounds=3, g_epochs=2,
                        sweep_alphas=(0.2, 0.8, 0.95), sweep_rounds=3, kind_g="bce",
                        c_noise_std=0.1),
        "paper": Config(nets.rgb64_arch(32, 128), nets.rgb64_arch(32, 128), "celeba",
                        ae_epochs=40,
                        clf_epochs=10, oracle_epochs=10, im_ae_epochs=20, rounds=6,
                        sweep_alphas=(0.0, 0.2, 0.5, 0.8, 0.9, 0.95, 1.0), sweep_rounds=6,
                        c_noise_std=0.1),
        "tiny": Config(nets.rgb64_arch(4, 8), nets.rgb64_arch(4, 8), "celeba", batch_size=16,
                       ae_epochs=1, clf_epochs=1, oracle_epochs=1, im_ae_epochs=1, rounds=1,
                       g_epochs=1, sweep_alphas=(0.8,), sweep_rounds=1, n_figure=4,
                       max_eval=16, kind_g="bce"),
    },
}



def get_config(dataset: str, preset: str, **overrides) -> Config:
    """A preset of ``dataset`` with fields overridden (``alpha=...``); unknown names give a
    one-line error."""
    if dataset not in PRESETS:
        raise ValueError(f"unknown dataset {dataset!r}; choose one of {', '.join(PRESETS)}")
    return pick(PRESETS[dataset], preset, **overrides)


# ----------------------------------------------------------------------------- tasks


def mnist_task(data, original: int = 0, target: int = 8) -> ClassTask:
    """The paper's MNIST question (0 -> 8 by default) from a ``cgen_jax.data.MNIST``."""
    for name, d in (("original", original), ("target", target)):
        if d not in range(10):
            raise ValueError(f"{name} digit must be 0..9, got {d}")
    if original == target:
        raise ValueError(f"original and target digits are both {original}; choose two digits")
    return ClassTask("mnist", data.train_x, data.train_y, data.val_x, data.val_y, original,
                     target, 10, tuple(str(d) for d in range(10)))


def celeba_task(data) -> ClassTask:
    """No-attribute -> attribute (e.g. no glasses -> glasses) from a ``cgen_jax.data.CelebA``;
    the official validation partition is held out for evaluation."""
    a = data.attribute
    return ClassTask(f"celeba-{a.lower()}", data.train_x, data.train_y, data.val_x, data.val_y,
                     0, 1, 2, (f"no {a}", a))


def load_task(cfg: Config, data_dir=None, *, seed: int = 0, download: bool = True,
              progress: bool = True) -> ClassTask:
    """The task ``cfg`` names, from ``data_dir`` (else ``$CGEN_DATA_DIR``, then the cache)."""
    from cgen_jax.data import load_celeba, load_mnist

    if cfg.dataset == "mnist":
        return mnist_task(load_mnist(data_dir, download=download, seed=seed), cfg.original,
                          cfg.target)
    return celeba_task(load_celeba(data_dir, attribute=cfg.attribute,
                                   image_size=cfg.arch.image_shape[0], progress=progress))


def _check_task(task: ClassTask, cfg: Config) -> None:
    for name in ("train_x", "val_x"):
        x = getattr(task, name)
        ok = x.ndim == 4 and (x.dtype == np.uint8 or (np.isfinite(x).all() and x.min() >= 0
                                                      and x.max() <= 1))
        if not ok:
            raise ValueError(f"{task.name}: {name} must be finite NHWC images in [0, 1] (or "
                             f"uint8), got shape {x.shape}; rescale the data")
        if tuple(x.shape[1:]) != tuple(cfg.arch.image_shape):
            raise ValueError(f"{task.name}: {name} images are {x.shape[1:]}, the config's nets "
                             f"take {cfg.arch.image_shape}; resize or pick another preset")
    for split, y in (("train", task.train_y), ("val", task.val_y)):
        for c in (task.original, task.target):
            if not np.any(y == c):
                raise ValueError(f"{task.name}: no {task.class_names[c]!r} images in the {split} "
                                 "split; check the labels or the class choice")


# ----------------------------------------------------------------------------- stages


class Judges(NamedTuple):
    """What evaluates counterfactuals and is never seen by cGen: the oracle's labels and the
    IM1/IM2 autoencoders (target class, original class, all data)."""

    oracle_labels: object  # (x [N, ...]) -> int labels [N]
    autoencoders: dict  # name -> (x [N, ...]) -> reconstruction [N, ...]
    oracle_report: dict
    params: dict  # checkpoint name -> params


def _train_judges(task: ClassTask, cfg: Config, keys: dict, progress: bool) -> Judges:
    oracle = nets.Classifier(cfg.oracle_arch, num_outputs=task.num_classes, hidden=128)
    o_state = train.create_state(oracle, keys["o_init"], task.train_x[:1], cfg.lr)
    o_state, o_hist = train.train_classifier(
        o_state, task.train_x, task.train_y, keys["o_train"], epochs=cfg.oracle_epochs,
        batch_size=cfg.batch_size, num_classes=task.num_classes, desc="oracle",
        progress=progress)
    o_apply = train.make_predict(oracle)

    def oracle_labels(x):
        return np.asarray(train.predict_labels(o_apply(o_state.params, x)))

    val_pred = oracle_labels(task.val_x)
    per_class = [float(np.mean(val_pred[task.val_y == c] == c))
                 for c in range(task.num_classes) if np.any(task.val_y == c)]
    report = {"val_accuracy": float(np.mean(val_pred == task.val_y)),
              "val_balanced_accuracy": float(np.mean(per_class)), "train_history": o_hist}
    G = nets.Autoencoder(cfg.arch)
    g_predict = train.make_predict(G)
    data = {"target": task.train_x[task.train_y == task.target],
            "original": task.train_x[task.train_y == task.original], "all": task.train_x}
    params = {"oracle": o_state.params}
    autoencoders = {}
    for (name, x), k_init, k_train in zip(data.items(), jax.random.split(keys["im_init"], 3),
                                          jax.random.split(keys["im_train"], 3)):
        s = train.create_autoencoder_state(G, k_init, x, cfg.lr)
        s, _ = train.train_autoencoder(s, x, k_train, epochs=cfg.im_ae_epochs,
                                       batch_size=cfg.batch_size, desc=f"AE_{name}",
                                       progress=progress)
        params[f"ae_{name}"] = s.params
        autoencoders[name] = functools.partial(g_predict, s.params)
    return Judges(oracle_labels, autoencoders, report, params)


def _pretrain(task: ClassTask, cfg: Config, keys: dict, stages: Stages, G, C, progress: bool):
    """G as an autoencoder of the original class; C as a target-vs-rest classifier."""
    x_orig, bs = task.train_x[task.train_y == task.original], cfg.batch_size
    with stages("pretrain_generator", f"pre-training G as an autoencoder on {len(x_orig)} "
                f"'{task.class_names[task.original]}' images"):
        g_state = train.create_autoencoder_state(G, keys["g_init"], x_orig, cfg.lr)
        g_state, g_hist = train.train_autoencoder(g_state, x_orig, keys["g_pre"],
                                                  epochs=cfg.ae_epochs, batch_size=bs,
                                                  desc="G pre-train", progress=progress)
    with stages("pretrain_classifier", "pre-training C: target vs rest"):
        c_state = train.create_state(C, keys["c_init"], task.train_x[:1], cfg.lr)
        c_state, c_hist = train.train_classifier(
            c_state, task.train_x, (task.train_y == task.target).astype(np.int32),
            keys["c_pre"], epochs=cfg.clf_epochs, batch_size=bs, num_classes=2,
            noise_std=cfg.c_noise_std, desc="C pre-train", progress=progress)
    return g_state, g_hist, c_state, c_hist


def _evaluate(x, x_cf, target: int, judges: Judges) -> dict:
    """All metrics of counterfactuals ``x_cf`` of originals ``x`` (see ``cgen_jax.metrics``)."""
    x, x_cf = np.asarray(x, np.float32), np.asarray(x_cf, np.float32)
    rec_t, rec_o, rec_a = (judges.autoencoders[k](x_cf) for k in ("target", "original", "all"))
    return {
        "validity": metrics.validity(judges.oracle_labels(x_cf), target),
        "proximity_l1": metrics.proximity_l1(x, x_cf),
        "proximity_l2": metrics.proximity_l2(x, x_cf),
        "sparsity": metrics.sparsity(x, x_cf),
        "im1": metrics.im1(x_cf, rec_t, rec_o),
        "im2": metrics.im2(x_cf, rec_t, rec_a),
    }


def _as_float01(x) -> np.ndarray:
    x = np.asarray(x)
    return x.astype(np.float32) / 255.0 if x.dtype == np.uint8 else x.astype(np.float32)


# ----------------------------------------------------------------------------- run


def run(cfg: Config, out_dir: str | os.PathLike, *, seed: int = 0, task: ClassTask | None = None,
        data_dir=None, download: bool = True, progress: bool = True, log=print) -> dict:
    """Run the classification cGen experiment and write its outputs to ``out_dir``.

    Args:
      cfg: from ``get_config`` / ``PRESETS``.
      seed: the run's one PRNG seed (also the MNIST t10k split's).
      task: the data and question; by default loaded as ``cfg`` names (``load_task``).

    Writes ``results.json`` (last, so a crash leaves none), ``counterfactuals.npz``
    (``originals``, ``counterfactuals``: float32 [N, H, W, C] in [0, 1]),
    ``counterfactuals.png``, ``alpha_tradeoff.png`` and orbax checkpoints under
    ``checkpoints/``.

    Returns:
      the results dictionary written to ``results.json``.
    """
    task = task or load_task(cfg, data_dir, seed=seed, download=download, progress=progress)
    _check_task(task, cfg)
    out = Path(out_dir)
    stages = Stages(task.name, log)
    keys = dict(zip(("g_init", "c_init", "o_init", "im_init", "g_pre", "c_pre", "o_train",
                     "im_train", "cgen", "sweep"), jax.random.split(jax.random.key(seed), 10)))
    x_orig, x_tgt = (task.train_x[task.train_y == c] for c in (task.original, task.target))
    x_eval = _as_float01(task.val_x[task.val_y == task.original][: cfg.max_eval])
    G, C = nets.Autoencoder(cfg.arch), nets.Classifier(cfg.arch, num_outputs=1)
    bs, names = cfg.batch_size, task.class_names

    g_state, g_hist, c_state, c_hist = _pretrain(task, cfg, keys, stages, G, C, progress)
    with stages("oracle_and_im_autoencoders",
                "training the independent oracle and the IM1/IM2 autoencoders"):
        judges = _train_judges(task, cfg, keys, progress)

    steps = cgen.make_cgen_steps(nets.apply_fn(G), nets.apply_fn(C), kind_g=cfg.kind_g,
                                 kind_c=cfg.kind_c)
    g_adv = train.with_new_optimizer(g_state, cfg.g_lr)
    c_adv = train.with_new_optimizer(c_state, cfg.c_lr)

    def alternate(alpha, rounds, key):
        return cgen.train_cgen(steps, g_adv, c_adv, x_orig, x_tgt, key, rounds=rounds,
                               weights=losses.classification_weights(alpha), batch_size=bs,
                               g_epochs=cfg.g_epochs, c_epochs=cfg.c_epochs, progress=progress,
                               desc=f"cGen α={alpha:g}")

    g_predict = train.make_predict(G)
    with stages("cgen_train", f"cGen alternation at α={cfg.alpha:g}, {cfg.rounds} rounds"):
        g_final, c_final, cgen_hist = alternate(cfg.alpha, cfg.rounds, keys["cgen"])
    x_cf = g_predict(g_final.params, x_eval)
    result = _evaluate(x_eval, x_cf, task.target, judges)
    result["ms_per_counterfactual"] = metrics.ms_per_item(
        functools.partial(train.jit_apply, G, g_final.params), x_eval)
    baselines = {
        "identity_baseline": _evaluate(x_eval, x_eval, task.target, judges),
        "pretrained_autoencoder_baseline": _evaluate(
            x_eval, g_predict(g_state.params, x_eval), task.target, judges)}

    with stages("alpha_sweep", f"α sweep {cfg.sweep_alphas}, {cfg.sweep_rounds} rounds each"):
        sweep = [_sweep_point(alpha, alternate(alpha, cfg.sweep_rounds, k)[0], x_eval, g_predict,
                              task.target, judges, log)
                 for alpha, k in zip(cfg.sweep_alphas,
                                     jax.random.split(keys["sweep"], len(cfg.sweep_alphas)))]

    results = {
        "task": task.name, "original_class": names[task.original],
        "target_class": names[task.target], **result, "n": int(len(x_eval)),
        "alpha": float(cfg.alpha), **baselines,
        "reference_l2_random_original_target_pairs": metrics.mean_pairwise_l2(
            x_eval, _as_float01(task.val_x[task.val_y == task.target])),
        "oracle": judges.oracle_report, "classifier_pretrain_history": c_hist,
        "generator_pretrain_loss": g_hist, "cgen_history": cgen_hist, "alpha_sweep": sweep,
        "alpha_sweep_rounds": cfg.sweep_rounds, "config": dataclasses.asdict(cfg), "seed": seed,
        "n_train_original": int(len(x_orig)), "n_train_target": int(len(x_tgt)),
        "timings_s": stages.timings_s, "device": device_kind(),
    }
    _write_outputs(out, cfg, task, results, x_eval, x_cf, judges,
                   {"generator": g_final.params, "classifier": c_final.params})
    log(f"[{task.name}] validity {result['validity']:.3f}, L2 {result['proximity_l2']:.3f} "
        f"(random pairs {results['reference_l2_random_original_target_pairs']:.3f}); "
        f"wrote {out}")
    return results


def _sweep_point(alpha, g_state, x_eval, g_predict, target, judges, log) -> dict:
    ev = _evaluate(x_eval, g_predict(g_state.params, x_eval), target, judges)
    log(f"  α={alpha:g}: validity {ev['validity']:.3f}, L2 {ev['proximity_l2']:.3f}")
    return {"alpha": float(alpha), **ev}


def _write_outputs(out: Path, cfg: Config, task: ClassTask, results: dict, x_eval, x_cf,
                   judges: Judges, params: dict) -> None:
    """Checkpoints, arrays and figures first, ``results.json`` last (each file atomic)."""
    for name, p in {**params, **judges.params}.items():
        checkpoint.save(out / "checkpoints" / name, p)
    write_npz(out / "counterfactuals.npz", originals=x_eval.astype(np.float32),
              counterfactuals=x_cf.astype(np.float32))
    k = min(cfg.n_figure, len(x_eval))
    names = task.class_names
    captions = [f"oracle: {names[c]}" for c in judges.oracle_labels(x_cf[:k])]
    plots.counterfactual_grid(
        x_eval[:k], x_cf[:k], out / "counterfactuals.png", captions=captions,
        title=f"{task.name}: {names[task.original]} → {names[task.target]}, α={cfg.alpha:g} "
              f"(validity {results['validity']:.2f})")
    plots.alpha_tradeoff(results["alpha_sweep"], out / "alpha_tradeoff.png",
                         title=f"{task.name}: validity vs proximity ({cfg.sweep_rounds} rounds)")
    write_json(out / "results.json", results)
