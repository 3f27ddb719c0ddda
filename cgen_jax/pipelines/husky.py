"""The Husky latent-search experiment: counterfactual decks that make an MPC controller drive
towards a goal, found by optimising a VAE latent per (scenario, goal), verified in closed loop.

``prepare(cfg, out_dir, *, seed)`` builds everything the searches need and reuses it from
``out_dir/checkpoints`` (and ``out_dir/data``) when a run of the same settings left it there:
demonstrations of the three regimes in MJX, the controllers a / b / c (one predictor per
regime, trained by ``predictors.train_predictor``), the VAE **shared by all controllers**
(pre-trained on frames of every regime) and a critic telling real frames from decoded ones.
``run(cfg, out_dir, *, seed, controllers)`` then searches held-out scenarios × goals across
[-45°, 45°] for each controller with ``search.batch_search`` (one vmapped, jitted search),
verifies every counterfactual by rebuilding its deck in MJX and driving the real controller
(``verify_husky``), and writes ``results.json`` (last), ``counterfactuals.png`` and
``counterfactuals.npz``.
"""

from __future__ import annotations

import dataclasses
import os
import time
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from cgen_jax import cgen, nets, plots, search, train
from cgen_jax.control import predictors as pr
from cgen_jax.data.common import as_float
from cgen_jax.io import DataError, columns, to_jsonable, write_json, write_npz
from cgen_jax.pipelines import husky_scene
from cgen_jax.pipelines.common import Stages, cached, device_kind, pick, provenance
from cgen_jax.scenes import datasets as ds
from cgen_jax.scenes.husky import verify as vh
from cgen_jax.scenes.husky import goals as gl
from cgen_jax.scenes.husky import sim as hk

# Controller name -> the regime of the demonstrations it learns from (the paper's a, b, c).
CONTROLLERS = {"a": "cones+barriers", "b": "cones", "c": "none"}
# Extra controllers made to differ on purpose, for testing whether a robustness measure ranks
# controllers as the simulator does (``train_variants``). Name -> (the paper's controller whose
# regime, network and key it shares, the share of that controller's training demos it sees
# (whole demos; the smaller shares are subsets of the larger), whether it keeps the training
# augmentation (pixel noise and brightness)).
VARIANTS = {"a_25": ("a", 0.25, True), "a_50": ("a", 0.5, True), "a_plain": ("a", 1.0, False),
            "b_50": ("b", 0.5, True), "b_plain": ("b", 1.0, False)}


@dataclasses.dataclass(frozen=True)
class Config:
    """Everything a Husky latent-search run builds and searches (presets in ``PRESETS``)."""

    scene: hk.HuskyConfig
    controller: pr.PredictorConfig  # the MPC predictors a / b / c (one per regime)
    vae_arch: nets.ConvArch
    critic_arch: nets.ConvArch
    search: search.SearchConfig
    demos: int = 32  # per regime
    demo_batch: int = 32
    record_every: int = 2  # control steps between recorded frames (0.4 s)
    val_fraction: float = 0.25  # whole demos held out: scenarios come only from these
    recovery_views: int = 1  # perturbed-pose copies of each controller training frame
    vae_beta_kl: float = 1.0
    # Reconstruction weight of obstacle-coloured pixels is 1 + this (0: the plain ELBO);
    # obstacles cover about 2 % of a frame and the plain ELBO's VAE drops them.
    vae_obstacle_weight: float = 0.0
    vae_epochs: int = 10
    vae_lr: float = 1e-3
    batch_size: int = 128
    critic_epochs: int = 3
    critic_lr: float = 3e-4
    critic_loss: str = "hinge"
    r1_gamma: float = 1.0
    scenes_per_regime: int = 6  # held-out scenarios per regime (rule: `scenarios`)
    n_goals: int = 5  # goal rays evenly over [-45°, 45°]
    corner_clear_m: float = 2.5  # scenarios are frames at least this far from every corner
    chunk_size: int | None = None  # batch_search in chunks of this many (None: one vmap)
    verify: vh.HuskyVerifyConfig = vh.HuskyVerifyConfig()
    n_figure: int = 8
    # The scene-space counterfactuals (the default space of husky.py and robustness.py).
    scene_search: husky_scene.SceneSearchConfig = husky_scene.SceneSearchConfig()

    def __post_init__(self):
        if not 0 < self.val_fraction < 1:
            raise ValueError(f"val_fraction must be in (0, 1), got {self.val_fraction}")
        for f in ("demos", "demo_batch", "record_every", "scenes_per_regime", "n_goals",
                  "batch_size"):
            if getattr(self, f) < 1:
                raise ValueError(f"{f} must be a positive integer, got {getattr(self, f)}")
        size = self.scene.image_size
        for name in ("controller", "vae_arch", "critic_arch"):
            arch = getattr(self, name)
            arch = arch.arch if name == "controller" else arch
            if tuple(arch.image_shape) != (size, size, 3):
                raise ValueError(f"{name} takes {arch.image_shape} images but the scene renders "
                                 f"{size}x{size}x3; build it with nets.rgb_arch({size}, ...)")


def _controller(size: int, width: int, epochs: int, **kw) -> pr.PredictorConfig:
    return pr.PredictorConfig(nets.rgb_arch(size, width, 64), out_dim=10, hidden=(256,),
                              epochs=epochs, target_scale=3.0, **kw)


PRESETS = {
    # CPU default (this 2-core machine): 32-pixel frames. 96 demos a regime: with 32, the
    # controller trained on cones + barriers completed 0.11 of its fresh tours, with 96 0.80
    # (docs/results/controller_floor_trials at d6bda9f); the VAE and critic keep about their number
    # of updates on the 3x frames (epochs 10 -> 4, 3 -> 1). Its baseline is the screened one (random
    # edits scored by the closed loop: the stronger and the cheaper of the two, docs/LOG.md at
    # d6bda9f), pooled with the gradient search. 4 restarts a pair, not 8: the main job's 15-minute
    # budget on this CPU; on controller a, pooled 0.905 against 0.921 with the pose on, 0.405
    # against 0.437 with obstacle edits only (docs/results/restarts_trials at d6bda9f).
    "quick": Config(hk.HuskyConfig(image_size=32), _controller(32, 16, 10),
                    nets.rgb_arch(32, 8, 32), nets.rgb_arch(32, 8), search.SearchConfig(),
                    demos=96, vae_epochs=4, critic_epochs=1,
                    scene_search=husky_scene.SceneSearchConfig(restarts=4, random_budgets=(),
                                                               screened_budgets=(1.0,))),
    # The paper's size on a GPU: 64-pixel frames, wider networks, more scenarios and steps.
    "gpu": Config(hk.HuskyConfig(image_size=64), _controller(64, 32, 12, batch_size=256),
                  nets.rgb_arch(64, 32, 64), nets.rgb_arch(64, 16),
                  search.SearchConfig(steps=500), demos=128, demo_batch=64, vae_epochs=30,
                  critic_epochs=5, scenes_per_regime=24, n_goals=19,
                  scene_search=husky_scene.SceneSearchConfig(
                      search=search.SearchConfig(steps=100, lr=0.1, p_unit=0.5), restarts=16,
                      random_budgets=(1.0, 4.0), screened_budgets=(1.0,))),
    # Tests: every stage, tiny.
    "tiny": Config(hk.HuskyConfig(image_size=16), _controller(16, 4, 1),
                   nets.rgb_arch(16, 4, 8), nets.rgb_arch(16, 4), search.SearchConfig(steps=20),
                   demos=2, demo_batch=2, record_every=10, vae_epochs=1, critic_epochs=1,
                   batch_size=32, scenes_per_regime=2, n_goals=2, n_figure=3,
                   scene_search=husky_scene.SceneSearchConfig(
                       search=search.SearchConfig(steps=4, lr=0.1, p_unit=0.5), restarts=2,
                       random_budgets=(1.0,), screened_budgets=(1.0,))),
}


def get_config(preset: str, **overrides) -> Config:
    return pick(PRESETS, preset, **overrides)


# ----------------------------------------------------------------------------- building
class Prepared(NamedTuple):
    """What the searches need: the scene, the demonstrations and their split, the trained
    networks (as plain apply functions and params) and what training reported."""

    scene: hk.HuskyScene
    data: dict  # regime -> dataset arrays
    held_out: dict  # regime -> bool [N] mask of held-out frames
    speed: float  # the demonstrated speed (m/s) that spaces the goal rays
    predict: nets.ModuleApply  # the controllers' predictor (params per controller)
    controllers: dict  # name -> predictor params
    vae: nets.VAE
    vae_params: object
    critic: nets.ModuleApply
    critic_params: object
    reports: dict


def _demos(cfg: Config, scene: hk.HuskyScene, key, out: Path, seed: int, progress: bool,
           log) -> dict:
    """The demonstrations of every regime, generated or reused from ``out/data``."""
    data = {}
    spec = to_jsonable({"scene": cfg.scene, "demos": cfg.demos, "record_every": cfg.record_every,
                        "seed": seed})
    for regime, k in zip(hk.REGIMES, jax.random.split(key, len(hk.REGIMES))):
        path = out / "data" / ds.regime_filename(regime)
        if path.is_file():
            try:
                arrays, meta = ds.load_dataset(path)
                if meta.get("spec") == spec:
                    data[regime] = arrays
                    continue
            except DataError as e:
                log(f"[husky] regenerating {path.name}: {e}")
        arrays, meta = ds.husky_demos(scene, k, regime, cfg.demos, batch_size=cfg.demo_batch,
                                      record_every=cfg.record_every, progress=progress)
        if arrays["images"].shape[0] == 0:
            raise ValueError(f"no {regime} demo completed the tour; raise demos")
        ds.save_dataset(path, arrays, {**meta, "spec": spec})
        data[regime] = arrays
    return data


def _held_out(cfg: Config, key, data: dict) -> dict:
    """Whole demos held out per regime (``val_fraction`` of them, at least one)."""
    masks = {}
    for regime, k in zip(hk.REGIMES, jax.random.split(key, len(hk.REGIMES))):
        demos = np.unique(data[regime]["demo"])
        n_val = max(1, int(round(len(demos) * cfg.val_fraction)))
        val = demos[np.asarray(jax.random.permutation(k, len(demos)))[:n_val]]
        masks[regime] = np.isin(data[regime]["demo"], val)
    return masks


def train_controller(cfg: Config, scene, key, arrays: dict, train_mask, val_mask, name: str,
                     progress: bool = True):
    """A controller on ``arrays[train_mask]`` (a demonstrations dataset, with
    ``recovery_views`` perturbed copies of each frame), validated on ``arrays[val_mask]``.
    Returns (params, report)."""
    k_views, k_train = jax.random.split(key)
    per_sample = ("images", "waypoints", "pose", "demo", "t")
    tr = {k: (v[train_mask] if k in per_sample else v) for k, v in arrays.items()}
    x, y = [tr["images"]], [tr["waypoints"]]
    for kv in jax.random.split(k_views, cfg.recovery_views):
        xv, yv = ds.husky_perturbed_views(scene, kv, tr)
        x.append(xv)
        y.append(yv)
    state, hist = pr.train_predictor(cfg.controller, k_train, np.concatenate(x),
                                     np.concatenate(y), x_val=arrays["images"][val_mask],
                                     y_val=arrays["waypoints"][val_mask],
                                     desc=f"controller {name}", progress=progress)
    return state.params, {"history": hist, "n_train": int(sum(len(a) for a in x))}


@dataclasses.dataclass(frozen=True)
class ObstacleWeight:
    """Per-pixel reconstruction weights ``1 + scale · s`` with ``s`` a pixel's share of cone
    orange or barrier green over the walkway (``verify_husky``'s colour test, soft), for
    ``train.vae_step(pixel_weight=...)``. Hashable: one compilation."""

    scale: float
    max_residual: float = vh.HuskyVerifyConfig.max_residual

    def __call__(self, x):
        share = jnp.zeros(x.shape[:-1], x.dtype)
        for colour in (hk.CONE, hk.BARRIER):
            f, resid = vh.colour_share(x, colour, jnp)
            share = jnp.maximum(share, jnp.where(resid <= self.max_residual, f, 0.0))
        return (1.0 + self.scale * share)[..., None]


def _train_vae(cfg: Config, key, x: np.ndarray, x_val: np.ndarray, progress: bool):
    vae = nets.VAE(cfg.vae_arch)
    k_init, k_sample, k_train = jax.random.split(key, 3)
    state = train.create_autoencoder_state(vae, k_init, x, cfg.vae_lr, k_sample)
    weight = ObstacleWeight(cfg.vae_obstacle_weight) if cfg.vae_obstacle_weight else None
    state, hist = train.train_autoencoder(state, x, k_train, epochs=cfg.vae_epochs,
                                          batch_size=cfg.batch_size, vae=True,
                                          beta_kl=cfg.vae_beta_kl, desc="VAE",
                                          progress=progress, pixel_weight=weight)
    return state.params, {"loss": hist, **vae_report(vae, state.params, x_val)}


def _chunked(fn, x: np.ndarray, size: int = 512) -> np.ndarray:
    """``fn`` over ``x`` in chunks of ``size`` rows (the last one padded: one compilation),
    concatenated on the host: held-out sets need not fit the device at once."""
    out = []
    for i in range(0, len(x), size):
        part = x[i:i + size]
        pad = size - len(part) if len(x) > size else 0
        if pad:
            part = np.concatenate([part, np.repeat(part[-1:], pad, 0)])
        out.append(np.asarray(fn(part))[: size - pad])
    return np.concatenate(out)


def vae_report(vae: nets.VAE, params, x_val: np.ndarray) -> dict:
    """Held-out reconstruction (of the posterior mean) and KL per frame."""
    @jax.jit
    def per_frame(x):
        x = as_float(x)
        mean, logvar = vae.apply({"params": params}, x, method="encode")
        recon = vae.apply({"params": params}, mean, method="decode")
        kl = 0.5 * jnp.sum(jnp.exp(logvar) + mean ** 2 - 1.0 - logvar, -1)
        return jnp.stack([jnp.mean((recon - x) ** 2, axis=(1, 2, 3)), kl], -1)

    r = _chunked(per_frame, np.asarray(x_val))
    return {"val_recon_mse": float(r[:, 0].mean()), "val_kl_per_frame": float(r[:, 1].mean()),
            "n_val": int(len(x_val))}


@dataclasses.dataclass(frozen=True)
class DecodedFrames:
    """The critic's fakes, as a generator ``(vae_params, x [B, ...]) -> [B, ...]``: the first
    half of the batch decoded from its posterior means (reconstructions), the rest from
    midpoints between a frame's mean and another frame's (moved latents, as the search makes)."""

    vae: nets.VAE

    def __call__(self, params, x):
        mean, _ = self.vae.apply({"params": params}, x, method="encode")
        half = x.shape[0] // 2
        moved = mean + 0.5 * (jnp.roll(mean, 1, axis=0) - mean)
        z = jnp.concatenate([mean[:half], moved[half:]])
        return self.vae.apply({"params": params}, z, method="decode")


def _train_critic(cfg: Config, key, vae: nets.VAE, vae_params, x: np.ndarray,
                  x_val: np.ndarray, progress: bool):
    C = nets.Classifier(cfg.critic_arch, num_outputs=1)
    steps = cgen.make_cgen_steps(DecodedFrames(vae), nets.apply_fn(C), critic=cfg.critic_loss,
                                 r1_gamma=cfg.r1_gamma)
    k_init, k_fit = jax.random.split(key)
    state = train.create_state(C, k_init, x[:1], cfg.critic_lr)
    step = lambda st, batch, k: steps.discriminator(  # noqa: E731
        st, batch, k, g_params=vae_params, x_real=jnp.asarray(x))
    state, hist = train.fit(step, state, {"x": x}, k_fit, epochs=cfg.critic_epochs,
                            batch_size=cfg.batch_size, step_key=True, desc="critic",
                            progress=progress)
    return state.params, {"history": hist, **critic_report(C, state.params, vae, vae_params,
                                                           x_val)}


def critic_report(C, c_params, vae, vae_params, x_val) -> dict:
    """The critic on held-out frames: accuracy real vs decoded and its mean P(real) on each
    (fakes made per chunk of 512 frames, as in training: half reconstructions, half moved)."""
    @jax.jit
    def logits(x):
        x = as_float(x)
        fake = DecodedFrames(vae)(vae_params, x)
        return jnp.stack([C.apply({"params": c_params}, x)[:, 0],
                          C.apply({"params": c_params}, fake)[:, 0]], -1)

    lg = _chunked(logits, np.asarray(x_val))
    lr, lf = lg[:, 0], lg[:, 1]
    sig = lambda a: 1.0 / (1.0 + np.exp(-a))  # noqa: E731
    return {"val_acc": float(0.5 * (np.mean(lr > 0) + np.mean(lf <= 0))),
            "val_real": float(np.mean(sig(lr))), "val_fake": float(np.mean(sig(lf)))}


def _prepare_keys(seed: int) -> dict:
    return dict(zip(("data", "split", "controllers", "vae", "critic"),
                    jax.random.split(key_of(seed, "prepare"), 5)))


def controller_key(seed: int, name: str) -> jax.Array:
    """The key controller ``name`` is trained with (a retrained variant reuses it, so that
    only its data differ)."""
    keys = jax.random.split(_prepare_keys(seed)["controllers"], len(CONTROLLERS))
    return keys[list(CONTROLLERS).index(name)]


def _base_spec(cfg: Config, seed: int) -> dict:
    return {"scene": cfg.scene, "demos": cfg.demos, "record_every": cfg.record_every,
            "val_fraction": cfg.val_fraction, "seed": seed}


def controller_spec(cfg: Config, seed: int, name: str) -> dict:
    """The settings controller ``name``'s checkpoint is keyed by."""
    return {**_base_spec(cfg, seed), "controller": cfg.controller,
            "recovery_views": cfg.recovery_views, "name": name}


def prepare(cfg: Config, out_dir, *, seed: int = 0, progress: bool = True, log=print,
            stages: Stages | None = None, controllers=tuple(CONTROLLERS)) -> Prepared:
    """Demonstrations, controllers, the shared VAE and the critic: trained, or restored from
    ``out_dir`` when a run of the same settings saved them (keyed by the settings)."""
    out = Path(out_dir)
    stages = stages or Stages("husky", log)
    scene = hk.shared_scene(cfg.scene)
    keys = _prepare_keys(seed)
    with stages("data", f"{cfg.demos} demos per regime in MJX ({cfg.scene.image_size} px)"):
        data = _demos(cfg, scene, keys["data"], out, seed, progress, log)
    held = _held_out(cfg, keys["split"], data)
    speed = gl.demonstrated_speed(np.concatenate([a["waypoints"] for a in data.values()]))
    ckpt = out / "checkpoints"
    base = _base_spec(cfg, seed)
    params, reports = {}, {"controllers": {}}
    for name in CONTROLLERS:
        if name not in controllers:
            continue
        regime, k = CONTROLLERS[name], controller_key(seed, name)
        with stages(f"controller_{name}", f"controller {name} on {regime} demos"):
            params[name], reports["controllers"][name] = cached(
                ckpt / f"controller_{name}", controller_spec(cfg, seed, name),
                lambda regime=regime, k=k, name=name: train_controller(
                    cfg, scene, k, data[regime], ~held[regime], held[regime], name, progress))
            reports["controllers"][name]["trained_on"] = regime
    x_all = np.concatenate([data[r]["images"][~held[r]] for r in hk.REGIMES])
    x_val = np.concatenate([data[r]["images"][held[r]] for r in hk.REGIMES])
    vae = nets.VAE(cfg.vae_arch)
    with stages("vae", f"the shared VAE on {len(x_all)} frames of all regimes"):
        vae_params, reports["vae"] = cached(
            ckpt / "vae", {**base, "arch": cfg.vae_arch, "beta_kl": cfg.vae_beta_kl,
                           "obstacle_weight": cfg.vae_obstacle_weight,
                           "epochs": cfg.vae_epochs, "lr": cfg.vae_lr,
                           "batch_size": cfg.batch_size},
            lambda: _train_vae(cfg, keys["vae"], x_all, x_val, progress))
    C = nets.Classifier(cfg.critic_arch, num_outputs=1)
    with stages("critic", "the critic: real frames vs decoded ones"):
        critic_params, reports["critic"] = cached(
            ckpt / "critic", {**base, "vae_arch": cfg.vae_arch, "beta_kl": cfg.vae_beta_kl,
                              "obstacle_weight": cfg.vae_obstacle_weight,
                              "vae_epochs": cfg.vae_epochs, "arch": cfg.critic_arch,
                              "epochs": cfg.critic_epochs, "lr": cfg.critic_lr,
                              "loss": cfg.critic_loss, "r1_gamma": cfg.r1_gamma},
            lambda: _train_critic(cfg, keys["critic"], vae, vae_params, x_all, x_val,
                                  progress))
    reports["vae"].update(latent_dim=cfg.vae_arch.latent_dim, beta_kl=cfg.vae_beta_kl)
    return Prepared(scene, data, held, speed, pr.apply_fn(cfg.controller), params, vae,
                    vae_params, nets.apply_fn(C), critic_params, reports)


def variant_train_mask(cfg: Config, prep: Prepared, name: str, seed: int) -> np.ndarray:
    """The training frames of variant ``name`` (``VARIANTS``): the first ``share`` of its base
    controller's training demos in an order drawn once per seed (nested across shares)."""
    base, share, _ = VARIANTS[name]
    regime = CONTROLLERS[base]
    train = ~prep.held_out[regime]
    demos = np.unique(prep.data[regime]["demo"][train])
    order = np.asarray(jax.random.permutation(jax.random.fold_in(controller_key(seed, base), 1),
                                              len(demos)))
    keep = demos[order[:max(1, round(share * len(demos)))]]
    return train & np.isin(prep.data[regime]["demo"], keep)


def train_variants(cfg: Config, prep: Prepared, out_dir, names, *, seed: int = 0,
                   progress: bool = True, stages: Stages | None = None) -> Prepared:
    """``prep`` with the ``VARIANTS`` ``names`` trained (or restored from ``out_dir``) and
    added to ``prep.controllers``. Each is its base controller's network and training key on a
    subset of its training demos (``variant_train_mask``) and / or without the augmentation;
    validated on the same held-out demos."""
    if unknown := sorted(set(names) - set(VARIANTS)):
        raise ValueError(f"unknown controller variants {unknown}: choose from "
                         f"{', '.join(VARIANTS)}")
    stages = stages or Stages("husky", print)
    params, reports = dict(prep.controllers), dict(prep.reports)
    reports["controllers"] = dict(reports.get("controllers", {}))
    for name in names:
        base, share, augment = VARIANTS[name]
        regime = CONTROLLERS[base]
        ctrl = cfg.controller if augment else dataclasses.replace(cfg.controller,
                                                                  noise_std=0.0, brightness=0.0)
        vcfg = dataclasses.replace(cfg, controller=ctrl)
        mask = variant_train_mask(cfg, prep, name, seed)
        spec = {**controller_spec(vcfg, seed, base), "variant": name, "share": share,
                "augment": augment}
        with stages(f"controller_{name}", f"controller {name}: {base}'s network on "
                    f"{share:.0%} of its {regime} demos"
                    + ("" if augment else ", no augmentation")):
            params[name], rep = cached(
                Path(out_dir) / "checkpoints" / f"controller_{name}", spec,
                lambda vcfg=vcfg, mask=mask, regime=regime, base=base, name=name:
                train_controller(vcfg, prep.scene, controller_key(seed, base),
                                 prep.data[regime], mask, prep.held_out[regime], name,
                                 progress))
        reports["controllers"][name] = {**rep, "trained_on": regime, "base": base,
                                        "share_of_demos": share, "augmentation": augment}
    return prep._replace(controllers=params, reports=reports)


# ----------------------------------------------------------------------------- scenarios
def scenarios(cfg: Config, prep: Prepared) -> dict:
    """The held-out scenarios, by a fixed rule: per regime, held-out frames whose robot is at
    least ``corner_clear_m`` from every tour corner (on a straight walkway, where a goal ray
    means "turn by θ"), ``scenes_per_regime`` of them evenly spaced in recording order.

    Returns {"images" [S, H, W, 3] float32, "pose" [S, 3], "layout" (a Layout batch),
    "regime" [S] str, "index" [S] frame index in its regime's dataset}.
    """
    return stack_frames([held_out_frames(cfg, prep, r, cfg.scenes_per_regime)
                         for r in hk.REGIMES])


def held_out_frames(cfg: Config, prep: Prepared, regime: str, n: int, want=None,
                    what: str | None = None, held: bool = True) -> dict:
    """``n`` held-out frames of ``regime`` at least ``corner_clear_m`` from every corner (and
    where the bool mask ``want`` [N] holds), evenly spaced in recording order; one-line error
    when fewer qualify (``what`` names the group in it). Rows for ``stack_frames``.
    ``held=False`` picks from the training demos instead."""
    a = prep.data[regime]
    far = np.linalg.norm(a["pose"][:, None, :2] - hk.corners(cfg.scene)[None], axis=-1).min(
        1) >= cfg.corner_clear_m
    split = prep.held_out[regime] if held else ~prep.held_out[regime]
    idx = np.nonzero(split & far & (True if want is None else want))[0]
    if len(idx) < n:
        raise ValueError(f"{what or regime}: {len(idx)} {'held-out' if held else 'training'} "
                         f"frames qualify (away from the corners), {n} wanted; raise demos"
                         + (" or val_fraction" if held else ""))
    pick_ = idx[np.linspace(0, len(idx) - 1, n).round().astype(int)]
    return {"images": np.asarray(as_float(a["images"][pick_])), "pose": a["pose"][pick_],
            "layout": ds.stored_layouts(hk.Layout, a, a["demo"][pick_]),
            "regime": np.asarray([regime] * n), "index": pick_}


def stack_frames(groups: list[dict]) -> dict:
    """Concatenate ``held_out_frames`` rows (layouts field by field)."""
    out = {k: np.concatenate([g[k] for g in groups]) for k in groups[0] if k != "layout"}
    out["layout"] = jax.tree.map(lambda *v: np.concatenate(v), *[g["layout"] for g in groups])
    return out


# ----------------------------------------------------------------------------- search
def search_params(prep: Prepared, name: str) -> search.SearchParams:
    return search.SearchParams(prep.vae_params, prep.critic_params, prep.controllers[name])


def search_fns(prep: Prepared) -> dict:
    """The plain functions ``batch_search`` takes (hashable: one compilation per run)."""
    return {"decode": nets.apply_fn(prep.vae, "decode"), "critic": prep.critic,
            "predict": prep.predict, "encode": nets.apply_fn(prep.vae, "encode")}


def run_searches(cfg: Config, prep: Prepared, name: str, xs, goals, key) -> tuple[dict, float]:
    """``batch_search`` for controller ``name`` over (xs [B], goals [B, 5, 2]); returns the
    result as NumPy and the wall time of the (compiled) call."""
    fns = search_fns(prep)
    keys = jax.random.split(key, len(xs))
    args = (fns["decode"], fns["critic"], fns["predict"], search_params(prep, name), xs, goals,
            keys)
    kw = dict(cfg=cfg.search, encode=fns["encode"], chunk_size=cfg.chunk_size)
    t0 = time.perf_counter()
    out = jax.block_until_ready(search.batch_search(*args, **kw))
    t = time.perf_counter() - t0
    out = jax.device_get(out)._asdict()
    return {k: (v._asdict() if hasattr(v, "_asdict") else v) for k, v in out.items()}, t


def _mean(a) -> float | None:
    a = np.asarray(a, np.float64)
    a = a[np.isfinite(a)]
    return float(a.mean()) if a.size else None


def summarise(res: dict, v: dict, goals, thetas) -> dict:
    """The per-controller numbers of ``results.json`` from a search result and its
    verification (``verify_husky``)."""
    before, _ = vh.goal_errors(res["prediction0"], goals)
    after, _ = vh.goal_errors(res["prediction"], goals)
    parts, parts0 = res["parts"], res["parts0"]
    reasons = {}
    for r in v["reason"]:
        if r:
            key = r.split(" (")[0].split(" of ")[0]
            reasons[key] = reasons.get(key, 0) + 1
    ok = np.asarray(v["realisable"], bool)
    per_goal = []
    for th in np.unique(thetas):
        sel = thetas == th
        per_goal.append({"theta_deg": float(th), "n": int(sel.sum()),
                         "goal_error_before": _mean(before[sel]),
                         "goal_error_after": _mean(after[sel]),
                         "verified_improvement_rate": float(v["improved"][sel].mean()),
                         "verified_rate": float(v["verified"][sel].mean()),
                         "unrealisable_rate": float(1.0 - ok[sel].mean()),
                         "closed_loop_error_before": _mean(v["error_before"][sel]),
                         "realisable": _paired(_select(v, sel), ok[sel])})
    return {
        "n": int(len(before)),
        "goal_error_before": _mean(before), "goal_error_after": _mean(after),
        "l_g": _mean(parts["l_g"]), "l_c": _mean(parts["l_c"]), "l_p": _mean(parts["l_p"]),
        "l_cgen": _mean(parts["l_cgen"]),
        "at_start": {"l_g": _mean(parts0["l_g"]), "l_c": _mean(parts0["l_c"]),
                     "l_p": _mean(parts0["l_p"]), "l_cgen": _mean(parts0["l_cgen"])},
        "loss_lowered_rate": float(np.mean(parts["l_cgen"] < parts0["l_cgen"])),
        "converged_rate": float(np.mean(res["converged"])),
        "diverged_rate": float(np.mean(res["diverged"])),
        "verified_improvement_rate": float(np.mean(v["improved"])),
        "verified_rate": float(np.mean(v["verified"])),  # fell > 0.1 m and by a quarter
        "unrealisable_rate": float(1.0 - np.mean(v["realisable"])),
        "unrealisable_reasons": reasons,
        "modifications": {k: _mean(v[k]) for k in ("added", "removed", "moved")},
        "faint_blobs_mean": _mean(v["faint"]),
        "closed_loop_error_before": _mean(v["error_before"]),
        "heading_error_before_deg": _mean(v["heading_error_before"]),
        "collided_before": float(np.mean(v["collided_before"])),
        # The rebuilt decks exist only for realisable counterfactuals: before / after paired
        # on those pairs alone.
        "realisable": _paired(v, ok),
        "per_goal": columns(per_goal)}  # a column a measure


def _paired(v: dict, ok) -> dict:
    """Closed-loop numbers before / after on the realisable pairs only (``ok``)."""
    ok = np.asarray(ok, bool)
    pick_ = lambda k: np.asarray(v[k], np.float64)[ok]  # noqa: E731
    return {"n": int(ok.sum()),
            "closed_loop_error_before": _mean(pick_("error_before")),
            "closed_loop_error_after": _mean(pick_("error_after")),
            "heading_error_before_deg": _mean(pick_("heading_error_before")),
            "heading_error_after_deg": _mean(pick_("heading_error_after")),
            "collided_before": _mean(pick_("collided_before")),
            "collided_after": _mean(pick_("collided_after")),
            "modifications": {k: _mean(pick_(k)) for k in ("added", "removed", "moved")}}


def key_of(seed: int, stage: str) -> jax.Array:
    """The root key of one part of a run: ``prepare``, ``search`` and ``augment`` draw from
    separate streams of the seed (``jax.random.fold_in`` with a fixed number per part)."""
    parts = {"prepare": 0, "search": 1, "augment": 2, "scene": 3, "draw2": 4, "scene2": 5,
             "truth": 6, "latent2": 7, "failure": 8, "augment_failure": 9}
    return jax.random.fold_in(jax.random.key(seed), parts[stage])


SPACES = ("scene", "latent", "both")


def _scene_block(cfg: Config, prep: Prepared, out: Path, controllers, lay, poses, goals, th,
                 pair_regime, arrays: dict, stages, log, *, seed: int) -> dict:
    """``run``'s scene-space part: each controller's searches over the deck, every deck driven
    in MJX (``husky_scene.by_mode``), its figures and arrays (into ``arrays``). Returns
    {name: {"scene": mode -> summary}}."""
    rows_by = {}
    k_scene = key_of(seed, "scene")
    scene_res = {}
    for name in controllers:
        k_scene, k_n = jax.random.split(k_scene)
        sp = search.SearchParams(None, prep.critic_params, prep.controllers[name])
        rows = {}
        scene_res[name] = husky_scene.by_mode(
            cfg.scene_search, prep.scene, prep.predict, prep.critic, sp, lay, poses, goals,
            k_n, verify=cfg.verify, thetas=th, stages=stages, name=name)
        for mode, r in scene_res[name].items():
            rows[mode] = husky_scene.summarise(r, th)
            rows[mode]["by_regime"] = {
                rg: husky_scene._outcome(r, pair_regime == rg) for rg in hk.REGIMES}
            arrays.update({f"{name}_{mode}_counterfactuals": r["image"],
                           f"{name}_{mode}_verified": r["verified"],
                           f"{name}_{mode}_pose": r["pose"]})
            husky_scene.figure(prep.scene, r, husky_scene.pick_examples(r, th),
                               out / f"scene_{name}_{mode}.png",
                               title=f"controller {name} ({CONTROLLERS[name]}), scene "
                                     f"counterfactuals ({mode}), driven in MJX")
            log(f"[husky] controller {name} scene/{mode}: verified "
                f"{rows[mode]['verified_rate']:.2f} {rows[mode]['verified_ci']}, "
                f"unrealisable {rows[mode]['unrealisable_rate']:.3f}, random "
                + str({b: round(x['verified_rate'], 2) for b, x in
                       rows[mode].get('random', {}).items()}))
        rows_by[name] = {"scene": rows}
    husky_scene.soft_hard_figure({f"{n} {m}": r for n, d in scene_res.items()
                                  for m, r in d.items()}, out / "soft_hard_gap.png",
                                 title="P's goal error, relaxed vs projected deck")
    return rows_by


def _latent_row(res: dict, v: dict, recon: dict, prep: Prepared, sc: dict, recon_x, goals, th,
                pair_regime, t_call: float, *, first: bool) -> dict:
    """One controller's latent-search row of ``run``: the summary of its searches ``res`` and
    their MJX verdicts ``v``, by regime, the critic's view, and the VAE reconstruction's own
    verdicts ``recon`` as the baseline."""
    row = summarise(res, v, goals, th)
    row["search_s"] = round(t_call, 3)  # the first controller's includes compilation
    row["search_includes_compile"] = first
    row["ms_per_search"] = 1e3 * t_call / len(goals)  # one search a pair
    row["critic_real_prob"] = _critic_means(prep, sc["images"], recon_x, res["x_cf"])
    row["by_regime"] = {r: summarise(_select(res, pair_regime == r),
                                     _select(v, pair_regime == r), goals[pair_regime == r],
                                     th[pair_regime == r])
                        for r in hk.REGIMES}
    for r in row["by_regime"].values():
        r.pop("per_goal")
    row["reconstruction_baseline"] = {
        "verified_improvement_rate": float(np.mean(recon["improved"])),
        "unrealisable_rate": float(1.0 - np.mean(recon["realisable"])),
        "modifications": {k: _mean(recon[k]) for k in ("added", "removed", "moved")},
        "verified_improvement_by_goal": {
            f"{t:g}": float(np.mean(recon["improved"][th == t])) for t in np.unique(th)}}
    return row


# run is 96 lines: the latent experiment's stages top to bottom (prepare, scenarios, searches,
# verification, figures), each under one Stages timer.
def run(cfg: Config, out_dir: str | os.PathLike, *, seed: int = 0,
        controllers=tuple(CONTROLLERS), progress: bool = True, log=print,
        preset: str | None = None, space: str = "scene") -> dict:
    """The whole experiment; writes ``out_dir/results.json`` (last) and returns it.

    Args:
      controllers: which of a, b, c to search against (all three by default; with one, its
        numbers are also given at the top level of the results).
      space: "scene" (search the deck itself: ``husky_scene``; every counterfactual a deck
        driven in MJX), "latent" (the paper's VAE latent, each frame parsed back into a deck)
        or "both" (the two on the same pairs; the latent numbers under ``"latent"``).
    """
    unknown = sorted(set(controllers) - set(CONTROLLERS))
    if unknown or not controllers:
        raise ValueError(f"unknown controller(s) {unknown or '(none given)'}; choose from "
                         f"{', '.join(CONTROLLERS)}")
    if space not in SPACES:
        raise ValueError(f"space must be one of {', '.join(SPACES)}, got {space!r}")
    out = Path(out_dir)
    t_start = time.perf_counter()
    stages = Stages("husky", log)
    prep = prepare(cfg, out, seed=seed, progress=progress, log=log, stages=stages,
                   controllers=controllers)
    sc = scenarios(cfg, prep)
    thetas, goal_grid = gl.goal_grid(cfg.n_goals, prep.speed)
    scene_idx, goals = search.pairs(len(sc["images"]), goal_grid)
    goals = np.asarray(goals)
    th = np.tile(np.asarray(thetas), len(sc["images"]))
    xs = sc["images"][scene_idx]
    lay = jax.tree.map(lambda a: a[scene_idx], sc["layout"])
    poses = sc["pose"][scene_idx]
    k_search, k_verify = jax.random.split(key_of(seed, "search"))
    results = {"preset": preset, "seed": seed, "device": device_kind(), "space": space,
               "provenance": provenance(),
               "n_scenarios": int(len(sc["images"])), "n_goals": cfg.n_goals,
               "goals_deg": [float(t) for t in np.asarray(thetas)],
               "demonstrated_speed_mps": prep.speed,
               "scenario_regimes": {r: int((sc["regime"] == r).sum()) for r in hk.REGIMES},
               "controllers": {}, "training": prep.reports}
    arrays = {"originals": sc["images"], "scenario_regime": sc["regime"], "scene_index":
              scene_idx, "theta_deg": th, "goals": goals}
    pair_regime = sc["regime"][scene_idx]
    if space != "latent":
        results["controllers"].update(_scene_block(cfg, prep, out, controllers, lay, poses,
                                                   goals, th, pair_regime, arrays, stages, log,
                                                   seed=seed))
    if space == "scene":
        results["timings_s"] = {**stages.timings_s,
                                "total_s": round(time.perf_counter() - t_start, 3)}
        results["config"] = dataclasses.asdict(cfg)
        write_npz(out / "counterfactuals.npz", **arrays)
        write_json(out / "results.json", results)
        return results
    recon_x = _reconstructions(prep, sc["images"])  # the same for every controller
    for name in controllers:
        with stages(f"search_{name}", f"controller {name}: {len(xs)} latent searches "
                    f"({len(sc['images'])} scenarios x {cfg.n_goals} goals, "
                    f"{cfg.search.steps} steps)"):
            k_search, k_s = jax.random.split(k_search)
            res, t_call = run_searches(cfg, prep, name, xs, goals, k_s)
        with stages(f"verify_{name}", f"controller {name}: rebuilding {len(xs)} decks in MJX "
                    "and driving them"):
            k_verify, k_v, k_r = jax.random.split(k_verify, 3)
            v = vh.verify_husky(prep.scene, prep.predict, prep.controllers[name], res["x_cf"],
                                lay, poses, goals, cfg.verify, key=k_v)
            recon = vh.verify_husky(prep.scene, prep.predict, prep.controllers[name],
                                    recon_x[scene_idx], lay, poses, goals, cfg.verify,
                                    key=k_r)
        row = _latent_row(res, v, recon, prep, sc, recon_x, goals, th, pair_regime, t_call,
                          first=name == controllers[0])
        if space == "both":
            results["controllers"][name]["latent"] = row
        else:
            results["controllers"][name] = row
        arrays.update({f"{name}_counterfactuals": res["x_cf"], f"{name}_z": res["z"],
                       f"{name}_prediction": res["prediction"],
                       f"{name}_prediction0": res["prediction0"],
                       f"{name}_improved": v["improved"], f"{name}_realisable": v["realisable"],
                       f"{name}_driven_before": v["driven_before"],
                       f"{name}_driven_after": v["driven_after"]})
        log(f"[husky] controller {name}: goal error {row['goal_error_before']:.2f} -> "
            f"{row['goal_error_after']:.2f} m (prediction), L_g {row['l_g']:.4f}, verified "
            f"closed-loop improvement {row['verified_improvement_rate']:.2f}, unrealisable "
            f"{row['unrealisable_rate']:.2f}, +{row['modifications']['added']:.2f} "
            f"-{row['modifications']['removed']:.2f} ~{row['modifications']['moved']:.2f}")
        _figure(cfg, prep, out / f"counterfactuals_{name}.png", sc, scene_idx, goals, th, res, v,
                name)
    if len(controllers) == 1:
        results.update({k: v for k, v in results["controllers"][controllers[0]].items()})
        results["controller"] = controllers[0]
    results["timings_s"] = {**stages.timings_s, "total_s": round(time.perf_counter() - t_start,
                                                                  3)}
    results["config"] = dataclasses.asdict(cfg)
    write_npz(out / "counterfactuals.npz", **arrays)
    write_json(out / "results.json", results)
    return results


def _select(d: dict, mask) -> dict:
    def one(v):
        if v is None:  # e.g. SearchResult.restart without restarts
            return None
        if isinstance(v, dict):
            return _select(v, mask)
        if dataclasses.is_dataclass(v):  # a Layout batch
            return jax.tree.map(lambda a: np.asarray(a)[mask], v)
        return np.asarray(v)[mask]
    return {k: one(v) for k, v in d.items()}


def _reconstructions(prep: Prepared, x):
    """D(E(x)): the search's start, verified as a baseline (it should improve nothing)."""
    mean, _ = prep.vae.apply({"params": prep.vae_params}, jnp.asarray(x), method="encode")
    return np.asarray(prep.vae.apply({"params": prep.vae_params}, mean, method="decode"))


def _critic_means(prep: Prepared, x, rec, x_cf) -> dict:
    p = lambda a: float(jnp.mean(jax.nn.sigmoid(prep.critic(prep.critic_params,  # noqa: E731
                                                             jnp.asarray(a)))))
    return {"originals": p(x), "reconstructions": p(rec), "counterfactuals": p(x_cf)}


def _figure(cfg: Config, prep: Prepared, path, sc, scene_idx, goals, th, res, v, name):
    """Originals (top, with P's next positions in yellow and the goal in red) and their
    counterfactuals (bottom), one instance per column: the first scenarios of every regime in
    turn, the goals cycling through the grid."""
    k = cfg.n_figure
    thetas = np.unique(th)
    regime = sc["regime"][scene_idx]
    picks = []
    for j in range(k):
        r = hk.REGIMES[j % len(hk.REGIMES)]
        scenes = np.unique(scene_idx[regime == r])
        s = scenes[(j // len(hk.REGIMES)) % len(scenes)]
        picks.append(int(np.nonzero((scene_idx == s) & (th == thetas[j % len(thetas)]))[0][0]))
    picks = np.asarray(picks)
    size = cfg.scene.image_size
    px = lambda p: hk.robot_to_pixel(cfg.scene, np.asarray(p).reshape(-1, 5, 2), size)  # noqa
    caps = [f"θ={th[i]:+.0f}° {'improved' if v['improved'][i] else 'not improved'}"
            + ("" if v["realisable"][i] else "\nunrealisable")
            + f"\n+{v['added'][i]} -{v['removed'][i]} ~{v['moved'][i]}" for i in picks]
    plots.husky_counterfactuals(
        sc["images"][scene_idx[picks]], res["x_cf"][picks], px(res["prediction0"][picks]),
        px(res["prediction"][picks]), px(goals[picks]), path, captions=caps,
        title=f"controller {name} ({CONTROLLERS[name]}): originals with its predicted next "
              f"positions (yellow) and the goal (red); below, the counterfactuals")
