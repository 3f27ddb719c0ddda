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
from cgen_jax.data.common import as_float
from cgen_jax.io import OMIT_DEFAULT, write_json, write_npz
from cgen_jax.losses import check_weight
from cgen_jax.pipelines.common import Stages, device_kind, pick, provenance, resumable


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
    test_x: np.ndarray | None = None  # the report split (``Config.report_split="test"``)
    test_y: np.ndarray | None = None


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
    kind_g: str = "mse"  # d_g: "mse" (the paper), "bce" or "l1+l2"
    kind_c: str = "mse"  # d_c of G's C term: "mse" (the paper), "bce" (non-saturating), "hinge"
    c_noise_std: float = 0.0  # Gaussian noise augmentation of C's pre-training images
    c_shift_px: int = 0  # random shifts (up to this many pixels) of C's pre-training images
    # The game. "paper": C, pre-trained target vs rest, is both the class signal and the
    # adversary (real target-class images vs G's); L = (1-α)·L_g + α·L_c. "critic": C stays
    # frozen as the class signal (the predictor slot, wanted output 1) and a critic D, trained
    # from scratch on real images vs G's, prices realism: L = (1-α)·L_g + w_D·L_D + α·L_class.
    method: str = "paper"
    # G: "autoencoder" (the paper), "masked_residual" (nets.MaskedResidualGenerator) or
    # "latent_shift" (nets.LatentShiftGenerator: decoded edits, its autoencoder frozen).
    generator: str = "autoencoder"
    # The game's judges, the class classifier C and the critic (None: ``arch``, as G).
    clf_arch: nets.ConvArch | None = dataclasses.field(default=None, metadata=OMIT_DEFAULT)
    g_pretrain_data: str = "original"  # G's pre-training images: "original" class or "all"
    critic_loss: str = "bce"  # the discriminator's loss: "bce" (the paper) or "hinge"
    r1_gamma: float = 0.0  # R1 penalty weight on the discriminator (0: none)
    critic_weight: float = 0.1  # w_D, method "critic"
    critic_real: str = "target"  # the critic's real images: "target" class or "all"
    # Method "critic", the frozen class classifier's term: "probability": (P(target) - 1)²;
    # "margin": softplus(class_margin - logit)², strong while C says "original" and near zero
    # once C is sure enough, so G stops editing there (a minimal-edit price).
    class_loss: str = "probability"
    class_margin: float = 2.0
    n_classifiers: int = 1  # method "critic": the class term averages this many C's
    proximity_ref: bool = False  # L_g also against G₀(x), the pre-trained reconstruction
    # L_g also prices identity (losses.identity_hinge, with this weight; 0: not): each
    # counterfactual nearer its own original than identity_ratio times any other of the batch.
    identity_weight: float = dataclasses.field(default=0.0, metadata=OMIT_DEFAULT)
    identity_ratio: float = dataclasses.field(default=0.8, metadata=OMIT_DEFAULT)
    # The latent-shift G only: L_g also prices counterfactuals whose code (G's frozen encoder
    # applied to x') lies far from every real target's (losses.code_prior_hinge against the
    # codes of the training targets, scaled by their own median nearest-neighbour distance),
    # with this weight (0: not).
    code_prior_weight: float = dataclasses.field(default=0.0, metadata=OMIT_DEFAULT)
    # L_g also prices the original's ink taken away (losses.erased, a one-sided L1) with this
    # weight (0: not): a 0 made an 8 should keep its stroke and only add.
    erase_weight: float = dataclasses.field(default=0.0, metadata=OMIT_DEFAULT)
    # The latent-shift G only: edits that only add, x' = max(x, clip(x + edit)) (a 0 made an 8
    # keeps every pixel of its stroke; nets.LatentShiftGenerator.add_only).
    add_only: bool = dataclasses.field(default=False, metadata=OMIT_DEFAULT)
    g_average: float | None = None  # G's params averaged over rounds with this decay
    # The second oracle (a ResNet, nets.ResNetClassifier) and its training augmentation.
    oracle2_widths: tuple[int, ...] = (16, 32, 64)
    oracle2_shift_px: int = 2
    oracle2_flip: bool = False
    oracle2_stem_stride: int = dataclasses.field(default=1, metadata=OMIT_DEFAULT)
    oracle2_norm: bool = dataclasses.field(default=False, metadata=OMIT_DEFAULT)
    # The ResNet oracle's epochs (None: oracle_epochs).
    oracle2_epochs: int | None = dataclasses.field(default=None, metadata=OMIT_DEFAULT)
    # The IM autoencoders' optimisation steps, the same for all three (target class, original
    # class, all data). None: as many as im_ae_epochs epochs of the whole training split take.
    im_ae_steps: int | None = None
    n_figure: int = 10
    max_eval: int | None = None  # cap on held-out originals evaluated (None = all)
    # Train on the first this many training images only (None = all): the tiny presets' cap,
    # which keeps a smoke run's epochs short; the classes stay as the split orders them.
    max_train: int | None = dataclasses.field(default=None, metadata=OMIT_DEFAULT)
    # The originals evaluated: "val" (the split tuning looks at) or "test" (CelebA's official
    # test partition; MNIST: half of the validation split, drawn once with a fixed seed, that
    # tuning never sees; the other half is then the validation split).
    report_split: str = "val"
    # Choose α on the validation split (report_split "test" only): G is trained at each of
    # these, and the run keeps the one with the highest validity by both oracles on the
    # validation originals among those with identity retrieval >= select_min_retrieval and not
    # collapsed (else among those not collapsed, else among those with that retrieval, else
    # all; ``choose_alpha``). (): α as given.
    alpha_select: tuple[float, ...] = dataclasses.field(default=(), metadata=OMIT_DEFAULT)
    select_min_retrieval: float = dataclasses.field(default=0.9, metadata=OMIT_DEFAULT)
    # The latent-shift G only: also choose, with α, the factor t on its trained shift
    # (``nets.LatentShiftGenerator.edit_scale``: x' = clip(x + Dec(z + t·δ(z)) - Dec(z))) among
    # these on the validation split; an evaluation-time choice, G's training is unchanged.
    # (): t = 1, as trained.
    edit_scales: tuple[float, ...] = dataclasses.field(default=(), metadata=OMIT_DEFAULT)

    # __post_init__ is 63 lines: one check a line, each with its one-line error; grouping them
    # would hide none.
    def __post_init__(self):
        if self.dataset not in ("mnist", "celeba"):
            raise ValueError(f"dataset must be 'mnist' or 'celeba', got {self.dataset!r}")
        check_weight("alpha", self.alpha)
        for a in self.sweep_alphas:
            check_weight("sweep alpha", a)
        for a in self.alpha_select:
            check_weight("alpha_select value", a)
        if (self.alpha_select or self.edit_scales) and self.report_split != "test":
            raise ValueError("alpha_select and edit_scales choose on the validation split, so "
                             "the report must be on another: set report_split='test'")
        if self.edit_scales and self.generator != "latent_shift":
            raise ValueError(f"edit_scales scale the latent-shift generator's shift; generator "
                             f"is {self.generator!r}: set generator='latent_shift' or drop them")
        for t in self.edit_scales:
            if not (np.isfinite(t) and t > 0):
                raise ValueError(f"edit_scales must be positive and finite, got {t}")
        if not 0 <= self.select_min_retrieval <= 1:
            raise ValueError(f"select_min_retrieval must be in [0, 1], got "
                             f"{self.select_min_retrieval}")
        for f, ok in (("kind_g", ("mse", "bce", "l1+l2")), ("kind_c", ("mse", "bce", "hinge")),
                      ("method", ("paper", "critic")),
                      ("generator", ("autoencoder", "masked_residual", "latent_shift")),
                      ("g_pretrain_data", ("original", "all")),
                      ("critic_loss", ("bce", "hinge")), ("critic_real", ("target", "all")),
                      ("class_loss", ("probability", "margin")),
                      ("report_split", ("val", "test"))):
            if getattr(self, f) not in ok:
                raise ValueError(f"{f} must be one of {', '.join(ok)}; got {getattr(self, f)!r}")
        check_weight("critic_weight", self.critic_weight)
        cgen.check_identity(self.identity_weight, self.identity_ratio)
        cgen.check_price("code_prior_weight", self.code_prior_weight)
        cgen.check_price("erase_weight", self.erase_weight)
        if self.add_only and self.generator != "latent_shift":
            raise ValueError(f"add_only is a form of the latent-shift generator; generator is "
                             f"{self.generator!r}: set generator='latent_shift' or add_only=False")
        if self.code_prior_weight and self.generator != "latent_shift":
            raise ValueError(f"code_prior_weight prices codes of the latent-shift generator's "
                             f"encoder; generator is {self.generator!r}: set "
                             f"generator='latent_shift' or code_prior_weight=0")
        cgen.check_average(self.g_average)
        if self.n_classifiers < 1 or (self.n_classifiers > 1 and self.method == "paper"):
            raise ValueError(f"n_classifiers must be 1, or more with method 'critic'; got "
                             f"{self.n_classifiers} with method {self.method!r}")
        if self.oracle2_epochs is not None and self.oracle2_epochs < 1:
            raise ValueError(f"oracle2_epochs must be a positive integer or None, got "
                             f"{self.oracle2_epochs}")
        if self.max_train is not None and (not isinstance(self.max_train, int)
                                           or isinstance(self.max_train, bool)
                                           or self.max_train < 2):
            raise ValueError(f"max_train must be an integer >= 2 or None (all), got "
                             f"{self.max_train}")
        if self.oracle2_stem_stride < 1:
            raise ValueError(f"oracle2_stem_stride must be >= 1, got {self.oracle2_stem_stride}")
        if self.clf_arch is not None and self.clf_arch.image_shape != self.arch.image_shape:
            raise ValueError(f"clf_arch takes {self.clf_arch.image_shape} images but arch takes "
                             f"{self.arch.image_shape}; build both for the same image size")
        if self.c_shift_px < 0:
            raise ValueError(f"c_shift_px must be >= 0, got {self.c_shift_px}")
        for f in ("batch_size", "ae_epochs", "clf_epochs", "oracle_epochs", "im_ae_epochs",
                  "rounds", "g_epochs", "c_epochs", "n_figure"):
            if getattr(self, f) < (1 if f in ("batch_size", "n_figure", "rounds") else 0):
                raise ValueError(f"{f} must be a positive integer, got {getattr(self, f)}")

    @property
    def c_arch(self) -> nets.ConvArch:
        """The networks of C and the critic: ``clf_arch``, else ``arch``."""
        return self.clf_arch or self.arch


# The paper's game as far as the paper gives it (Sec. 3): MSE for d_g and d_c, α = 0.8, one
# generator epoch then one classifier epoch, Adam at its usual 1e-3 for both, C's pre-training
# plain. Nothing added; whatever it yields is reported, on the same test originals as the
# improved presets' (nothing is tuned, so the split only sets which originals are scored).
PAPER_GAME = dict(kind_g="mse", kind_c="mse", alpha=0.8, g_epochs=1, c_epochs=1, g_lr=1e-3,
                  c_lr=1e-3, c_noise_std=0.0, method="paper", generator="autoencoder",
                  report_split="test")
# Until 2026-12-17 the paper presets reported on the validation originals.
# Until 2026-12-15 the "paper" presets added three generator epochs per round, Adam steps of
# 3e-5 in the alternation and Gaussian noise on C's pre-training images (0.3 MNIST, 0.1
# CelebA); docs/LOG.md (at d6bda9f) keeps those runs under their settings.

# The improved game (trials in docs/LOG.md at d6bda9f; each deviation from PAPER_GAME listed in
# docs/guide.md): a critic trained from scratch on real digits/faces vs G's (hinge, R1) beside the
# frozen class classifier C (trained with shifts), decoded edits (the latent-shift generator
# on a frozen autoencoder of all training images), L1 + L2 proximity, α = 0.5, Adam 3e-4, G
# averaged over rounds, reported on the held-out test split.
IMPROVED_GAME = dict(method="critic", generator="latent_shift", g_pretrain_data="all",
                     kind_g="l1+l2", kind_c="bce", critic_loss="hinge", r1_gamma=1.0,
                     critic_weight=0.1, critic_real="all", g_epochs=1, c_epochs=1, g_lr=3e-4,
                     c_lr=3e-4, c_shift_px=2, g_average=0.8, alpha=0.5, report_split="test")

# MNIST's prices of shape and identity for the improved game (docs/LOG.md at d6bda9f, "A code prior
# and an erase price" and "Session 19"; each listed in docs/guide.md): the identity price (w 40,
# margin ρ 0.6: each counterfactual nearer its own zero than 0.6 times any other's), the code
# prior (w 1: x' should encode near some real eight), the erase price (w 10: keep the zero's
# ink), with α and the latent shift's factor t chosen on the validation half among candidates
# with retrieval ≥ 0.95 there (a margin over the 0.9 bar: validation's 0.91 fell to 0.84 on
# the held-out half). Until 2026-12-17 (session 18) ρ was 0.8, the erase price 3 and the
# selection's retrieval floor 0.9; before that the MNIST improved presets had none of these
# (α 0.5 as given; improved_gpu chose α among 0.5 / 0.6 / 0.7 with 32-64 networks everywhere,
# 60 autoencoder epochs and 30-epoch IM autoencoders).
MNIST_SHAPE = dict(identity_weight=40.0, identity_ratio=0.6, code_prior_weight=1.0,
                   erase_weight=10.0, select_min_retrieval=0.95,
                   alpha_select=(0.7, 0.75, 0.8), edit_scales=(1.0, 1.125, 1.25, 1.375, 1.5))
# The GPU preset's wide G (32-64) can edit more gently at a given t, so its t reaches 2, and its
# erase price stays 3: at 10 its seed 1 was flagged (universality 0.61), at 3 none of the three
# (CPU stand-ins on cached pre-training; docs/LOG.md at d6bda9f, "Session 19").
MNIST_GPU_SHAPE = MNIST_SHAPE | dict(erase_weight=3.0,
                                     edit_scales=(1.0, 1.125, 1.25, 1.375, 1.5, 1.75, 2.0))

# The second oracle of the improved CelebA presets: a stride-2 stem, four stages, GroupNorm
# and flips; the plain form learns 64-px faces too slowly to judge them (nets.ResNetClassifier).
CELEBA_ORACLE2 = dict(oracle2_widths=(16, 32, 64, 128), oracle2_stem_stride=2, oracle2_norm=True,
                      oracle2_flip=True)

# "quick": CPU-sized, with d_g = BCE (the paper's loss option), which keeps the original's
# strokes: with MSE for both distances the (1-α) = 0.2 weight of a per-pixel-mean d_g is too
# weak at α = 0.8 and G erases parts of the digit (docs/LOG.md at d6bda9f reports both). "paper":
# the paper's game (PAPER_GAME) with larger networks, for a GPU. "tiny": tests and smoke runs.

# CelebA's `improved`, CPU-sized in time, not in G: the GPU preset's autoencoder (width 32,
# latent 128, 40 epochs), whose edits differ per face where width 8 or 16, or 20 epochs, paste
# one smear on all (docs/LOG.md at d6bda9f), with its convolutions as matrix products (the
# same functions of the same params, 20x faster on XLA:CPU at width 32); C and the critic at
# width 8 (4x wider: the same on the smile; the glasses flagged at either width), α chosen on
# validation, no sweep.
CELEBA_IMPROVED = Config(nets.rgb64_arch(32, 128, "matmul"), nets.rgb64_arch(16, 64, "matmul"),
                         "celeba", clf_arch=nets.rgb64_arch(8, 64, "matmul"), ae_epochs=40,
                         clf_epochs=3, oracle_epochs=4, im_ae_epochs=2, rounds=8,
                         sweep_alphas=(), alpha_select=(0.5, 0.6, 0.7), c_noise_std=0.1,
                         oracle2_epochs=8, **IMPROVED_GAME, **CELEBA_ORACLE2)


PRESETS: dict[str, dict[str, Config]] = {
    "mnist": {
        "quick": Config(nets.mnist_arch(16, 32), nets.mnist_arch(24, 32), ae_epochs=30,
                        clf_epochs=3, oracle_epochs=4, im_ae_epochs=5, rounds=6,
                        kind_g="bce", c_noise_std=0.3),
        "paper": Config(nets.mnist_arch(32, 64), nets.mnist_arch(32, 64), ae_epochs=60,
                        clf_epochs=10, oracle_epochs=10, im_ae_epochs=30, rounds=4, **PAPER_GAME,
                        sweep_alphas=(0.0, 0.1, 0.2, 0.4, 0.6, 0.8, 0.9, 0.95, 1.0)),
        # The improved game, CPU-sized (about 13 min on two cores), with MNIST's shape prices.
        "improved": Config(nets.mnist_arch(16, 32), nets.mnist_arch(24, 32), ae_epochs=10,
                           clf_epochs=3, oracle_epochs=4, im_ae_epochs=5, rounds=16,
                           c_noise_std=0.3, sweep_alphas=(0.4, 0.6), sweep_rounds=16,
                           **IMPROVED_GAME, **MNIST_SHAPE),
        # The same game at the width of the session-13/15 trials: G's autoencoder 32-64 wide
        # (30 epochs), C and the critic 16-32, both oracles 10 epochs; no sweep. Measured on
        # the CPU (40 min there from scratch; docs/LOG.md at d6bda9f); on one H100,
        # docs/results/mnist_gpu_seeds.
        "improved_gpu": Config(nets.mnist_arch(32, 64), nets.mnist_arch(24, 32), ae_epochs=30,
                               clf_arch=nets.mnist_arch(16, 32), clf_epochs=3,
                               oracle_epochs=10, oracle2_epochs=10, im_ae_epochs=5, rounds=16,
                               c_noise_std=0.3, sweep_alphas=(), sweep_rounds=16,
                               **IMPROVED_GAME, **MNIST_GPU_SHAPE),
        "tiny": Config(nets.mnist_arch(4, 8), nets.mnist_arch(4, 8), batch_size=32,
                       ae_epochs=1, clf_epochs=1, oracle_epochs=1, im_ae_epochs=1, rounds=1,
                       g_epochs=1, sweep_alphas=(0.2, 0.8), sweep_rounds=1, n_figure=4,
                       max_eval=32, kind_g="bce", c_noise_std=0.3, oracle2_widths=(4, 8),
                       im_ae_steps=20, max_train=2000),
    },
    "celeba": {
        "quick": Config(nets.rgb64_arch(8, 64), nets.rgb64_arch(16, 64), "celeba", ae_epochs=6,
                        clf_epochs=3, oracle_epochs=4, im_ae_epochs=2, rounds=3, g_epochs=2,
                        sweep_alphas=(0.2, 0.8, 0.95), sweep_rounds=3, kind_g="bce",
                        c_noise_std=0.1),
        "paper": Config(nets.rgb64_arch(32, 128), nets.rgb64_arch(32, 128), "celeba",
                        ae_epochs=40, clf_epochs=10, oracle_epochs=10, im_ae_epochs=20, rounds=6,
                        **PAPER_GAME, sweep_alphas=(0.0, 0.2, 0.5, 0.8, 0.9, 0.95, 1.0),
                        sweep_rounds=6),
        "improved": CELEBA_IMPROVED,
        # The CPU default, sized to 15 minutes on a 2-core CPU: `improved` with G's autoencoder
        # pre-trained 12 epochs (not 40), 4 rounds (not 8) and α fixed at 0.7, which every
        # selection of `improved` / `improved_gpu` chose. Real at its size, and it says what
        # it cannot do: an autoencoder trained this briefly edits every face alike, and the run
        # flags itself collapsed (docs/RESULTS.md); `improved` (31 to 53 min) is the CPU
        # preset whose smiles are not.
        "cpu": dataclasses.replace(CELEBA_IMPROVED, ae_epochs=12, rounds=4, alpha_select=(),
                                   alpha=0.7),
        # The GPU preset. What it cannot do: Eyeglasses is flagged collapsed on 2 of 3 seeds
        # (one pair of frames alike on every face; docs/results/celeba_eyeglasses_gpu_seeds),
        # where the smile is not on any (celeba_smiling_gpu_seeds).
        "improved_gpu": Config(nets.rgb64_arch(32, 128), nets.rgb64_arch(32, 128), "celeba",
                               ae_epochs=40, clf_epochs=10, oracle_epochs=10, im_ae_epochs=20,
                               rounds=8, sweep_alphas=(0.3, 0.7), sweep_rounds=8,
                               c_noise_std=0.1, alpha_select=(0.5, 0.6, 0.7), **IMPROVED_GAME,
                               **CELEBA_ORACLE2),
        # tiny (tests): the critic game with the masked residual generator, so the tests run
        # both games (MNIST tiny plays the paper's); C and the critic apart from G, as products.
        "tiny": Config(nets.rgb64_arch(4, 8), nets.rgb64_arch(4, 8), "celeba", batch_size=16,
                       ae_epochs=1, clf_epochs=1, oracle_epochs=1, im_ae_epochs=1, rounds=1,
                       g_epochs=1, sweep_alphas=(0.8,), sweep_rounds=1, n_figure=4,
                       max_eval=16, kind_g="l1+l2", method="critic",
                       generator="masked_residual", critic_loss="hinge", kind_c="bce",
                       clf_arch=nets.rgb64_arch(6, 8, "matmul"),
                       critic_real="all", oracle2_widths=(4, 8), oracle2_flip=True,
                       oracle2_stem_stride=2, oracle2_norm=True,
                       im_ae_steps=20, max_train=640),
    },
}



def add_alpha_arguments(p) -> None:
    """``--alpha``, ``--alpha-select`` and ``--select-min-retrieval`` on an experiment's
    argparse parser."""
    p.add_argument("--alpha", type=float, default=None,
                   help="classifier weight α (default: the preset's, 0.8; the improved "
                        "presets choose it on validation, and a given --alpha replaces the "
                        "choice)")
    p.add_argument("--alpha-select", type=float, nargs="+", default=None, metavar="ALPHA",
                   help="choose α among these on the validation split (the report on the test "
                        "split, as the improved presets do); the chosen α and every "
                        "candidate's scores go to results.json")
    p.add_argument("--select-min-retrieval", type=float, default=None, metavar="R",
                   help="the selection keeps only candidates whose validation identity "
                        "retrieval@1 is at least R (default: the preset's, 0.9, MNIST's "
                        "improved presets 0.95, a margin over the 0.9 bar the report is held "
                        "to)")


def alpha_overrides(args) -> dict:
    """The ``get_config`` overrides that ``add_alpha_arguments``' flags give."""
    return {"alpha": args.alpha,
            "alpha_select": None if args.alpha_select is None else tuple(args.alpha_select),
            "select_min_retrieval": args.select_min_retrieval}


def get_config(dataset: str, preset: str, **overrides) -> Config:
    """A preset of ``dataset`` with fields overridden (``alpha=...``; a given ``alpha`` also
    drops the preset's ``alpha_select``); unknown names give a one-line error."""
    if dataset not in PRESETS:
        raise ValueError(f"unknown dataset {dataset!r}; choose one of {', '.join(PRESETS)}")
    if overrides.get("alpha") is not None:
        if overrides.get("alpha_select"):
            raise ValueError("give alpha or alpha_select, not both")
        overrides["alpha_select"] = ()  # a given α replaces a preset's selection
    return pick(PRESETS[dataset], preset, **overrides)


# ----------------------------------------------------------------------------- tasks


MNIST_TEST_SEED = 20261215  # the one draw that sets MNIST's report half aside


def mnist_task(data, original: int = 0, target: int = 8, *,
               held_out: bool = False) -> ClassTask:
    """The paper's MNIST question (0 -> 8 by default) from a ``cgen_jax.data.MNIST``.

    ``held_out``: split the validation set in two halves by one fixed permutation
    (``MNIST_TEST_SEED``): the first half stays the validation split, the second becomes the
    report (test) split that tuning never sees."""
    for name, d in (("original", original), ("target", target)):
        if d not in range(10):
            raise ValueError(f"{name} digit must be 0..9, got {d}")
    if original == target:
        raise ValueError(f"original and target digits are both {original}; choose two digits")
    vx, vy, tx, ty = data.val_x, data.val_y, None, None
    if held_out:
        perm = np.random.default_rng(MNIST_TEST_SEED).permutation(len(vx))
        keep, test = np.sort(perm[: len(vx) // 2]), np.sort(perm[len(vx) // 2:])
        vx, vy, tx, ty = vx[keep], vy[keep], vx[test], vy[test]
    return ClassTask("mnist", data.train_x, data.train_y, vx, vy, original, target, 10,
                     tuple(str(d) for d in range(10)), tx, ty)


def celeba_task(data) -> ClassTask:
    """No-attribute -> attribute (e.g. no glasses -> glasses) from a ``cgen_jax.data.CelebA``;
    the official validation partition is held out for evaluation."""
    a = data.attribute
    return ClassTask(f"celeba-{a.lower()}", data.train_x, data.train_y, data.val_x, data.val_y,
                     0, 1, 2, (f"no {a}", a), data.test_x, data.test_y)


def load_task(cfg: Config, data_dir=None, *, seed: int = 0, download: bool = True,
              progress: bool = True) -> ClassTask:
    """The task ``cfg`` names, from ``data_dir`` (else ``$CGEN_DATA_DIR``, then the cache)."""
    from cgen_jax.data import load_celeba, load_mnist

    if cfg.dataset == "mnist":
        return mnist_task(load_mnist(data_dir, download=download, seed=seed), cfg.original,
                          cfg.target, held_out=cfg.report_split == "test")
    return celeba_task(load_celeba(data_dir, attribute=cfg.attribute,
                                   image_size=cfg.arch.image_shape[0], progress=progress))


def _report_originals(task: ClassTask, cfg: Config, cls: int | None = None,
                      split: str | None = None) -> np.ndarray:
    """The original-class (or ``cls``) images evaluated, at most ``cfg.max_eval``: of the
    report split (``cfg.report_split``) or of ``split`` ("val" / "test")."""
    cls = task.original if cls is None else cls
    if (split or cfg.report_split) == "test":
        if task.test_x is None:
            raise ValueError(f"{task.name}: report_split='test' but the task has no test split; "
                             "build it with mnist_task(..., held_out=True) or use 'val'")
        x, y = task.test_x, task.test_y
    else:
        x, y = task.val_x, task.val_y
    return x[y == cls][: cfg.max_eval]


def _check_task(task: ClassTask, cfg: Config) -> None:
    splits = ("train", "val") + (("test",) if task.test_x is not None else ())
    for name in (f"{s}_x" for s in splits):
        x = getattr(task, name)
        ok = x.ndim == 4 and (x.dtype == np.uint8 or (np.isfinite(x).all() and x.min() >= 0
                                                      and x.max() <= 1))
        if not ok:
            raise ValueError(f"{task.name}: {name} must be finite NHWC images in [0, 1] (or "
                             f"uint8), got shape {x.shape}; rescale the data")
        if tuple(x.shape[1:]) != tuple(cfg.arch.image_shape):
            raise ValueError(f"{task.name}: {name} images are {x.shape[1:]}, the config's nets "
                             f"take {cfg.arch.image_shape}; resize or pick another preset")
    for split in splits:
        y = getattr(task, f"{split}_y")
        for c in (task.original, task.target):
            if not np.any(y == c):
                raise ValueError(f"{task.name}: no {task.class_names[c]!r} images in the {split} "
                                 "split; check the labels or the class choice")
    if cfg.code_prior_weight and np.sum(task.train_y == task.target) < 2:
        raise ValueError(f"{task.name}: the code prior needs at least 2 training "
                         f"{task.class_names[task.target]!r} images; add some or set "
                         f"code_prior_weight=0")


# ----------------------------------------------------------------------------- stages


class Judges(NamedTuple):
    """What evaluates counterfactuals and is never seen by cGen: two oracles of different
    architectures, the IM1/IM2 autoencoders (target class, original class, all data) and the
    all-data autoencoder's encoder (the latent space of identity retrieval)."""

    oracle_labels: object  # (x [N, ...]) -> int labels [N]: the CNN oracle
    oracle2_labels: object  # the ResNet oracle, trained with augmentation
    autoencoders: dict  # name -> (x [N, ...]) -> reconstruction [N, ...]
    encode: object  # (x) -> AE_all latents [N, latent_dim]
    report: dict
    params: dict  # checkpoint name -> params


def _train_oracle(module, task: ClassTask, cfg: Config, k_init, k_train, desc: str,
                  progress: bool, epochs: int, **augment):
    state = train.create_state(module, k_init, task.train_x[:1], cfg.lr)
    state, hist = train.train_classifier(
        state, task.train_x, task.train_y, k_train, epochs=epochs,
        batch_size=cfg.batch_size, num_classes=task.num_classes, desc=desc, progress=progress,
        **augment)
    predict = train.make_predict(module)

    def labels(x):
        return np.asarray(train.predict_labels(predict(state.params, x)))

    val_pred = labels(task.val_x)
    recall = {task.class_names[c]: float(np.mean(val_pred[task.val_y == c] == c))
              for c in range(task.num_classes) if np.any(task.val_y == c)}
    report = {"val_accuracy": float(np.mean(val_pred == task.val_y)),
              "val_balanced_accuracy": float(np.mean(list(recall.values()))),
              "val_recall": recall,
              "train_history": hist}
    return labels, report, state.params


def _train_judges(task: ClassTask, cfg: Config, keys: dict, progress: bool) -> Judges:
    oracle = nets.Classifier(cfg.oracle_arch, num_outputs=task.num_classes, hidden=128)
    o_labels, o_report, o_params = _train_oracle(oracle, task, cfg, keys["o_init"],
                                                 keys["o_train"], "oracle", progress,
                                                 cfg.oracle_epochs)
    resnet = nets.ResNetClassifier(cfg.arch.image_shape, cfg.oracle2_widths, task.num_classes,
                                   cfg.oracle2_stem_stride, cfg.oracle2_norm)
    o2_labels, o2_report, o2_params = _train_oracle(
        resnet, task, cfg, keys["o2_init"], keys["o2_train"], "oracle 2 (ResNet)", progress,
        cfg.oracle_epochs if cfg.oracle2_epochs is None else cfg.oracle2_epochs, noise_std=0.05,
        shift_px=cfg.oracle2_shift_px, flip=cfg.oracle2_flip)
    im_params, autoencoders, encode, steps = train_im_autoencoders(task, cfg, keys, progress)
    report = {**o_report, "oracle2": o2_report, "im_autoencoder_steps": steps}
    return Judges(o_labels, o2_labels, autoencoders, encode, report,
                  {"oracle": o_params, "oracle2": o2_params, **im_params})


def im_autoencoder_steps(task: ClassTask, cfg: Config) -> int:
    """The optimisation steps of each IM autoencoder: ``cfg.im_ae_steps``, else those of
    ``im_ae_epochs`` epochs of the whole training split (full batches), so that AE_target,
    AE_original and AE_all are fitted equally long however few images a class has."""
    if cfg.im_ae_steps is not None:
        return cfg.im_ae_steps
    return cfg.im_ae_epochs * train.batches_per_epoch(len(task.train_x), cfg.batch_size)


def train_im_autoencoders(task: ClassTask, cfg: Config, keys: dict, progress: bool):
    """The IM1 / IM2 autoencoders of the target class, the original class and all training
    images, each trained ``im_autoencoder_steps`` steps. Returns ``(params, autoencoders,
    encode, steps)``: params by checkpoint name, name -> reconstruction function, AE_all's
    encoder and the steps each took (name -> count, read from its optimiser state)."""
    G = nets.Autoencoder(cfg.arch)
    g_predict, g_encode = train.make_predict(G), train.make_predict(G, method="encode")
    data = {"target": task.train_x[task.train_y == task.target],
            "original": task.train_x[task.train_y == task.original], "all": task.train_x}
    n_steps = im_autoencoder_steps(task, cfg)
    params, autoencoders, steps = {}, {}, {}
    for (name, x), k_init, k_train in zip(data.items(), jax.random.split(keys["im_init"], 3),
                                          jax.random.split(keys["im_train"], 3)):
        s = train.create_autoencoder_state(G, k_init, x, cfg.lr)
        s, _ = train.train_autoencoder(s, x, k_train, epochs=cfg.im_ae_epochs, steps=n_steps,
                                       batch_size=cfg.batch_size, desc=f"AE_{name}",
                                       progress=progress)
        params[f"ae_{name}"], steps[name] = s.params, int(s.step)
        autoencoders[name] = functools.partial(g_predict, s.params)
    return params, autoencoders, functools.partial(g_encode, params["ae_all"]), steps


def _validity(x, target: int, judges: Judges) -> dict:
    """The share of ``x`` each oracle, and both, call ``target``."""
    ok1, ok2 = judges.oracle_labels(x) == target, judges.oracle2_labels(x) == target
    return {"validity": float(ok1.mean()), "validity_oracle2": float(ok2.mean()),
            "validity_both": float((ok1 & ok2).mean())}


def _evaluate(x, x_cf, x_g0, target: int, judges: Judges) -> dict:
    """All metrics of counterfactuals ``x_cf`` of originals ``x`` (``cgen_jax.metrics``);
    ``x_g0`` = G₀(x), the pre-trained generator's reconstruction, is the reference of the
    residuals Δ = x' - G₀(x)."""
    x, x_cf, x_g0 = (np.asarray(a, np.float32) for a in (x, x_cf, x_g0))
    rec_t, rec_o, rec_a = (judges.autoencoders[k](x_cf) for k in ("target", "original", "all"))
    im1 = metrics.im1_per_image(x_cf, rec_t, rec_o)
    im2 = metrics.im2_per_image(x_cf, rec_t, rec_a)
    shared = metrics.mean_residual(x_cf, x_g0)
    x_moved = np.clip(x + shared, 0.0, 1.0).astype(np.float32)
    res = {
        **_validity(x_cf, target, judges),
        "proximity_l1": metrics.proximity_l1(x, x_cf),
        "proximity_l2": metrics.proximity_l2(x, x_cf),
        "sparsity": metrics.sparsity(x, x_cf),
        "im1": float(im1.mean()), "im1_median": float(np.median(im1)),
        "im2": float(im2.mean()), "im2_median": float(np.median(im2)),
        "identity_retrieval_pixel": metrics.identity_retrieval(x, x_cf),
        "identity_retrieval_latent": metrics.identity_retrieval(judges.encode(x),
                                                                judges.encode(x_cf)),
        "residual_universality": metrics.residual_universality(x_cf, x_g0),
        "residual_universality_core": metrics.core_universality(x_cf, x_g0),
        "transplant_validity": float(np.mean(judges.oracle_labels(x_moved) == target)),
        "diversity": metrics.diversity(x, x_cf),
    }
    if x.shape[-1] == 1:  # digits: the strokes' shape, judged by no network
        res["holes"] = metrics.hole_shares(x_cf)
        res["stroke_kept"] = metrics.stroke_kept(x, x_cf)
        # the outline within 1 px: per zero, its share ≥ 0.9; chance: against another zero's
        kept = metrics.outline_kept(x, x_cf)
        res["outline_kept"] = float(kept.mean())
        res["outline_kept_share"] = float(np.mean(kept >= 0.9))
        res["outline_kept_other"] = float(metrics.outline_kept(x, np.roll(x_cf, 1, 0)).mean())
    res["collapsed"] = metrics.collapsed(res["residual_universality"],
                                         res["identity_retrieval_pixel"], res["diversity"])
    return res


def _to_numpy_float(x) -> np.ndarray:
    """``data.common.as_float`` (uint8 -> /255, floats cast) as a NumPy array."""
    return np.asarray(as_float(x))


def _generator(cfg: Config):
    """G and the method that pre-training fits as an autoencoder (None: G itself)."""
    if cfg.generator == "masked_residual":
        return nets.MaskedResidualGenerator(cfg.arch), "propose"
    if cfg.generator == "latent_shift":
        return nets.LatentShiftGenerator(cfg.arch, add_only=cfg.add_only), "reconstruct"
    return nets.Autoencoder(cfg.arch), None


def _pretrain(task: ClassTask, cfg: Config, G, ae_method: str | None, keys: dict,
              stages: Stages, progress: bool):
    """G as an autoencoder (its method ``ae_method``: the proposal or the frozen autoencoder
    of the residual generators) of the original class or of all images
    (``cfg.g_pretrain_data``); C, and with ``cfg.n_classifiers > 1`` the further members of
    the class signal, as target-vs-rest classifiers.

    Returns ``(g_state, g_hist, c_state, c_hist, class_params)``, ``class_params`` C's params
    or the members' stacked on a leading axis (``_class_params``)."""
    bs = cfg.batch_size
    if cfg.g_pretrain_data == "all":
        x_orig, what = task.train_x, "training"
    else:
        x_orig = task.train_x[task.train_y == task.original]
        what = f"'{task.class_names[task.original]}'"
    with stages("pretrain_generator", f"pre-training G as an autoencoder on {len(x_orig)} "
                f"{what} images"):
        g_state = train.create_autoencoder_state(G, keys["g_init"], x_orig, cfg.lr)
        g_state = g_state.replace(apply_fn=train.VariablesApply(G, ae_method))
        g_state, g_hist = train.train_autoencoder(g_state, x_orig, keys["g_pre"],
                                                  epochs=cfg.ae_epochs, batch_size=bs,
                                                  desc="G pre-train", progress=progress)
    with stages("pretrain_classifier", f"pre-training C ({cfg.n_classifiers}): target vs rest"):
        c_state, c_hist = _pretrain_classifier(task, cfg, keys["c_init"], keys["c_pre"],
                                               progress)
        class_params = _class_params(task, cfg, c_state, keys, progress)
    return g_state, g_hist, c_state, c_hist, class_params


def _pretrain_classifier(task: ClassTask, cfg: Config, k_init, k_train, progress: bool):
    """One class classifier C, target vs rest (class-balanced, ``cfg``'s augmentation)."""
    C = nets.Classifier(cfg.c_arch, num_outputs=1)
    c_state = train.create_state(C, k_init, task.train_x[:1], cfg.lr)
    return train.train_classifier(
        c_state, task.train_x, (task.train_y == task.target).astype(np.int32), k_train,
        epochs=cfg.clf_epochs, batch_size=cfg.batch_size, num_classes=2,
        noise_std=cfg.c_noise_std, shift_px=cfg.c_shift_px, desc="C pre-train",
        progress=progress)


def _class_params(task: ClassTask, cfg: Config, c_state, keys: dict, progress: bool):
    """The frozen class signal's params: C's, or (``n_classifiers > 1``) C's and further
    members', trained with keys folded from C's, stacked on a leading axis."""
    if cfg.n_classifiers == 1:
        return c_state.params
    members = [c_state.params] + [
        _pretrain_classifier(task, cfg, jax.random.fold_in(keys["c_init"], i),
                             jax.random.fold_in(keys["c_pre"], i), progress)[0].params
        for i in range(1, cfg.n_classifiers)]
    return jax.tree.map(lambda *a: np.stack(a), *members)


class Game(NamedTuple):
    """The alternation's pieces: its steps, the adversary's start, its real images, the frozen
    class signal (method "critic") and the weights of an α."""

    steps: cgen.CGenSteps
    adversary: object  # the TrainState the discriminator epochs train
    x_real: np.ndarray
    p_params: object
    t_r: np.ndarray | None  # the class term's wanted outputs [N, 1] (method "critic")
    weights: object  # α -> losses.Weights


def _game(cfg: Config, task: ClassTask, G, g_params, c_state, class_params, key,
          n: int) -> Game:
    """The game ``cfg.method`` names: "paper" trains C itself as the adversary; "critic" keeps
    ``class_params`` frozen as the class signal beside a critic initialised with ``key``.
    ``g_params``: the pre-trained G's (the frozen encoder of ``cfg.code_prior_weight``)."""
    C = nets.Classifier(cfg.c_arch, num_outputs=1)
    kw = dict(kind_g=cfg.kind_g, kind_c=cfg.kind_c, critic=cfg.critic_loss,
              r1_gamma=cfg.r1_gamma, identity_weight=cfg.identity_weight,
              identity_ratio=cfg.identity_ratio, erase_weight=cfg.erase_weight)
    x_target = task.train_x[task.train_y == task.target]
    if cfg.code_prior_weight:
        kw.update(prior=cgen.code_prior(G, g_params, x_target), prior_weight=cfg.code_prior_weight)
    x_real = task.train_x if cfg.critic_real == "all" else x_target
    if cfg.method == "paper":
        return Game(cgen.make_cgen_steps(nets.apply_fn(G), nets.apply_fn(C), **kw),
                    train.with_new_optimizer(c_state, cfg.c_lr), x_real, None, None,
                    losses.classification_weights)
    critic = train.create_state(C, key, task.train_x[:1], cfg.c_lr)
    many = cfg.n_classifiers > 1
    if cfg.class_loss == "margin":
        signal, wanted = cgen.ClassShortfall(nets.apply_fn(C), cfg.class_margin, many), 0.0
    else:
        signal, wanted = cgen.ClassProbability(nets.apply_fn(C), many), 1.0
    steps = cgen.make_cgen_steps(nets.apply_fn(G), nets.apply_fn(C), signal, **kw)
    return Game(steps, critic, x_real, class_params, np.full((n, 1), wanted, np.float32),
                lambda a: losses.check_weights((1.0 - a, cfg.critic_weight, a)))


code_prior = cgen.code_prior  # its place before 2026-12-25

# ----------------------------------------------------------------------------- run


def run(cfg: Config, out_dir: str | os.PathLike, *, seed: int = 0, task: ClassTask | None = None,
        data_dir=None, download: bool = True, progress: bool = True, log=print) -> dict:
    """`_run` with every training checkpointed each epoch under ``out_dir/resume`` (removed
    when the run completes): a run killed at any point resumes there when started again."""
    shapes = None if task is None else [task.name, *(np.shape(a) for a in task[1:5])]
    with resumable(Path(out_dir) / "resume", {"cfg": cfg, "seed": seed, "task": shapes,
                                              "data_dir": str(data_dir)}):
        return _run(cfg, out_dir, seed=seed, task=task, data_dir=data_dir, download=download,
                    progress=progress, log=log)


def _baselines(G, ae_method, g_state, x_eval, x_g0, target: int, judges: Judges) -> dict:
    """The scores of the identity (x' = x) and of the pre-trained autoencoder alone: G₀ itself,
    or the proposal / reconstruction that pre-training fitted for the residual generators."""
    x_ae = train.make_predict(G, method=ae_method)(g_state.params, x_eval)
    return {"identity_baseline": _evaluate(x_eval, x_eval, x_g0, target, judges),
            "pretrained_autoencoder_baseline": _evaluate(x_eval, x_ae, x_g0, target, judges)}


def _real_targets(task: ClassTask, cfg: Config, judges: Judges) -> dict:
    """What the oracles make of real target-class images of the report split (None where it
    holds none): how often the real thing passes, beside the counterfactuals' validity."""
    x_real_t = _to_numpy_float(_report_originals(task, cfg, task.target))
    real = {"n": int(len(x_real_t)), **(
        _validity(x_real_t, task.target, judges) if len(x_real_t) else
        dict.fromkeys(("validity", "validity_oracle2", "validity_both")))}
    if len(x_real_t) and x_real_t.shape[-1] == 1:
        real["holes"] = metrics.hole_shares(x_real_t)
    return real


def _choose_alpha_and_scale(cfg: Config, task: ClassTask, G, g_state, judges: Judges,
                            alternate, g_predict, keys: dict, stages, log):
    """The game's α (and the latent shift's factor t): trained at each of
    ``cfg.alpha_select`` on the validation originals and chosen by
    ``metrics.choose_candidate`` (each t scored on the same training), or α as given.
    ``alternate(alpha, rounds, key)`` trains the game. Returns ``(alpha, the selection's
    candidates or None, t, (G's state, the adversary's state, the game's history))``."""
    scales = cfg.edit_scales or (1.0,)
    if cfg.alpha_select or cfg.edit_scales:
        alphas = cfg.alpha_select or (cfg.alpha,)
        what = f"α among {alphas}" + (f" and t among {scales}" if cfg.edit_scales else "")
        with stages("alpha_select", f"choosing {what} on the validation originals, "
                                    f"{cfg.rounds} rounds each"):
            x_val = _to_numpy_float(_report_originals(task, cfg, split="val"))
            x_val_g0 = g_predict(g_state.params, x_val)
            at_scale = {t: train.make_predict(_applied(G, t, cfg)) for t in scales}
            trained, selection, pairs = [], [], []
            for a in alphas:  # the same key for each: only α differs
                trained.append(alternate(a, cfg.rounds, keys["cgen"]))
                for t in scales:  # t changes only how G is applied, not its training
                    pairs.append((len(trained) - 1, t))
                    selection.append(_sweep_point(
                        a, trained[-1][0], x_val, x_val_g0, at_scale[t],
                        task.target, judges, log, " on validation",
                        edit_scale=t if cfg.edit_scales else None))
            i = metrics.choose_candidate(selection, cfg.select_min_retrieval)
            (j, edit_scale), alpha = pairs[i], selection[i]["alpha"]
            trained_g = trained[j]
            log(f"  chose α={alpha:g}" + (f", t={edit_scale:g}" if cfg.edit_scales else ""))
    else:
        alpha, selection, edit_scale = cfg.alpha, None, 1.0
        with stages("cgen_train", f"cGen alternation at α={alpha:g}, {cfg.rounds} rounds"):
            trained_g = alternate(alpha, cfg.rounds, keys["cgen"])
    return alpha, selection, edit_scale, trained_g


# _run is 93 lines, 16 of them its docstring: it reads top to bottom as the experiment's stages
# (each a helper call under one Stages timer), which splitting would only scatter.
def _run(cfg: Config, out_dir: str | os.PathLike, *, seed: int = 0,
         task: ClassTask | None = None, data_dir=None, download: bool = True,
         progress: bool = True, log=print) -> dict:
    """Run the classification cGen experiment and write its outputs to ``out_dir``.

    Args:
      cfg: from ``get_config`` / ``PRESETS``.
      seed: the run's one PRNG seed (also the MNIST t10k split's).
      task: the data and question; by default loaded as ``cfg`` names (``load_task``). Given
        or loaded, its training split is cut to ``cfg.max_train`` images when that is set.

    Writes ``results.json`` (last, so a crash leaves none), ``counterfactuals.npz``
    (``originals``, ``counterfactuals``: float32 [N, H, W, C] in [0, 1]),
    ``counterfactuals.png``, ``alpha_tradeoff.png`` and orbax checkpoints under
    ``checkpoints/``.

    Returns:
      the results dictionary written to ``results.json``.
    """
    task = task or load_task(cfg, data_dir, seed=seed, download=download, progress=progress)
    if cfg.max_train is not None:
        task = task._replace(train_x=task.train_x[: cfg.max_train],
                             train_y=task.train_y[: cfg.max_train])
    _check_task(task, cfg)
    stages = Stages(task.name, log)
    keys = run_keys(seed)
    x_orig, x_tgt = (task.train_x[task.train_y == c] for c in (task.original, task.target))
    x_eval = _to_numpy_float(_report_originals(task, cfg))
    G, ae_method = _generator(cfg)
    g_state, g_hist, c_state, c_hist, class_params = _pretrain(task, cfg, G, ae_method, keys,
                                                               stages, progress)
    with stages("oracle_and_im_autoencoders",
                "training the two oracles and the IM1/IM2 autoencoders"):
        judges = _train_judges(task, cfg, keys, progress)
    game = _game(cfg, task, G, g_state.params, c_state, class_params, keys["d_init"],
                 len(x_orig))
    # G₀ = G after pre-training (the reconstruction, or the identity for residual generators):
    # the reference of the residuals Δ = x' - G₀(x) and of ``proximity_ref``.
    g_predict = train.make_predict(G)
    g_extra = {"x_ref": g_predict(g_state.params, x_orig)} if cfg.proximity_ref else None

    def alternate(alpha, rounds, key):
        return cgen.train_cgen(
            game.steps, train.with_new_optimizer(g_state, cfg.g_lr), game.adversary, x_orig,
            game.x_real, key, rounds=rounds, weights=game.weights(alpha),
            batch_size=cfg.batch_size, g_epochs=cfg.g_epochs, c_epochs=cfg.c_epochs,
            p_params=game.p_params, t_r=game.t_r, g_extra=g_extra,
            g_average=cfg.g_average, progress=progress,
            desc=f"cGen α={alpha:g}")

    alpha, selection, edit_scale, (g_final, c_final, cgen_hist) = _choose_alpha_and_scale(
        cfg, task, G, g_state, judges, alternate, g_predict, keys, stages, log)
    G_out = _applied(G, edit_scale, cfg)  # G as it is applied
    g_out_predict = train.make_predict(G_out)
    x_g0 = g_predict(g_state.params, x_eval)
    x_cf = g_out_predict(g_final.params, x_eval)
    result = _evaluate(x_eval, x_cf, x_g0, task.target, judges)
    result["ms_per_counterfactual"] = metrics.ms_per_item(
        functools.partial(train.jit_apply, G_out, g_final.params), x_eval)
    baselines = _baselines(G, ae_method, g_state, x_eval, x_g0, task.target, judges)
    with stages("alpha_sweep", f"α sweep {cfg.sweep_alphas}, {cfg.sweep_rounds} rounds each"):
        sweep = [_sweep_point(alpha, alternate(alpha, cfg.sweep_rounds, k)[0], x_eval, x_g0,
                              g_out_predict, task.target, judges, log,
                              edit_scale=edit_scale if cfg.edit_scales else None)
                 for alpha, k in zip(cfg.sweep_alphas,
                                     jax.random.split(keys["sweep"], len(cfg.sweep_alphas)))]
    real_targets = _real_targets(task, cfg, judges)
    cfg = dataclasses.replace(cfg, alpha=alpha)  # the α used, chosen or given
    names = task.class_names
    results = {
        "task": task.name, "original_class": names[task.original],
        "target_class": names[task.target], **result, "n": int(len(x_eval)),
        "real_target_images": real_targets,
        "alpha": float(alpha), **({"alpha_selection": selection} if selection else {}),
        **({"edit_scale": float(edit_scale)} if cfg.edit_scales else {}),
        **baselines,
        "reference_l2_random_original_target_pairs": metrics.mean_pairwise_l2(
            x_eval, _to_numpy_float(task.val_x[task.val_y == task.target])),
        "oracle": judges.report, "classifier_pretrain_history": c_hist,
        "generator_pretrain_loss": g_hist, "cgen_history": cgen_hist, "alpha_sweep": sweep,
        "alpha_sweep_rounds": cfg.sweep_rounds,
        "config": dataclasses.asdict(cfg), "seed": seed,
        "collapse_thresholds": metrics.COLLAPSE_THRESHOLDS,
        "n_train_original": int(len(x_orig)), "n_train_target": int(len(x_tgt)),
        "timings_s": stages.timings_s, "device": device_kind(), "provenance": provenance(),
    }
    _write_outputs(Path(out_dir), cfg, task, results, x_eval, x_cf, judges,
                   {"generator": g_final.params, "adversary": c_final.params})
    log(f"[{task.name}] validity {result['validity']:.3f} (both oracles "
        f"{result['validity_both']:.3f}), L2 {result['proximity_l2']:.3f}, identity "
        f"retrieval {result['identity_retrieval_pixel']:.2f}, collapsed "
        f"{result['collapsed']}; wrote {out_dir}")
    return results


def run_keys(seed: int) -> dict:
    """The PRNG keys of a run of ``seed``, by use (one split of the root, never reused)."""
    root = jax.random.key(seed)
    keys = dict(zip(("g_init", "c_init", "o_init", "im_init", "g_pre", "c_pre", "o_train",
                     "im_train", "cgen", "sweep"), jax.random.split(root, 10)))
    # Keys of later additions come from a fold of the root, so the ten above stay as they were.
    keys.update(zip(("o2_init", "o2_train", "d_init"),
                    jax.random.split(jax.random.fold_in(root, 1), 3)))
    return keys


# The α selection's rule, kept under its old name (it lives in ``metrics`` now).
choose_alpha = metrics.choose_candidate


def _sweep_point(alpha, g_state, x_eval, x_g0, g_predict, target, judges, log,
                 where: str = "", edit_scale: float | None = None) -> dict:
    """G's counterfactuals of ``x_eval`` scored (``_evaluate``) and logged, with their α (and
    the latent shift's factor t, where one is being chosen)."""
    ev = _evaluate(x_eval, g_predict(g_state.params, x_eval), x_g0, target, judges)
    at = f"α={alpha:g}" + ("" if edit_scale is None else f", t={edit_scale:g}")
    log(f"  {at}{where}: validity {ev['validity']:.3f} (both oracles "
        f"{ev['validity_both']:.3f}), L2 {ev['proximity_l2']:.3f}, retrieval "
        f"{ev['identity_retrieval_pixel']:.2f}, universality "
        f"{ev['residual_universality']:.2f}, collapsed {ev['collapsed']}")
    return {"alpha": float(alpha), **({} if edit_scale is None else
                                      {"edit_scale": float(edit_scale)}), **ev}


def _applied(G, edit_scale: float, cfg: Config):
    """G as applied with the latent shift's factor ``edit_scale`` where the config chooses one
    (``cfg.edit_scales``); else G as it is."""
    return G.clone(edit_scale=edit_scale) if cfg.edit_scales else G


def plot_alpha_tradeoff(results: dict, path) -> None:
    """Validity against proximity over α: the sweep's points, or where the run has no sweep
    (``sweep_alphas=()``) the α selection's, which are scored on the validation originals.
    A run with neither (one α given, no sweep) draws no figure."""
    if results["alpha_sweep"]:
        points, where = results["alpha_sweep"], f"{results['alpha_sweep_rounds']} rounds"
    elif results.get("alpha_selection"):
        points = results["alpha_selection"]
        where = f"α selection, validation, {results['config']['rounds']} rounds"
    else:
        return
    plots.alpha_tradeoff(points, path, title=f"{results['task']}: validity vs proximity ({where})")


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
        title=f"{task.name}: {names[task.original]} → {names[task.target]}, α={cfg.alpha:g}"
              + (f", t={results['edit_scale']:g}" if "edit_scale" in results else "") + " "
              f"(validity {results['validity']:.2f}, both oracles "
              f"{results['validity_both']:.3f}, identity kept "
              f"{results['identity_retrieval_pixel']:.3f})"
              + ("  COLLAPSED" if results["collapsed"] else ""))
    if "outline_kept" in results:  # digits: which strokes were kept, erased, added
        plots.stroke_overlay(
            x_eval[:k], x_cf[:k], out / "strokes.png",
            title=f"strokes kept (white), erased (red), added (green): stroke kept "
                  f"{results['stroke_kept']:.2f}, outline within 1 px {results['outline_kept']:.2f}"
                  f" (another original's {results['outline_kept_other']:.2f})")
    plot_alpha_tradeoff(results, out / "alpha_tradeoff.png")
    write_json(out / "results.json", results)
