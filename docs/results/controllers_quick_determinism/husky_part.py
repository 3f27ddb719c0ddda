"""Run the controllers experiment's Husky part (quick preset, seed 0) into argv[1]."""
import sys
import time
from pathlib import Path
import jax
from cgen_jax.io import write_json
from cgen_jax.pipelines import controllers as ct
cfg = ct.get_config("quick")
out = Path(sys.argv[1]); out.mkdir(parents=True, exist_ok=True)
k_arm, k_husky = jax.random.split(jax.random.key(0))
t0 = time.time()
res = ct.husky_part(cfg, k_husky, Path("/work/main/runs/data_quick"), out, False)
res["time_s"] = time.time() - t0
write_json(out / "results.json", res)
