"""Baseline B of ``benchmarks/search.py``: the latent search written in PyTorch, one instance
at a time, as a user of a REVISE-style tool would write it (``z.requires_grad_()``, one
``torch.optim.Adam`` on z, K ``backward`` / ``step`` calls).

The networks are the same as the JAX ones, with the same weights: ``from_flax`` turns the Flax
params of ``nets.VAE`` (encoder, decoder), ``nets.Classifier`` (the critic) and
``nets.Predictor`` (the controller) into PyTorch modules that compute the same functions
(NCHW inside, NHWC at the edges; Flax's "SAME" paddings and transposed convolutions
reproduced exactly), so the search loss and its steps match ``search.single_search`` to float
rounding (``benchmarks/search.py`` checks this on every run and records the difference).
Needs the optional ``bench`` extra (``pip install -e ".[bench]"``; on a CPU-only machine
``pip install torch --index-url https://download.pytorch.org/whl/cpu`` is the smaller wheel).
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from cgen_jax import nets
from cgen_jax.search import SearchConfig


def _t(a, device) -> torch.Tensor:
    return torch.as_tensor(np.array(a, np.float32), device=device)  # a writable copy


class _Conv(torch.nn.Module):
    """Flax ``nn.Conv(padding="SAME")``: output ceil(n / s), padding split low-first."""

    def __init__(self, p, stride: int, device):
        super().__init__()
        self.w = torch.nn.Parameter(_t(p["kernel"], device).permute(3, 2, 0, 1).contiguous(),
                                    requires_grad=False)  # [kh, kw, in, out] -> [out, in, kh, kw]
        self.b = torch.nn.Parameter(_t(p["bias"], device), requires_grad=False)
        self.s, self.k = stride, self.w.shape[-1]

    def forward(self, x):
        n = x.shape[-1]
        total = max((-(-n // self.s) - 1) * self.s + self.k - n, 0)
        lo = total // 2
        return F.conv2d(F.pad(x, (lo, total - lo, lo, total - lo)), self.w, self.b, self.s)


class _ConvT(torch.nn.Module):
    """Flax ``nn.ConvTranspose(padding="SAME")`` (``lax.conv_transpose``, kernel not flipped):
    a torch transposed convolution with the flipped kernel, cropped to ``s · n``."""

    def __init__(self, p, stride: int, device):
        super().__init__()
        w = _t(p["kernel"], device).flip(0, 1)  # [kh, kw, in, out]
        self.w = torch.nn.Parameter(w.permute(2, 3, 0, 1).contiguous(), requires_grad=False)
        self.b = torch.nn.Parameter(_t(p["bias"], device), requires_grad=False)
        k, s = self.w.shape[-1], stride
        pad_len = k + s - 2
        pad_a = k - 1 if s > k - 1 else -(-pad_len // 2)
        self.s, self.off = s, (k - 1) - pad_a

    def forward(self, x):
        n = x.shape[-1] * self.s
        y = F.conv_transpose2d(x, self.w, self.b, self.s)
        return y[..., self.off:self.off + n, self.off:self.off + n]


def _dense(p, device) -> torch.nn.Linear:
    w = _t(p["kernel"], device)
    lin = torch.nn.Linear(w.shape[0], w.shape[1], device=device)
    with torch.no_grad():
        lin.weight.copy_(w.T)
        lin.bias.copy_(_t(p["bias"], device))
    lin.requires_grad_(False)
    return lin


def _act(x):
    return F.leaky_relu(x, 0.2)


class _Trunk(torch.nn.Module):
    def __init__(self, p, arch: nets.ConvArch, device):
        super().__init__()
        self.convs = torch.nn.ModuleList(
            _Conv(p[f"Conv_{i}"], s, device) for i, s in enumerate(arch.strides))

    def forward(self, x):  # NCHW -> [B, F] flattened in Flax's (h, w, c) order
        for c in self.convs:
            x = _act(c(x))
        return x.permute(0, 2, 3, 1).flatten(1)


class Encoder(torch.nn.Module):
    def __init__(self, p, arch: nets.ConvArch, device):
        super().__init__()
        self.trunk, self.out = _Trunk(p["ConvTrunk_0"], arch, device), _dense(p["Dense_0"],
                                                                              device)

    def forward(self, x_nhwc):
        return self.out(self.trunk(x_nhwc.permute(0, 3, 1, 2)))


class Decoder(torch.nn.Module):
    def __init__(self, p, arch: nets.ConvArch, device):
        super().__init__()
        self.arch = arch
        self.fc = _dense(p["Dense_0"], device)
        self.convs = torch.nn.ModuleList(
            _ConvT(p[f"ConvTranspose_{i}"], s, device)
            for i, s in enumerate(reversed(arch.strides)))
        self.out = _dense(p["out"], device)

    def forward(self, z):  # [B, L] -> NHWC in (0, 1)
        h0, w0 = self.arch.bottleneck_hw
        x = _act(self.fc(z)).reshape(-1, h0, w0, self.arch.features[-1]).permute(0, 3, 1, 2)
        for c in self.convs:
            x = _act(c(x))
        return torch.sigmoid(self.out(x.permute(0, 2, 3, 1)))


class Head(torch.nn.Module):
    """``nets.Classifier`` / ``nets.Predictor``: trunk, hidden dense layers, output."""

    def __init__(self, p, arch: nets.ConvArch, n_hidden: int, device, scale: float = 1.0):
        super().__init__()
        self.trunk = _Trunk(p["ConvTrunk_0"], arch, device)
        self.dense = torch.nn.ModuleList(_dense(p[f"Dense_{i}"], device)
                                         for i in range(n_hidden + 1))
        self.scale = scale

    def forward(self, x_nhwc):
        h = self.trunk(x_nhwc.permute(0, 3, 1, 2))
        for d in self.dense[:-1]:
            h = _act(d(h))
        return self.dense[-1](h) * self.scale


def from_flax(params, vae_arch: nets.ConvArch, critic_arch: nets.ConvArch,
              controller_arch: nets.ConvArch, controller_hidden: int, target_scale: float,
              device: str = "cpu"):
    """PyTorch (encoder, decoder, critic, predictor) computing the Flax networks of
    ``params`` (a ``search.SearchParams``)."""
    g = params.generator
    return (Encoder(g["encoder"], vae_arch, device), Decoder(g["decoder"], vae_arch, device),
            Head(params.critic, critic_arch, 1, device),
            Head(params.predictor, controller_arch, controller_hidden, device, target_scale))


def search(nets_t, x: torch.Tensor, goal: torch.Tensor, cfg: SearchConfig):
    """One latent search of ``cfg.steps`` Adam steps on z for one image ``x [H, W, C]`` and
    goal ``[P]``; the loss of ``search.loss_parts`` (the paper's form: x' = D(z), MSE
    distances). Returns (best z, its loss), kept on the device (no host sync per step)."""
    if cfg.form != "decode" or cfg.kind_g != "mse" or cfg.kind_c != "mse":
        raise ValueError("the PyTorch baseline implements form='decode' with MSE distances")
    encode, decode, critic, predict = nets_t
    x = x[None]
    with torch.no_grad():
        z = encode(x)[:, : encode.out.out_features // 2].clone()
    z.requires_grad_(True)
    opt = torch.optim.Adam([z], lr=cfg.lr)
    best_z, best = z.detach().clone(), torch.tensor(float("inf"), device=x.device)

    def loss_at(z):
        x_cf = decode(z)
        l_g = torch.mean((x - x_cf) ** 2)
        l_c = torch.mean((torch.sigmoid(critic(x_cf)) - 1.0) ** 2)
        l_p = torch.mean((predict(x_cf).reshape(-1) / cfg.p_unit - goal / cfg.p_unit) ** 2)
        return cfg.alpha * l_g + cfg.beta * l_c + cfg.gamma * l_p

    for _ in range(cfg.steps):
        opt.zero_grad(set_to_none=True)
        loss = loss_at(z)
        loss.backward()
        with torch.no_grad():
            better = loss < best
            best_z = torch.where(better, z, best_z)
            best = torch.where(better, loss, best)
        opt.step()
    with torch.no_grad():
        end = loss_at(z)
        better = end < best
        return torch.where(better, z, best_z)[0], torch.where(better, end, best)
