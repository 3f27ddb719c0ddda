"""One CelebA/MNIST classification trial: preset + overrides (JSON), archs given as [size|mnist, width, latent]."""
import sys, json
from cgen_jax import nets
from cgen_jax.pipelines import classification as c
name, dataset, preset, extra = sys.argv[1], sys.argv[2], sys.argv[3], json.loads(sys.argv[4])
seed = int(extra.pop("seed", 0))
import dataclasses
def arch(v):
    a = nets.mnist_arch(v[1], v[2]) if v[0] == "mnist" else nets.rgb_arch(v[0], v[1], v[2])
    return dataclasses.replace(a, conv=v[3]) if len(v) > 3 else a
for k in ("arch", "oracle_arch", "clf_arch"):
    if k in extra: extra[k] = arch(extra[k])
for k in ("alpha_select", "sweep_alphas", "edit_scales"):
    if k in extra: extra[k] = tuple(extra[k])
cfg = c.get_config(dataset, preset, **extra)
print(cfg, flush=True)
import os
c.run(cfg, os.path.join(os.environ.get("TRIAL_ROOT", "/tmp"), name), seed=seed, progress=False)
