"""The arm regression cGen experiment (the paper's PR2 reaching task, in MJX).

``run(cfg, out_dir, *, seed)`` generates arm scenes, labels them with the classical vision
controller, trains its CNN surrogate P, pre-trains the autoencoder generator G on scene images,
then trains G against a real-vs-generated critic C (from scratch) with P frozen, on
``α·L_g + β·L_c + γ·L_p(P(x'), 0)`` (the cGen engine, ``cgen_jax.cgen``), one generator epoch
then one critic epoch. Held-out failing scenes are turned into counterfactuals, passed through
the pre-trained autoencoder to remove noise (the paper's denoising step), and verified without
trusting P (``cgen_jax.scenes.arm.verify``): the classical controller on the image, then the
image parsed into objects, matched to the original's, rebuilt in MJX and executed.

Writes ``results.json`` (last), ``counterfactuals.npz``, ``counterfactuals.png`` and orbax
checkpoints; the surrogate and the pre-trained G are reused from ``checkpoints/`` when a run of
the same settings left them there.
"""

from __future__ import annotations

import collections
import dataclasses
import functools
import os
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from cgen_jax import cgen, checkpoint, losses, metrics, nets, plots, train
from cgen_jax.control import predictors as pr
from cgen_jax.data.common import as_float
from cgen_jax.io import write_json, write_npz
from cgen_jax.losses import check_weight
from cgen_jax.pipelines.common import (Stages, cached, device_kind, finished_results, pick,
                                       provenance, resumable, run_record)
from cgen_jax.scenes import datasets as ds
from cgen_jax.scenes.arm import verify
from cgen_jax.scenes.arm import controller as classical
from cgen_jax.scenes.arm import sim as am


@dataclasses.dataclass(frozen=True)
class Config:
    """Hyper-parameters of the arm regression cGen (presets in ``PRESETS``)."""

    arch: nets.ConvArch  # G (an autoencoder) and the critic's trunk
    surrogate: pr.PredictorConfig
    n_scenes: int = 16384  # generated, half of them with a chain that reaches the target
    val_fraction: float = 0.2  # held out: the surrogate's validation and the evaluated scenes
    n_eval: int = 256  # held-out failing scenes turned into counterfactuals
    batch_size: int = 64
    lr: float = 1e-3  # G's pre-training
    ae_epochs: int = 4
    rounds: int = 4  # (generator epoch, critic epoch) rounds, as the paper alternates
    g_epochs: int = 1
    c_epochs: int = 1
    g_lr: float = 1e-3
    c_lr: float = 1e-3
    alpha: float = 0.8  # L_g
    beta: float = 0.1  # L_c, the critic
    gamma: float = 0.1  # L_p, the surrogate to t_r = 0
    kind_g: str = "mse"  # d_g: "mse" (the paper), "bce" or "l1+l2"
    kind_c: str = "mse"  # d_c of G's critic term: "mse" (the paper), "bce", "hinge"
    critic_loss: str = "bce"  # the critic's own loss: "bce" (the paper) or "hinge"
    r1_gamma: float = 0.0
    # G: "autoencoder" (the paper: x' = G(x)), "masked_residual" (x' = (1-m)·x + m·y) or
    # "cubes" (arm.CubeInsertionGenerator: whole cubes drawn over x by the scene's renderer;
    # nothing to pre-train or denoise).
    generator: str = "autoencoder"
    n_slots: int = 3  # generator "cubes": the most cubes one counterfactual adds
    # generator "cubes": how a slot's presence (on / off) learns. "straight_through": the
    # slope of the soft mask; "local_expectation": the exact loss difference with the slot on
    # and off (``cgen.make_cgen_steps(alternatives=...)``; n_slots more passes of P and the
    # critic a step), which also sees what losing a cube costs where P is flat.
    presence_grad: str = "straight_through"
    denoise: bool = True  # the reported counterfactual is D(G(x)), as in the paper
    # L_p averages P over x' and its copies shifted by this many pixels left, right, up and
    # down (0: P(x') alone): an edit must lower P wherever it sits within P's own training
    # augmentation, which a pixel pattern tuned to one alignment does not.
    p_shift_px: int = 0
    p_unit_m: float = 1.0  # L_p = d_p(P(x') / p_unit_m, 0): 1.0 prices metres (the paper)
    max_train_failing: int | None = None  # cap on the failing training scenes G learns from
    verify_max_cubes: int = 8  # cubes a rebuilt scene may hold (the sampler draws at most 5)
    match_m: float = 0.045  # a parsed cube within this of an original one is that cube
    move_m: float = 0.02  # ... and moved if displaced more (one pixel is 1.4 cm)
    n_figure: int = 8

    def __post_init__(self):
        for name in ("alpha", "beta", "gamma"):
            check_weight(name, getattr(self, name))
        for f, ok in (("kind_g", ("mse", "bce", "l1+l2")), ("kind_c", ("mse", "bce", "hinge")),
                      ("critic_loss", ("bce", "hinge")),
                      ("generator", ("autoencoder", "masked_residual", "cubes")),
                      ("presence_grad", ("straight_through", "local_expectation"))):
            if getattr(self, f) not in ok:
                raise ValueError(f"{f} must be one of {', '.join(ok)}; got {getattr(self, f)!r}")
        if not 0 < self.val_fraction < 1:
            raise ValueError(f"val_fraction must be in (0, 1), got {self.val_fraction}")
        if self.presence_grad != "straight_through" and self.generator != "cubes":
            raise ValueError(f"presence_grad {self.presence_grad!r} is for generator 'cubes' "
                             f"(slots drawn or not), not {self.generator!r}")
        if self.generator == "cubes" and self.denoise:
            raise ValueError("generator 'cubes' draws rendered cubes, there is no autoencoder "
                             "to denoise with: set denoise=False")
        if not self.p_unit_m > 0:
            raise ValueError(f"p_unit_m must be positive, got {self.p_unit_m}")
        if self.p_shift_px < 0:
            raise ValueError(f"p_shift_px must be >= 0, got {self.p_shift_px}")
        for f in ("n_scenes", "n_eval", "batch_size", "rounds", "verify_max_cubes"):
            if getattr(self, f) < 1:
                raise ValueError(f"{f} must be a positive integer, got {getattr(self, f)}")


def _surrogate(width: int, epochs: int) -> pr.PredictorConfig:
    return pr.PredictorConfig(nets.rgb64_arch(width), out_dim=1, hidden=(128,), epochs=epochs,
                              shift_px=2, target_scale=0.3, lr_schedule="cosine")


# What the CPU default adds to the paper's game, each measured (docs/LOG.md at d6bda9f, arm trials):
# whole rendered cubes as the edit (the paper's autoencoder G and the masked residual fool
# the surrogate with faint patterns that either vanish in the denoising pass or are not
# cubes), L1 + L2 proximity, L_p over x' and four views shifted by 2 px, in units of 0.3 m
# (in metres, γ·L_p is too small beside the critic term for G to add anything), and a slow
# critic (Adam 3e-5: at 1e-3 it spots the added cubes within two rounds and G removes them).
IMPROVED = dict(generator="cubes", kind_g="l1+l2", p_shift_px=2, p_unit_m=0.3, denoise=False,
                c_lr=3e-5)
# The paper's game as far as it is given: autoencoder G, MSE both, BCE critic from scratch,
# (α, β, γ) = (0.8, 0.1, 0.1), one generator epoch then one critic epoch, Adam 1e-3, the
# counterfactual passed through the pre-trained autoencoder.
PAPER = dict(generator="autoencoder", kind_g="mse", kind_c="mse", critic_loss="bce",
             g_lr=1e-3, c_lr=1e-3, g_epochs=1, c_epochs=1, denoise=True)

PRESETS = {
    "quick": Config(nets.rgb64_arch(8, 64), _surrogate(16, 12), **IMPROVED),
    "paper": Config(nets.rgb64_arch(8, 64), _surrogate(16, 12), **PAPER),
    # The CPU default's game at a GPU's size, the presences learning by their exact loss
    # difference: with the straight-through slope G switched every cube off within a round on
    # seeds 0 and 1 (docs/results/arm_gpu_seeds).
    "gpu": Config(nets.rgb64_arch(32, 128), _surrogate(32, 30), n_scenes=24576, n_eval=1024,
                  rounds=8, batch_size=128, **IMPROVED, presence_grad="local_expectation"),
    "tiny": Config(nets.rgb64_arch(4, 8), _surrogate(4, 1), n_scenes=256, n_eval=8,
                   batch_size=16, ae_epochs=1, rounds=1, n_figure=4),
}


def get_config(preset: str, **overrides) -> Config:
    return pick(PRESETS, preset, **overrides)


# ----------------------------------------------------------------------------- stages


def make_scenes(key: jax.Array, n: int, scene: am.ArmScene, progress: bool = True) -> dict:
    """``n`` rendered arm scenes (half reachable) with the hop rule's verdict and the classical
    controller's output on each image (``label``: metres, 0 = target reached, NaN where it saw
    no start or target)."""
    arrays, _ = ds.arm_scenes(scene, key, n, batch_size=min(n, 512), simulate=False,
                              progress=progress)
    cfg = scene.cfg
    arrays["label"] = classical.batch_classical(arrays["images"], cfg.delta_m,
                                                cfg.table_half_m)["outcome"].astype(np.float32)
    return arrays


def _train_surrogate(cfg: Config, key, x_tr, y_tr, x_va, y_va, progress: bool):
    state, hist = pr.train_predictor(cfg.surrogate, key, x_tr, y_tr[:, None], x_val=x_va,
                                     y_val=y_va[:, None], desc="surrogate P", progress=progress)
    return state.params, {"history": hist}


def _surrogate_report(cfg: Config, p_params, x_va, y_va, delta_m: float) -> dict:
    pred = pr.make_predict_fn(cfg.surrogate)(p_params, x_va)[:, 0]
    ok = (pred < delta_m / 2) == (y_va == 0)
    return {"val_mae_m": float(np.abs(pred - y_va).mean()), "val_success_accuracy": float(
        ok.mean()), "success_threshold_m": delta_m / 2, "n_val": int(len(y_va))}


def _generator(cfg: Config, arm_cfg: am.ArmConfig | None = None):
    """G and the method pre-training fits as an autoencoder (also the denoiser D); for
    "cubes" (nothing to pre-train) the method is None too and ``cfg.denoise`` is False."""
    if cfg.generator == "cubes":
        return am.CubeInsertionGenerator(cfg.arch, arm_cfg or am.ArmConfig(), cfg.n_slots), None
    if cfg.generator == "masked_residual":
        return nets.MaskedResidualGenerator(cfg.arch), "propose"
    return nets.Autoencoder(cfg.arch), None


def cgen_steps(cfg: Config, G, C, p_apply) -> cgen.CGenSteps:
    """The game's steps for generator ``G``, critic ``C`` and the surrogate ``p_apply``: the
    cube slots' presences learn by their local expectation where ``cfg.presence_grad`` says."""
    alternatives = (nets.apply_fn(G, "alternatives")
                    if cfg.presence_grad == "local_expectation" else None)
    return cgen.make_cgen_steps(nets.apply_fn(G), nets.apply_fn(C), p_apply, kind_g=cfg.kind_g,
                                kind_c=cfg.kind_c, critic=cfg.critic_loss,
                                r1_gamma=cfg.r1_gamma, alternatives=alternatives)


def _pretrain_generator(cfg: Config, G, ae_method, key, x, progress: bool):
    k_init, k_train = jax.random.split(key)
    state = train.create_autoencoder_state(G, k_init, x, cfg.lr)
    state = state.replace(apply_fn=train.VariablesApply(G, ae_method))
    state, hist = train.train_autoencoder(state, x, k_train, epochs=cfg.ae_epochs,
                                          batch_size=cfg.batch_size, desc="G pre-train",
                                          progress=progress)
    return state.params, {"loss": hist}


@dataclasses.dataclass(frozen=True)
class _ShiftAveraged:
    """``apply(params, x)`` averaged over ``x`` and its four copies rolled by ``shift`` pixels
    along each image axis."""

    apply: object
    shift: int

    def __call__(self, params, x):
        s = self.shift
        views = [x] + [jnp.roll(x, d, axis=a) for a in (-3, -2) for d in (-s, s)]
        return jnp.mean(jnp.stack([self.apply(params, v) for v in views]), axis=0)


def _loss_parts(steps: cgen.CGenSteps, weights, g_params, c_params, p_params, x) -> dict:
    """The engine's loss parts of the counterfactuals of ``x`` (goal t_r = 0), means over
    ``x`` in chunks of 256."""
    rows, sizes = [], []
    for i in range(0, len(x), 256):
        chunk = x[i:i + 256]
        rows.append(jax.device_get(steps.parts(
            g_params, {"x": chunk, "t_r": np.zeros((len(chunk), 1), np.float32)},
            c_params=c_params, p_params=p_params, weights=weights)))
        sizes.append(len(chunk))
    return {k: float(np.average([r[k] for r in rows], weights=sizes)) for k in rows[0]}


def _summary(v: dict, surrogate_ok: np.ndarray) -> dict:
    """Rates, means and histograms of one ``scenes.arm.verify.verify_arm`` result."""
    n = len(v["mjx_success"])
    out = {"n": int(n), "mjx_success_rate": float(v["mjx_success"].mean()),
           "classical_success_rate": float(np.mean(v["classical_outcome"] == 0)),
           "surrogate_success_rate": float(surrogate_ok.mean()),
           "realisable_rate": float(v["realisable"].mean()),
           "failed_at_added_object": int(v["failed_at_added"].sum()),
           "faint_objects_mean": float(v["faint"].mean()),
           "unrealisable_reasons": dict(collections.Counter(r for r in v["reasons"] if r))}
    for f in ("added", "moved", "removed"):
        out[f"objects_{f}"] = {"mean": float(v[f].mean()), "histogram": {
            str(k): int(c) for k, c in sorted(collections.Counter(v[f].tolist()).items())}}
    won = collections.Counter(
        (int(a), int(m), int(r)) for a, m, r, ok in
        zip(v["added"], v["moved"], v["removed"], v["mjx_success"]) if ok)
    out["modifications_of_successes"] = [
        {"added": a, "moved": m, "removed": r, "count": c} for (a, m, r), c in won.most_common(5)]
    return out


def _edit_metrics(x, x_cf) -> dict:
    """Proximity and the collapse measures of the classification experiments, with the
    original itself as the reference of the edits Δ = x' - x."""
    res = {"proximity_l1": metrics.proximity_l1(x, x_cf),
           "residual_universality": metrics.residual_universality(x_cf, x),
           "residual_universality_core": metrics.core_universality(x_cf, x),
           "identity_retrieval_pixel": metrics.identity_retrieval(x, x_cf),
           "diversity": metrics.diversity(x, x_cf)}
    res["collapsed"] = metrics.collapsed(res["residual_universality"],
                                         res["identity_retrieval_pixel"], res["diversity"])
    return res


# ----------------------------------------------------------------------------- run


# run reads top to bottom as the experiment's stages (each a helper call under one timer).
def run(cfg: Config, out_dir: str | os.PathLike, *, seed: int = 0, progress: bool = True,
        log=print) -> dict:
    """`_run` with every training outside the checkpoint cache (the alternation) checkpointed
    each epoch under ``out_dir/resume`` (removed when the run completes): a run killed at any
    point resumes there when started again."""
    with resumable(Path(out_dir) / "resume", {"cfg": cfg, "seed": seed}):
        return _run(cfg, out_dir, seed=seed, progress=progress, log=log)


def _start_generator(cfg: Config, scene, G, ae_method, key, x_train, sample, ckpt: Path,
                     stages, *, seed: int, progress: bool):
    """G's starting params, a report of how they were made, and the denoiser (the pre-trained
    autoencoder, or None): the cube generator starts as the identity (initialised on
    ``sample``) with neither; the autoencoder forms are pre-trained on ``x_train`` (cached
    under ``ckpt``)."""
    if cfg.generator == "cubes":
        return G.init(key, as_float(sample))["params"], {"pretrained": False}, None
    with stages("pretrain_generator", f"pre-training G as an autoencoder on {len(x_train)} "
                "scenes"):
        g0_params, g0_report = cached(
            ckpt / "generator_pretrained",
            {"arch": cfg.arch, "generator": cfg.generator, "ae_epochs": cfg.ae_epochs,
             "lr": cfg.lr, "batch_size": cfg.batch_size, "n_scenes": cfg.n_scenes,
             "seed": seed, "val_fraction": cfg.val_fraction, "scene": scene.cfg},
            lambda: _pretrain_generator(cfg, G, ae_method, key, x_train, progress))
    return g0_params, g0_report, functools.partial(train.make_predict(G, method=ae_method),
                                                   g0_params)


def _verify_all(cfg: Config, vscene, key, x_eval, x_raw, x_cf, denoise, says, p_params,
                thr: float):
    """The MJX verdicts: on the reported counterfactuals ``x_cf`` (and, when they are
    denoised, on G's raw output ``x_raw``), on the originals (the identity) and on the
    autoencoder's reconstructions. Returns ``(x_cf's verify_arm result, its summary, the raw
    output's summary, the baselines' summaries)``."""
    def check(x, k):
        v = verify.verify_arm(vscene, k, x_eval, x, match_m=cfg.match_m, move_m=cfg.move_m)
        return v, {**_summary(v, says(p_params, x)[:, 0] < thr), **_edit_metrics(x_eval, x)}

    k_cf, k_raw, k_id, k_ae = jax.random.split(key, 4)
    v, result = check(x_cf, k_cf)
    before = check(x_raw, k_raw)[1] if cfg.denoise else result  # x_raw is x_cf
    baselines = {"identity_baseline": check(x_eval, k_id)[1]}
    if denoise is not None:
        baselines["autoencoder_baseline"] = check(denoise(x_eval), k_ae)[1]
    return v, result, before, baselines


# _run is 92 lines: the arm experiment's stages top to bottom (data, controller, surrogate, G,
# the game, verification), each under one Stages timer.
def _run(cfg: Config, out_dir: str | os.PathLike, *, seed: int = 0, progress: bool = True,
         log=print) -> dict:
    """Run the arm regression cGen experiment and write its outputs to ``out_dir``.

    Returns the results dictionary written to ``results.json``: ``n_failing``,
    ``classical_success_rate``, ``mjx_success_rate`` (the verdict that counts),
    ``objects_added`` / ``objects_moved`` / ``objects_removed`` (mean and histogram),
    ``proximity_l1``, the loss parts, ``ms_per_counterfactual``, the same before denoising and
    for the baselines, the surrogate's accuracy and the alternation's history.
    """
    out = Path(out_dir)
    t_start = time.perf_counter()
    stages = Stages("arm", log)
    scene = am.ArmScene()
    vscene = am.ArmScene(dataclasses.replace(scene.cfg, max_cubes=cfg.verify_max_cubes))
    keys = dict(zip(("scenes", "split", "surrogate", "g_pre", "critic", "cgen", "verify"),
                    jax.random.split(jax.random.key(seed), 7)))
    with stages("scenes", f"{cfg.n_scenes} arm scenes, labelled by the classical controller"):
        data = make_scenes(keys["scenes"], cfg.n_scenes, scene, progress)
    perm = np.asarray(jax.random.permutation(keys["split"], cfg.n_scenes))
    n_val = max(1, int(round(cfg.n_scenes * cfg.val_fraction)))
    tr, va = np.sort(perm[n_val:]), np.sort(perm[:n_val])
    seen = np.isfinite(data["label"])
    tr_s, va_s = tr[seen[tr]], va[seen[va]]
    images, label = data["images"], data["label"]
    ckpt = out / "checkpoints"
    with stages("surrogate", f"surrogate P of the classical controller on {len(tr_s)} scenes"):
        p_params, p_report = cached(
            ckpt / "surrogate", {"cfg": cfg.surrogate, "n_scenes": cfg.n_scenes, "seed": seed,
                                 "val_fraction": cfg.val_fraction, "scene": scene.cfg},
            lambda: _train_surrogate(cfg, keys["surrogate"], images[tr_s], label[tr_s],
                                     images[va_s], label[va_s], progress))
        p_report.update(_surrogate_report(cfg, p_params, images[va_s], label[va_s],
                                          scene.cfg.delta_m))
    G, ae_method = _generator(cfg, scene.cfg)
    g0_params, g0_report, denoise = _start_generator(cfg, scene, G, ae_method, keys["g_pre"],
                                                     images[tr], images[:1], ckpt, stages,
                                                     seed=seed, progress=progress)
    # Failing: the hop rule and the classical controller both say the target is not reached.
    failing = seen & ~data["reached_target"] & (label > 0)
    x_orig = images[tr[failing[tr]]][: cfg.max_train_failing]
    eval_idx = va[failing[va]][: cfg.n_eval]
    x_eval = np.asarray(as_float(images[eval_idx]))
    C = nets.Classifier(cfg.arch, num_outputs=1)
    # P in units of p_unit_m (pr.apply_fn's scale is target_scale: metres).
    p_apply = nets.apply_fn(pr.module(cfg.surrogate),
                            scale=cfg.surrogate.target_scale / cfg.p_unit_m)
    if cfg.p_shift_px:
        p_apply = _ShiftAveraged(p_apply, cfg.p_shift_px)
    steps = cgen_steps(cfg, G, C, p_apply)
    g_state = train.new_state(train.VariablesApply(G), g0_params, cfg.g_lr)
    c_state = train.create_state(C, keys["critic"], images[:1], cfg.c_lr)
    weights = losses.regression_weights(cfg.alpha, cfg.beta, cfg.gamma)
    with stages("cgen_train", f"cGen on {len(x_orig)} failing scenes, {cfg.rounds} rounds"):
        g_state, c_state, hist = cgen.train_cgen(
            steps, g_state, c_state, x_orig, images[tr], keys["cgen"], rounds=cfg.rounds,
            weights=weights, batch_size=cfg.batch_size, g_epochs=cfg.g_epochs,
            c_epochs=cfg.c_epochs, p_params=p_params, t_r=np.zeros((len(x_orig), 1)),
            progress=progress, desc="arm cGen")
    with stages("counterfactuals", f"counterfactuals of {len(x_eval)} held-out failing scenes"):
        predict = functools.partial(train.make_predict(G), g_state.params)

        def counterfactual(x):  # what is reported: G(x), denoised as cfg says
            return denoise(predict(x)) if cfg.denoise else predict(x)

        x_raw = predict(x_eval)
        x_cf = denoise(x_raw) if cfg.denoise else x_raw
        ms = metrics.ms_per_item(counterfactual, x_eval)
        parts = _loss_parts(steps, weights, g_state.params, c_state.params, p_params, x_eval)
    says = pr.make_predict_fn(cfg.surrogate)
    thr = scene.cfg.delta_m / 2

    with stages("verify", "verifying in MJX: parse, match, rebuild, execute"):
        v, result, before, baselines = _verify_all(cfg, vscene, keys["verify"], x_eval, x_raw,
                                                   x_cf, denoise, says, p_params, thr)
    results = {
        "n_failing": int(len(x_eval)), **result, "loss_parts": parts,
        "ms_per_counterfactual": ms, "before_denoising": before, **baselines,
        "n_train_failing": int(len(x_orig)), "n_scenes": cfg.n_scenes,
        "surrogate": p_report, "generator_pretrain": g0_report, "cgen_history": hist,
        "weights": {"alpha": cfg.alpha, "beta": cfg.beta, "gamma": cfg.gamma, "t_r": 0.0},
        "config": dataclasses.asdict(cfg), "seed": seed,
        "timings_s": {**stages.timings_s, "total_s": round(time.perf_counter() - t_start, 3)},
        "device": device_kind(), "provenance": provenance()}
    _write_outputs(out, cfg, results, x_eval, x_raw, x_cf, v,
                   {"generator": g_state.params, "critic": c_state.params})
    log(f"[arm] {len(x_eval)} failing scenes: MJX-verified success {result['mjx_success_rate']:.3f}"
        f" (classical on the image {result['classical_success_rate']:.3f}, surrogate "
        f"{result['surrogate_success_rate']:.3f}); cubes added {result['objects_added']['mean']:.2f}"
        f", moved {result['objects_moved']['mean']:.2f}, removed "
        f"{result['objects_removed']['mean']:.2f}; wrote {out}")
    return results


# The numbers a run over seeds summarises: name -> (how to read it from a results.json, bounds).
SEED_KEYS = {
    "mjx_success_rate": (lambda r: r["mjx_success_rate"], (0, 1)),
    "classical_success_rate": (lambda r: r["classical_success_rate"], (0, 1)),
    "surrogate_success_rate": (lambda r: r["surrogate_success_rate"], (0, 1)),
    "realisable_rate": (lambda r: r["realisable_rate"], (0, 1)),
    "identity_mjx_success_rate": (lambda r: r["identity_baseline"]["mjx_success_rate"], (0, 1)),
    "objects_added": (lambda r: r["objects_added"]["mean"], (0, np.inf)),
    "objects_moved": (lambda r: r["objects_moved"]["mean"], (0, np.inf)),
    "objects_removed": (lambda r: r["objects_removed"]["mean"], (0, np.inf)),
    "proximity_l1": (lambda r: r["proximity_l1"], (0, np.inf)),
    "total_s": (lambda r: r["timings_s"]["total_s"], (0, np.inf)),
}


def finished_run(path, cfg: Config, *, seed: int) -> dict | None:
    """The ``results.json`` at ``path`` when a finished run of this config and seed wrote it
    (any machine), else None."""
    return finished_results(path, seed=seed, config=cfg)


def summarise_seeds(runs: list[dict]) -> dict:
    """Each of ``SEED_KEYS`` over runs of several seeds: mean, std, per-seed values and the
    95 % Student-t interval of the mean (``metrics.over_seeds``), with what made each run."""
    return {"seeds": [r["seed"] for r in runs], "n_failing": [r["n_failing"] for r in runs],
            **{k: metrics.over_seeds([f(r) for r in runs], b) for k, (f, b) in SEED_KEYS.items()},
            "config": runs[0]["config"], "runs": [run_record(r) for r in runs]}


def run_seeds(cfg: Config, out_dir, seeds, *, progress: bool = True, log=print) -> dict:
    """``run`` once per seed into ``out_dir/seed_<s>``, then ``out_dir/seeds.json`` (the
    ``summarise_seeds`` of them) and ``seeds.png``. A seed whose folder holds a finished run of
    this config (``finished_run``) is read back, not run again."""
    if not seeds or len(set(seeds)) != len(seeds):
        raise ValueError(f"seeds must be distinct and at least one, got {list(seeds)}")
    out = Path(out_dir)
    runs = []
    for i, s_ in enumerate(seeds):
        done = finished_run(out / f"seed_{s_}" / "results.json", cfg, seed=s_)
        if done is not None:
            log(f"[arm] seed {s_} ({i + 1} of {len(seeds)}): finished earlier "
                f"({done['device']}), read back")
        else:
            log(f"[arm] seed {s_} ({i + 1} of {len(seeds)})")
        runs.append(done or run(cfg, out / f"seed_{s_}", seed=s_, progress=progress, log=log))
    summary = summarise_seeds(runs)
    plots.over_seeds(summary, ("mjx_success_rate", "classical_success_rate",
                               "identity_mjx_success_rate", "objects_added"),
                     out / "seeds.png", title=f"arm, seeds {', '.join(map(str, seeds))}")
    write_json(out / "seeds.json", summary)
    m = summary["mjx_success_rate"]
    ci = "" if m["ci"] is None else f" [{m['ci'][0]:.3f}, {m['ci'][1]:.3f}]"
    log(f"[arm] MJX-verified success over {len(seeds)} seeds: {m['mean']:.3f}{ci} (95 % t); "
        f"wrote {out / 'seeds.json'}")
    return summary


def _write_outputs(out: Path, cfg: Config, results: dict, x_eval, x_raw, x_cf, v: dict,
                   params: dict) -> None:
    """Checkpoints, arrays and the figure first, ``results.json`` last (each file atomic)."""
    for name, p in params.items():
        checkpoint.save(out / "checkpoints" / name, p)
    write_npz(out / "counterfactuals.npz", originals=x_eval.astype(np.float32),
              counterfactuals=np.asarray(x_cf, np.float32),
              before_denoising=np.asarray(x_raw, np.float32),
              mjx_success=v["mjx_success"], classical_outcome=v["classical_outcome"],
              added=v["added"], moved=v["moved"], removed=v["removed"])
    k = min(cfg.n_figure, len(x_eval))
    caps = [("MJX: reached" if v["mjx_success"][i] else "MJX: not reached")
            + f"\n+{v['added'][i]} ~{v['moved'][i]} -{v['removed'][i]}" for i in range(k)]
    plots.counterfactual_triptych(
        x_eval[:k], x_cf[:k], out / "counterfactuals.png", captions=caps,
        title=f"arm: failing scenes and their counterfactuals (MJX-verified success "
              f"{results['mjx_success_rate']:.2f} of {results['n_failing']}; cubes +added "
              f"~moved -removed)" + ("  COLLAPSED" if results["collapsed"] else ""))
    write_json(out / "results.json", results)
