#!/bin/bash
# Can the CelebA CPU default (`improved`) fit 15 minutes? G's autoencoder pre-training (40
# epochs at a constant 1e-3: about 1000 s of the 31-45 min on two cores) against a one-cycle
# step (train.one_cycle) over 12 / 16 / 20 epochs, and α fixed at 0.7 (every selection so far
# chose it) instead of chosen among 0.5 / 0.6 / 0.7. Side by side on one GPU, each from nothing.
# The faces travel in two halves (the tree and all the faces exceed what one call may carry): a
# first call puts .devdata/part0 under /tmp/dd, the second (this script) adds part1. From the
# repository root on the device, carry [".devdata"]:  T=540 bash docs/results/celeba_cpu_budget_trials/gpu_scan.sh
export PYTHONPATH=$PWD PYTHONUNBUFFERED=1 CGEN_DATA_DIR=$PWD/.devdata XLA_PYTHON_CLIENT_MEM_FRACTION=${MEMF:-0.1} TRIAL_ROOT=/tmp/tr
mkdir -p /tmp/tr .devdata/celeba_subset
nvidia-smi --query-gpu=name --format=csv,noheader > $OUT/gpu.txt
python3 -c "import jax, flax; print('jax', jax.__version__, 'flax', flax.__version__, jax.devices())" >> $OUT/gpu.txt 2>&1
python3 - <<'PY' >> $OUT/gpu.txt 2>&1 || exit 1
import numpy as np, shutil
parts = [np.load(p) for p in ("/tmp/dd/faces.npz", ".devdata/part1/faces.npz")]
data = np.concatenate([p["data"] for p in parts])
off = np.concatenate([parts[0]["offsets"], parts[1]["offsets"][1:] + parts[0]["offsets"][-1]])
np.savez(".devdata/celeba_subset/faces_webp.npz", data=data, offsets=off)
for f in ("list_attr_celeba.txt", "list_eval_partition.txt"):
    shutil.copy(".devdata/" + f, ".devdata/celeba_subset/" + f)
print(len(off) - 1, "faces")
PY
python3 docs/results/celeba_code_prior_trials/faces_webp.py unpack .devdata/celeba_subset >> $OUT/gpu.txt 2>&1 || exit 1
t() { (timeout ${T:-540} python3 -u docs/results/celeba_cpu_budget_trials/trial.py "$@" > /tmp/tr/$1.log 2>&1; echo "rc $?" >> /tmp/tr/$1.log; python3 -c "
import json; r=json.load(open('/tmp/tr/$1/results.json'))
print('$1', json.dumps({k: (round(v,3) if isinstance(v,float) else v) for k,v in r.items() if k in ('alpha','validity','validity_oracle2','validity_both','identity_retrieval_pixel','identity_retrieval_latent','residual_universality','transplant_validity','diversity','proximity_l2','collapsed')}), 'real', json.dumps(r['real_target_images']), 'ae_loss', round(r['generator_pretrain_loss'][-1], 5), 'time', {k: round(v) for k, v in r['timings_s'].items()})" >> $OUT/summary.txt 2>>$OUT/err.txt) & }
F='"alpha_select":[],"alpha":0.7'
for A in Eyeglasses Smiling; do
if [ "${SCAN:-schedule}" = schedule ]; then  # the first call (ca5291e)
t ${A}_B40 $A "{$F}"
t ${A}_O12 $A "{$F,\"ae_schedule\":\"one_cycle\",\"ae_epochs\":12,\"ae_peak_lr\":0.003}"
t ${A}_O16 $A "{$F,\"ae_schedule\":\"one_cycle\",\"ae_epochs\":16,\"ae_peak_lr\":0.003}"
t ${A}_O20 $A "{$F,\"ae_schedule\":\"one_cycle\",\"ae_epochs\":20,\"ae_peak_lr\":0.002}"
else  # SCAN=mirrored: the mirrored decoder, 40 and 60 epochs at the constant step
t ${A}_M40 $A "{$F,\"decoder\":\"mirrored\"}"
t ${A}_M60 $A "{$F,\"decoder\":\"mirrored\",\"ae_epochs\":60}"
fi
done
wait
cd /tmp/tr && tar czf $OUT/scan.tgz --exclude=checkpoints --exclude=counterfactuals.npz --exclude=resume */results.json */*.png *.log
sort $OUT/summary.txt; cat $OUT/err.txt
