"""One run's counterfactuals judged by oracles trained 4 epochs (the earlier presets) and 10 (this trial), same keys."""
# usage: TRIAL_ROOT=/tmp/cpu python THIS NAME SEED, after run_trial.sh has run NAME
import sys, dataclasses, numpy as np
from cgen_jax import nets
from cgen_jax.pipelines import classification as c
name, seed = sys.argv[1], int(sys.argv[2])
import os
out = os.path.join(os.environ.get("TRIAL_ROOT", "/tmp/cpu"), name)  # a trial run by run_trial.sh (checkpoints kept there)
npz = np.load(f"{out}/counterfactuals.npz"); x, xcf = npz["originals"], npz["counterfactuals"]
base = c.get_config("mnist", "improved", arch=dataclasses.replace(nets.mnist_arch(32, 64), conv="matmul"), clf_arch=nets.mnist_arch(16, 32))
task = c.load_task(base, seed=seed)
keys = c.run_keys(seed)
x8 = np.asarray(c._to_numpy_float(c._report_originals(task, base, 8)))
for ep in (4, 10):
    cfg = dataclasses.replace(base, oracle_epochs=ep, oracle2_epochs=ep, im_ae_epochs=1, im_ae_steps=1)
    j = c._train_judges(task, cfg, keys, False)
    v = c._validity(xcf, 8, j); r = c._validity(x8, 8, j)
    print(name, f"oracles {ep} epochs: val acc {j.report['val_accuracy']:.3f} / {j.report['oracle2']['val_accuracy']:.3f};",
          "counterfactuals CNN %.3f ResNet %.3f both %.3f;" % (v["validity"], v["validity_oracle2"], v["validity_both"]),
          "real eights CNN %.3f ResNet %.3f both %.3f" % (r["validity"], r["validity_oracle2"], r["validity_both"]), flush=True)
