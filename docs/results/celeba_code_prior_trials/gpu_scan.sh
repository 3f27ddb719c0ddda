#!/bin/bash
# Does the code prior (x' should encode near some real glasses face; MNIST's w 1) lower the glasses'
# universality at GPU size? `improved_gpu` Eyeglasses with code_prior_weight 1 on seeds 0-4, and
# 3 on the two flagged seeds, side by side on one GPU, each from scratch. On the device, from the
# repository root, with .devdata/celeba_subset made by faces_webp.py pack (carry [".devdata"]):
#   MEMF=0.1 T=500 bash docs/results/celeba_code_prior_trials/gpu_scan.sh
export PYTHONPATH=$PWD PYTHONUNBUFFERED=1 CGEN_DATA_DIR=$PWD/.devdata XLA_PYTHON_CLIENT_MEM_FRACTION=${MEMF:-0.1} TRIAL_ROOT=/tmp/tr
mkdir -p /tmp/tr
nvidia-smi --query-gpu=name --format=csv,noheader > $OUT/gpu.txt
python3 -c "import jax; print(jax.__version__, jax.devices())" >> $OUT/gpu.txt 2>&1
python3 docs/results/celeba_code_prior_trials/faces_webp.py unpack .devdata/celeba_subset >> $OUT/gpu.txt 2>&1 || exit 1
t() { (timeout ${T:-500} python3 -u docs/results/celeba_game_size_trials/trial.py "$@" > /tmp/tr/$1.log 2>&1; echo "rc $?" >> /tmp/tr/$1.log; python3 -c "
import json; r=json.load(open('/tmp/tr/$1/results.json')); sel=[(s['alpha'],round(s['validity_both'],3),round(s['identity_retrieval_pixel'],3),round(s['residual_universality'],3)) for s in r.get('alpha_selection',[])]
print('$1', json.dumps({k: (round(v,3) if isinstance(v,float) else v) for k,v in r.items() if k in ('alpha','validity','validity_oracle2','validity_both','identity_retrieval_pixel','identity_retrieval_latent','residual_universality','transplant_validity','diversity','proximity_l2','collapsed')}), 'real', json.dumps(r['real_target_images']), 'sel', sel, 'time', round(sum(r['timings_s'].values())))" >> $OUT/summary.txt 2>>$OUT/err.txt) & }
for s in ${SEEDS:-0 1 2 3 4}; do
t G_cp1_s$s celeba improved_gpu "{\"attribute\":\"Eyeglasses\",\"code_prior_weight\":1.0,\"seed\":$s}"
done
for s in ${SEEDS3:-2 3}; do
t G_cp3_s$s celeba improved_gpu "{\"attribute\":\"Eyeglasses\",\"code_prior_weight\":3.0,\"seed\":$s}"
done
wait
cd /tmp/tr && tar czf $OUT/scan.tgz --exclude=checkpoints --exclude=counterfactuals.npz --exclude=resume */results.json */*.png *.log
sort $OUT/summary.txt; cat $OUT/err.txt
