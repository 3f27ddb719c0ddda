"""How much would the code prior bite on glasses? The codes of no-glasses and glasses faces under
G's pre-trained autoencoder (a trial's resume checkpoint, fit_0 = the autoencoder's) against
the bank of training glasses codes and its scale (losses.code_scale), as classification.code_prior.
  python prior_activity.py /tmp/cpu3/C_cp1_s0/resume/fit_0 [CELEBA_SUBSET_DIR]"""
import sys, numpy as np, orbax.checkpoint as ocp
from cgen_jax import nets, losses, train
from cgen_jax.pipelines import classification as c
cfg = c.get_config("celeba", "improved", attribute="Eyeglasses")
G = nets.LatentShiftGenerator(cfg.arch)
ck = ocp.CheckpointManager(sys.argv[1])
step = ck.latest_step()
params = ck.restore(step, args=ocp.args.Composite(tree=ocp.args.StandardRestore()))["tree"]["state"]["params"]

task = c.load_task(cfg, sys.argv[2] if len(sys.argv) > 2 else "../shared/data/celeba_subset",
                   progress=False)
enc = train.make_predict(G, method="encode")
x_t = task.train_x[task.train_y == 1]
bank = np.asarray(enc(params, x_t)); s = losses.code_scale(bank)
for name, x in (("val no-glasses", task.val_x[task.val_y == 0][:300]),
                ("val glasses", task.val_x[task.val_y == 1]),
                ("test no-glasses", task.test_x[task.test_y == 0][:300])):
    z = np.asarray(enc(params, x))
    d = np.asarray(losses._mean_sq_dist(z, bank)).min(1) / s  # code_prior_hinge's n_i / s
    print(f"epoch {step} {name}: n={len(z)} nearest/scale median {np.median(d):.2f}, "
          f"share > 1 (priced) {np.mean(d > 1):.2f}, mean hinge {np.mean(np.maximum(d - 1, 0)):.3f}")
