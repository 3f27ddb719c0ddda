"""Layer by layer: XLA's convolutions against their matrix-product forms (``nets.ConvArch.conv``).

    python benchmarks/conv_layers.py [--batch 256] [--out FILE]

For the Husky quick networks' layer shapes (32 px, the trunk's stride-2 3x3 convolutions and
the decoder's stride-2 3x3 transposed convolutions), times the forward pass and the value and
input gradient of each layer (``jax.jit``, compile excluded, best of 5) computed by XLA
(``lax.conv_general_dilated`` / ``lax.conv_transpose``) and by ``nets.matmul_conv`` /
``nets._conv_transpose_matmul``, checks they agree, prints a table and writes JSON.
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp

from cgen_jax import nets
from cgen_jax.io import write_json

DN = ("NHWC", "HWIO", "NHWC")
TRUNK = [(32, 3, 16), (16, 16, 32), (8, 32, 64), (4, 64, 128)]  # (size, C_in, C_out), stride 2
DECODER = [(2, 64, 64), (4, 64, 32), (8, 32, 16), (16, 16, 8)]  # stride-2 transposed


def _best_ms(f, *a, n: int = 5) -> float:
    jax.block_until_ready(f(*a))
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        jax.block_until_ready(f(*a))
        times.append(time.perf_counter() - t0)
    return 1e3 * min(times)


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--out", default=None)
    args = p.parse_args(argv)
    forms = {
        "conv": {"lax": lambda x, w: jax.lax.conv_general_dilated(x, w, (2, 2), "SAME",
                                                                  dimension_numbers=DN),
                 "matmul": lambda x, w: nets.matmul_conv(x, w, (2, 2), "SAME")},
        "conv_transpose": {"lax": lambda x, w: jax.lax.conv_transpose(x, w, (2, 2), "SAME",
                                                                      dimension_numbers=DN),
                           "matmul": lambda x, w: nets._conv_transpose_matmul(x, w, 2)}}
    rows = []
    print(f"{'layer':>15} {'size':>5} {'C_in':>5} {'C_out':>5} {'form':>7} {'fwd ms':>8} "
          f"{'grad ms':>8}")
    for kind, shapes in (("conv", TRUNK), ("conv_transpose", DECODER)):
        for size, ci, co in shapes:
            x = jax.random.normal(jax.random.key(0), (args.batch, size, size, ci))
            w = 0.1 * jax.random.normal(jax.random.key(1), (3, 3, ci, co))
            ref = forms[kind]["lax"](x, w)
            for form, f in forms[kind].items():
                fwd = jax.jit(f)
                grad = jax.jit(jax.grad(lambda x, w, f=f: jnp.sum(f(x, w) ** 2)))
                r = {"layer": kind, "size": size, "c_in": ci, "c_out": co, "form": form,
                     "batch": args.batch, "forward_ms": _best_ms(fwd, x, w),
                     "value_and_input_grad_ms": _best_ms(grad, x, w),
                     "max_abs_difference_to_lax": float(jnp.abs(fwd(x, w) - ref).max())}
                rows.append(r)
                print(f"{kind:>15} {size:>5} {ci:>5} {co:>5} {form:>7} {r['forward_ms']:>8.2f} "
                      f"{r['value_and_input_grad_ms']:>8.2f}", flush=True)
    res = {"device": str(jax.devices()[0].device_kind), "jax": jax.__version__,
           "date": time.strftime("%Y-%m-%d"), "rows": rows}
    write_json(args.out or f"benchmarks/results/conv_layers_{jax.default_backend()}.json", res)
    return res


if __name__ == "__main__":
    main()
