import sys, json
from cgen_jax import nets
from cgen_jax.pipelines import classification as c
name, attr, size, w, ow, ae_ep = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), int(sys.argv[5]), int(sys.argv[6])
extra = json.loads(sys.argv[7]) if len(sys.argv) > 7 else {}
for k in ("alpha_select", "sweep_alphas"):
    if k in extra: extra[k] = tuple(extra[k])
cfg = c.get_config("celeba", "improved", attribute=attr, arch=nets.rgb_arch(size, w, 64),
                   oracle_arch=nets.rgb_arch(size, ow, 64), ae_epochs=ae_ep, **extra)
print(cfg, flush=True)
c.run(cfg, f"/tmp/s11/{name}", progress=False)
