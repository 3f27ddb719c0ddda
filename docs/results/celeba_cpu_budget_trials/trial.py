"""One trial of the CelebA CPU default: the `improved` preset with overrides (JSON); "decoder"
sets the form of G's (and the IM autoencoders') decoder, ``nets.ConvArch.decoder``:
  python trial.py NAME ATTRIBUTE '{"alpha_select": [], "alpha": 0.7, "decoder": "mirrored"}'
writes $TRIAL_ROOT/NAME."""
import dataclasses
import json
import os
import sys

from cgen_jax.pipelines import classification as c

name, attribute, extra = sys.argv[1], sys.argv[2], json.loads(sys.argv[3])
seed = int(extra.pop("seed", 0))
for k in ("alpha_select", "sweep_alphas"):
    if k in extra:
        extra[k] = tuple(extra[k])
if "decoder" in extra:
    base = c.get_config("celeba", "improved")
    extra["arch"] = dataclasses.replace(base.arch, decoder=extra.pop("decoder"))
cfg = c.get_config("celeba", "improved", attribute=attribute, **extra)
print(cfg, flush=True)
c.run(cfg, os.path.join(os.environ.get("TRIAL_ROOT", "/tmp"), name), seed=seed, progress=False)
