"""One autoencoder training step at batch 64 on CelebA (64 px), XLA convolutions vs matrix products."""
import dataclasses
import time

import jax
from cgen_jax import nets, train
from cgen_jax.data import load_celeba
d = load_celeba(None, attribute='Smiling', image_size=64, progress=False)
x = d.train_x
print(x.shape, flush=True)
for w, L, conv in [(8,64,"lax"),(8,128,"matmul"),(16,128,"lax"),(16,128,"matmul"),(24,128,"matmul"),(32,128,"matmul"),(32,128,"lax")]:
    arch = dataclasses.replace(nets.rgb_arch(64, w, L), conv=conv)
    G = nets.LatentShiftGenerator(arch)
    s = train.create_autoencoder_state(G, jax.random.key(0), x, 1e-3)
    s = s.replace(apply_fn=train.VariablesApply(G, "reconstruct"))
    t = time.perf_counter(); train.train_autoencoder(s, x, jax.random.key(1), epochs=1, steps=20, batch_size=64, progress=False); t1 = time.perf_counter()
    train.train_autoencoder(s, x, jax.random.key(1), epochs=1, steps=100, batch_size=64, progress=False); t2 = time.perf_counter()
    per = (t2 - t1) / 100
    print(f"w{w} L{L} {conv}: {per*1e3:.1f} ms/step, epoch {per*len(x)/64:.1f} s", flush=True)
