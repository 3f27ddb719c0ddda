"""Flax linen networks: convolutional encoder/decoder, autoencoder, VAE, classifier, predictor.

Every module works on one image ``[H, W, C]`` or a batch ``[B, H, W, C]`` (NHWC, float32 in
[0, 1]); ``module.apply`` is the pure function that training and search jit and vmap.

The architecture follows the paper: an encoder of four strided convolutions and a fully
connected layer to the latent; a decoder with a fully connected projection from the latent,
four transposed convolutions and a fully connected sigmoid output layer (applied per pixel).
Classifiers and predictors reuse the encoder trunk with a fully connected head.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from cgen_jax.data.common import as_float
from cgen_jax.io import OMIT_DEFAULT


@dataclasses.dataclass(frozen=True)
class ConvArch:
    """Sizes of the convolutional trunk shared by every network.

    Attributes:
      image_shape: ``(H, W, C)`` of the inputs.
      features: channels of the four encoder convolutions (the decoder mirrors them).
      strides: stride of each encoder convolution; ``H`` and ``W`` must be divisible by their
        product so the decoder can mirror the encoder exactly.
      latent_dim: size of the autoencoder / VAE latent.
      kernel: square kernel size of every convolution.
      conv: how the convolutions are computed: "lax" (XLA's convolution) or "matmul" (the
        same functions of the same params as matrix products: im2col for the convolutions,
        the sub-pixel form for the stride-2 transposed ones; on XLA:CPU faster at these
        sizes: ``benchmarks/conv_layers.py``, ``benchmarks/RESULTS.md``).
    """

    image_shape: tuple[int, int, int] = (28, 28, 1)
    features: tuple[int, ...] = (16, 32, 32, 32)
    strides: tuple[int, ...] = (2, 2, 1, 1)
    latent_dim: int = 32
    kernel: int = 3
    conv: str = dataclasses.field(default="lax", metadata=OMIT_DEFAULT)

    def __post_init__(self):
        if self.conv not in ("lax", "matmul"):
            raise ValueError(f"ConvArch: conv must be 'lax' or 'matmul', got {self.conv!r}")
        if len(self.features) != len(self.strides):
            raise ValueError(
                f"ConvArch: features {self.features} and strides {self.strides} differ in length; "
                "give one stride per convolution"
            )
        h, w, _ = self.image_shape
        total = math.prod(self.strides)
        if h % total or w % total:
            raise ValueError(
                f"ConvArch: image {h}x{w} is not divisible by the product of strides {total}; "
                "choose strides whose product divides the image size"
            )

    @property
    def bottleneck_hw(self) -> tuple[int, int]:
        total = math.prod(self.strides)
        return self.image_shape[0] // total, self.image_shape[1] // total


def mnist_arch(width: int = 16, latent_dim: int = 32) -> ConvArch:
    """28x28x1: features (w, 2w, 2w, 2w), strides (2, 2, 1, 1), so the bottleneck is 7x7."""
    return ConvArch((28, 28, 1), (width, 2 * width, 2 * width, 2 * width), (2, 2, 1, 1),
                    latent_dim)


def rgb64_arch(width: int = 16, latent_dim: int = 64, conv: str = "lax") -> ConvArch:
    """64x64x3 (CelebA, robot scenes): strides (2, 2, 2, 2), so the bottleneck is 4x4."""
    return rgb_arch(64, width, latent_dim, conv)


def rgb_arch(size: int, width: int = 16, latent_dim: int = 64, conv: str = "lax") -> ConvArch:
    """``size`` x ``size`` x 3 (size divisible by 16): features (w, 2w, 4w, 8w), strides
    (2, 2, 2, 2), as `rgb64_arch` (which is ``rgb_arch(64, ...)``) for other image sizes."""
    return ConvArch((size, size, 3), (width, 2 * width, 4 * width, 8 * width), (2, 2, 2, 2),
                    latent_dim, conv=conv)


def rgb64_fine_arch(width: int = 16, latent_dim: int = 64) -> ConvArch:
    """`rgb64_arch` behind one stride-1 convolution at full resolution: features
    (w, w, 2w, 4w, 8w), strides (1, 2, 2, 2, 2). Twice the compute; for predictors whose output
    hangs on exact positions (the arm surrogate measures hops against delta to a pixel)."""
    base = rgb64_arch(width, latent_dim)
    return ConvArch(base.image_shape, (width, *base.features), (1, *base.strides), latent_dim)


def act(x: jax.Array) -> jax.Array:
    """The hidden activation of every network: leaky ReLU (slope 0.2), which keeps gradients
    alive where plain ReLU units die during MSE-through-sigmoid training."""
    return nn.leaky_relu(x, 0.2)


def _check_image(x: jax.Array, arch: ConvArch, who: str) -> None:
    if x.ndim < 3 or tuple(x.shape[-3:]) != tuple(arch.image_shape):
        raise ValueError(
            f"{who}: expected images [..., {', '.join(map(str, arch.image_shape))}] (NHWC), "
            f"got shape {tuple(x.shape)}; resize the input or build the net with a matching ConvArch"
        )


def _same_pads(n: int, k: int, s: int) -> tuple[int, int]:
    """XLA's "SAME" padding of one spatial axis: output ceil(n / s), the odd pixel high."""
    total = max((-(-n // s) - 1) * s + k - n, 0)
    return total // 2, total - total // 2


def matmul_conv(lhs, rhs, window_strides, padding, lhs_dilation=None, rhs_dilation=None,
                dimension_numbers=None, feature_group_count=1, precision=None, **kw):
    """``lax.conv_general_dilated`` (as ``nn.Conv`` calls it: NHWC, HWIO, "SAME" or explicit
    padding, no dilation, one group) as one matrix product of the image patches (im2col)."""
    if (any(d != 1 for d in tuple(lhs_dilation or ()) + tuple(rhs_dilation or ()))
            or feature_group_count != 1 or lhs.ndim != 4 or precision is not None
            or (isinstance(padding, str) and padding not in ("SAME", "VALID"))):
        return jax.lax.conv_general_dilated(lhs, rhs, window_strides, padding, lhs_dilation,
                                            rhs_dilation, dimension_numbers,
                                            feature_group_count, precision=precision, **kw)
    kh, kw_, ci, co = rhs.shape
    (sh, sw), (n, h, w, _) = window_strides, lhs.shape
    if isinstance(padding, str):
        pads = ([_same_pads(h, kh, sh), _same_pads(w, kw_, sw)] if padding == "SAME"
                else [(0, 0), (0, 0)])
    else:
        pads = [tuple(p) for p in padding]
    oh = (h + sum(pads[0]) - kh) // sh + 1
    ow = (w + sum(pads[1]) - kw_) // sw + 1
    xp = jnp.pad(lhs, ((0, 0), *pads, (0, 0)))
    cols = [xp[:, i:i + (oh - 1) * sh + 1:sh, j:j + (ow - 1) * sw + 1:sw, :]
            for i in range(kh) for j in range(kw_)]
    y = jnp.concatenate(cols, -1).reshape(-1, kh * kw_ * ci) @ rhs.reshape(-1, co)
    return y.reshape(n, oh, ow, co)


def _subpixel_taps() -> np.ndarray:
    """0/1 [2, 2, 2, 2, 3, 3]: [patch row offset, col offset, output row phase, col phase,
    kernel row, kernel col] (offset 0: input pixel p - 1, 1: p), the taps of a 3x3 stride-2
    transposed convolution in the sub-pixel form."""
    taps = {0: {0: 0, 1: 2}, 1: {1: 1}}  # phase -> {patch offset: kernel index}
    sel = np.zeros((2, 2, 2, 2, 3, 3), np.float32)
    for a in (0, 1):
        for b in (0, 1):
            for oi, ki in taps[a].items():
                for oj, kj in taps[b].items():
                    sel[oi, oj, a, b, ki, kj] = 1.0
    return sel


_SUBPIXEL_TAPS = _subpixel_taps()


def _conv_transpose_matmul(x: jax.Array, kernel: jax.Array, stride: int) -> jax.Array:
    """``lax.conv_transpose(x, kernel, (s, s), "SAME")`` (HWIO kernel, not flipped: as
    ``nn.ConvTranspose`` calls it) for a 3x3 kernel, as matrix products. Stride 1 is the
    convolution with the same kernel; stride 2 the sub-pixel form: output pixel (2p + a, 2q + b)
    sums kernel taps over input pixels p - 1, p (rows) and q - 1, q (columns), so all four
    phases are one product of the 2x2 input patches with a [4·C_in, 4·C_out] kernel."""
    lead, (h, w, ci), co = x.shape[:-3], x.shape[-3:], kernel.shape[-1]
    x = x.reshape((-1, h, w, ci))
    if stride == 1:
        return matmul_conv(x, kernel, (1, 1), "SAME").reshape(lead + (h, w, co))
    xp = jnp.pad(x, ((0, 0), (1, 0), (1, 0), (0, 0)))
    patches = jnp.concatenate([xp[:, i:i + h, j:j + w, :] for i in range(2) for j in range(2)],
                              -1)
    big = jnp.einsum("xyabkl,klio->xyiabo", _SUBPIXEL_TAPS.astype(kernel.dtype), kernel,
                     precision=jax.lax.Precision.HIGHEST)  # a selection: exact
    y = patches.reshape(-1, 4 * ci) @ big.reshape(4 * ci, 4 * co)
    y = y.reshape(-1, h, w, 2, 2, co).transpose(0, 1, 3, 2, 4, 5)
    return y.reshape(lead + (2 * h, 2 * w, co))


class ConvTranspose(nn.ConvTranspose):
    """``nn.ConvTranspose`` (same params, same names) with ``impl="matmul"``:
    ``_conv_transpose_matmul`` for 3x3 kernels with stride 1 or 2 and "SAME" padding."""

    impl: str = "lax"

    @nn.compact
    def __call__(self, inputs: jax.Array) -> jax.Array:
        k = tuple(self.kernel_size) if not isinstance(self.kernel_size, int) else (
            self.kernel_size,) * 2
        s = tuple(self.strides or (1, 1))
        if (self.impl == "lax" or k != (3, 3) or s[0] != s[1] or s[0] not in (1, 2)
                or self.padding != "SAME" or not self.use_bias or self.mask is not None
                or self.kernel_dilation is not None or self.transpose_kernel
                or self.precision is not None):
            return super().__call__(inputs)
        kernel = self.param("kernel", self.kernel_init, k + (inputs.shape[-1], self.features),
                            self.param_dtype)
        bias = self.param("bias", self.bias_init, (self.features,), self.param_dtype)
        inputs, kernel, bias = self.promote_dtype(inputs, kernel, bias, dtype=self.dtype)
        return _conv_transpose_matmul(inputs, kernel, s[0]) + bias


def _conv(arch: ConvArch, features: int, stride: int) -> nn.Conv:
    k = (arch.kernel, arch.kernel)
    hook = matmul_conv if arch.conv == "matmul" else None
    return nn.Conv(features, k, strides=(stride, stride), padding="SAME",
                   conv_general_dilated=hook)


class ConvTrunk(nn.Module):
    """Four strided convolutions, flattened: ``[..., H, W, C] -> [..., F]``."""

    arch: ConvArch

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for f, s in zip(self.arch.features, self.arch.strides):
            x = act(_conv(self.arch, f, s)(x))
        return x.reshape(x.shape[:-3] + (-1,))


class Encoder(nn.Module):
    """Image ``[..., H, W, C]`` -> latent ``[..., latent_dim]`` (or ``out_dim`` when given)."""

    arch: ConvArch
    out_dim: int | None = None

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        _check_image(x, self.arch, "Encoder")
        return nn.Dense(self.out_dim or self.arch.latent_dim)(ConvTrunk(self.arch)(x))


class Decoder(nn.Module):
    """Latent ``[..., latent_dim]`` -> image ``[..., H, W, C]`` in (0, 1) (``C + extra``
    channels with ``extra_channels``, e.g. a mask)."""

    arch: ConvArch
    extra_channels: int = 0

    @nn.compact
    def __call__(self, z: jax.Array) -> jax.Array:
        a = self.arch
        h0, w0 = a.bottleneck_hw
        feats = tuple(reversed(a.features))
        x = act(nn.Dense(h0 * w0 * feats[0])(z))
        x = x.reshape(z.shape[:-1] + (h0, w0, feats[0]))
        k = (a.kernel, a.kernel)
        for f, s in zip(feats, reversed(a.strides)):
            x = act(ConvTranspose(f, k, strides=(s, s), padding="SAME", impl=a.conv)(x))
        # Fully connected sigmoid output, applied to every pixel's feature vector. Its bias is
        # named so training can start it at the data mean (``train.init_output_bias``).
        return nn.sigmoid(nn.Dense(a.image_shape[-1] + self.extra_channels, name="out")(x))


class Autoencoder(nn.Module):
    """Deterministic autoencoder; the cGen generator ``G``: ``x -> x'``."""

    arch: ConvArch

    def setup(self):
        self.encoder = Encoder(self.arch)
        self.decoder = Decoder(self.arch)

    def __call__(self, x: jax.Array) -> jax.Array:
        return self.decoder(self.encoder(x))

    def encode(self, x: jax.Array) -> jax.Array:
        return self.encoder(x)

    def decode(self, z: jax.Array) -> jax.Array:
        return self.decoder(z)


class VAE(nn.Module):
    """Variational autoencoder with a reparameterised Gaussian latent.

    ``__call__(x, key)`` returns ``(x_recon, mean, logvar)``; ``decode(z)`` maps latents to
    images, which is what the latent search optimises through.
    """

    arch: ConvArch

    def setup(self):
        self.encoder = Encoder(self.arch, out_dim=2 * self.arch.latent_dim)
        self.decoder = Decoder(self.arch)

    def encode(self, x: jax.Array) -> tuple[jax.Array, jax.Array]:
        stats = self.encoder(x)
        mean, logvar = jnp.split(stats, 2, axis=-1)
        return mean, jnp.clip(logvar, -10.0, 10.0)

    def decode(self, z: jax.Array) -> jax.Array:
        return self.decoder(z)

    def __call__(self, x: jax.Array, key: jax.Array):
        mean, logvar = self.encode(x)
        z = mean + jnp.exp(0.5 * logvar) * jax.random.normal(key, mean.shape, mean.dtype)
        return self.decode(z), mean, logvar


class MaskedResidualGenerator(nn.Module):
    """A generator that cannot cheaply repaint the whole image: ``x' = (1 - m) ⊙ x + m ⊙ y``.

    An autoencoder proposes an image ``y`` and a per-pixel mask ``m`` in (0, 1) (one more
    sigmoid output channel); the input passes through wherever ``m`` is small, so an edit costs
    proximity only where it is made. The mask's output bias starts at logit(0.02)
    (``train.init_output_bias``), so the generator starts close to the identity.
    ``propose(x)`` is ``y`` alone, which pre-training fits to ``x`` as an autoencoder.
    """

    arch: ConvArch

    def setup(self):
        self.encoder = Encoder(self.arch)
        self.decoder = Decoder(self.arch, extra_channels=1)

    def _decode(self, x: jax.Array) -> tuple[jax.Array, jax.Array]:
        out = self.decoder(self.encoder(x))
        return out[..., :-1], out[..., -1:]

    def propose(self, x: jax.Array) -> jax.Array:
        return self._decode(x)[0]

    def mask(self, x: jax.Array) -> jax.Array:
        return self._decode(x)[1]

    def __call__(self, x: jax.Array) -> jax.Array:
        y, m = self._decode(x)
        return (1.0 - m) * x + m * y


class LatentShiftGenerator(nn.Module):
    """A generator whose edits are decoded changes: ``x' = clip(x + Dec(z + δ(z)) - Dec(z))``
    with ``z = Enc(x)``.

    The encoder and decoder form an autoencoder pre-trained first (``reconstruct``); in the
    generator they are frozen (zero gradients: the shift sees the encoder's output through
    ``stop_gradient`` and the decoder's params through ``stop_gradient``), so only the shift
    network ``δ`` (a small MLP, last layer zero-initialised: G starts as the identity) learns.
    The edit is the difference of two decoded images, so it is drawn in the decoder's strokes
    rather than per-pixel noise, and everything the shift does not touch passes through from
    ``x`` unchanged.

    ``edit_scale`` t multiplies the shift, ``Dec(z + t·δ(z)) - Dec(z)``: the same params at
    another t give a weaker or stronger edit along the same decoded path (1: as trained).

    ``add_only``: ``x' = max(x, clip(x + edit))``, so the edit only adds (ink on MNIST): every
    pixel of the original is kept at least as bright, and nothing of it can be erased.
    """

    arch: ConvArch
    hidden: int = 256
    edit_scale: float = 1.0
    add_only: bool = False

    def setup(self):
        self.encoder = Encoder(self.arch)
        self.decoder = Decoder(self.arch)
        self.shift = nn.Sequential([nn.Dense(self.hidden), act, nn.Dense(self.hidden), act,
                                    nn.Dense(self.arch.latent_dim,
                                             kernel_init=nn.initializers.zeros)])

    def reconstruct(self, x: jax.Array) -> jax.Array:
        """The autoencoder, which pre-training fits (shift unused)."""
        return self.decoder(self.encoder(x))

    def encode(self, x: jax.Array) -> jax.Array:
        """The autoencoder's code ``z = Enc(x)`` [..., latent_dim]."""
        return self.encoder(x)

    def edit(self, x: jax.Array) -> jax.Array:
        """``Dec(z + δ(z)) - Dec(z)``, the decoded change, in [-1, 1]."""
        z = jax.lax.stop_gradient(self.encoder(x))
        if self.is_initializing():
            self.decoder(z)
        frozen = {"params": jax.lax.stop_gradient(self.decoder.variables["params"])}
        dec = Decoder(self.arch, parent=None)  # unbound: applied with the frozen params
        return dec.apply(frozen, z + self.edit_scale * self.shift(z)) - dec.apply(frozen, z)

    def __call__(self, x: jax.Array) -> jax.Array:
        x_cf = jnp.clip(x + self.edit(x), 0.0, 1.0)
        return jnp.maximum(x, x_cf) if self.add_only else x_cf


class ResNetClassifier(nn.Module):
    """A small residual network, the second oracle (an architecture other than ``Classifier``'s
    plain strided trunk): a stem convolution (stride ``stem_stride``), stages of two residual
    blocks (the first of each later stage with stride 2), global average pooling and a dense
    layer to ``[..., num_outputs]`` logits. ``norm``: a GroupNorm (up to 8 groups) before each
    activation, as in a pre-activation ResNet.

    On 64-px CelebA the plain form (stride-1 stem, three stages, no norm) ends 4 epochs near
    chance on Smiling (0.57 validation accuracy, 186 s on two CPU cores); with a stride-2 stem,
    four stages (16-128) and GroupNorm it reaches 0.92 in 61 s (docs/RESULTS.md)."""

    image_shape: tuple[int, int, int]
    widths: tuple[int, ...] = (16, 32, 64)
    num_outputs: int = 1
    stem_stride: int = 1
    norm: bool = False

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        if x.ndim < 3 or tuple(x.shape[-3:]) != tuple(self.image_shape):
            raise ValueError(f"ResNetClassifier: expected images [..., "
                             f"{', '.join(map(str, self.image_shape))}], got {tuple(x.shape)}")

        def pre(h):  # the (normalised) activation in front of a convolution
            if self.norm:
                h = nn.GroupNorm(num_groups=math.gcd(8, h.shape[-1]),
                                 reduction_axes=(-3, -2, -1))(h)
            return act(h)

        s0 = (self.stem_stride, self.stem_stride)
        h = nn.Conv(self.widths[0], (3, 3), strides=s0, padding="SAME")(x)
        for i, w in enumerate(self.widths):
            for j in range(2):
                s = 2 if (i > 0 and j == 0) else 1
                y = nn.Conv(w, (3, 3), strides=(s, s), padding="SAME")(pre(h))
                y = nn.Conv(w, (3, 3), padding="SAME")(pre(y))
                if s != 1 or h.shape[-1] != w:
                    h = nn.Conv(w, (1, 1), strides=(s, s))(h)
                h = h + y
        return nn.Dense(self.num_outputs)(jnp.mean(pre(h), axis=(-3, -2)))


class Classifier(nn.Module):
    """Image -> logits ``[..., num_outputs]``.

    With ``num_outputs=1`` it is the binary classifier / discriminator ``C`` (one logit,
    ``sigmoid`` gives P(target class) or P(real)); with more it is a multi-class classifier
    such as the independent MNIST oracle.
    """

    arch: ConvArch
    num_outputs: int = 1
    hidden: int = 64

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        _check_image(x, self.arch, "Classifier")
        h = ConvTrunk(self.arch)(x)
        h = act(nn.Dense(self.hidden)(h))
        return nn.Dense(self.num_outputs)(h)


class Predictor(nn.Module):
    """Regression predictor ``P``: image -> ``[..., out_dim]`` (Husky: 10 future coordinates;
    arm: 1 distance, squeezed by the caller)."""

    arch: ConvArch
    out_dim: int = 10
    hidden: Sequence[int] = (128,)

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        _check_image(x, self.arch, "Predictor")
        h = ConvTrunk(self.arch)(x)
        for n in self.hidden:
            h = act(nn.Dense(n)(h))
        return nn.Dense(self.out_dim)(h)


@dataclasses.dataclass(frozen=True)
class ModuleApply:
    """A Flax module as the pure function the engine takes: ``(params, x, *args) ->
    scale · module.apply({"params": params}, as_float(x), *args, method=method)``.

    Hashable, and equal for equal modules, so a jitted function that takes it as a static
    argument (the closed loop, the counterfactual search) compiles once for all equal wrappers.
    Any other JAX callable ``(params, x) -> y`` serves the engine as well.
    """

    module: nn.Module
    method: str | None = None
    scale: float = 1.0

    def __call__(self, params, x: jax.Array, *args) -> jax.Array:
        out = self.module.apply({"params": params}, as_float(x), *args, method=self.method)
        return out if self.scale == 1.0 else out * self.scale


def apply_fn(module: nn.Module, method: str | None = None, scale: float = 1.0) -> ModuleApply:
    """``ModuleApply(module, method, scale)``: e.g. ``apply_fn(vae, "decode")``."""
    return ModuleApply(module, method, scale)
