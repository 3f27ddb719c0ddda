#!/bin/bash
# The code prior's GPU scan: the wide-G setting with the identity price (w 40) and the code prior
# (w 1) and the erase price (w 3), six seeds side by side on one GPU, each from scratch (no cached pre-training). On the
# device, from the repository root, with an MNIST copy in .devdata/mnist:
#   MEMF=0.1 T=480 bash docs/results/mnist_code_prior_trials/gpu_scan.sh
export PYTHONPATH=$PWD PYTHONUNBUFFERED=1 CGEN_DATA_DIR=$PWD/.devdata XLA_PYTHON_CLIENT_MEM_FRACTION=${MEMF:-0.1} TRIAL_ROOT=/tmp/tr
mkdir -p /tmp/tr
nvidia-smi --query-gpu=name --format=csv,noheader > $OUT/gpu.txt
python3 -c "import jax; print(jax.__version__, jax.devices())" >> $OUT/gpu.txt 2>&1
t() { (timeout ${T:-480} python3 -u docs/results/celeba_game_size_trials/trial.py "$@" > /tmp/tr/$1.log 2>&1; echo "rc $?" >> /tmp/tr/$1.log; python3 -c "
import json; r=json.load(open('/tmp/tr/$1/results.json')); sel=[(s['alpha'],s.get('edit_scale'),round(s['validity_both'],3),round(s['identity_retrieval_pixel'],2),round(s['residual_universality'],3)) for s in r.get('alpha_selection',[])]
print('$1', json.dumps({k: (round(v,3) if isinstance(v,float) else v) for k,v in r.items() if k in ('alpha','edit_scale','validity','validity_oracle2','validity_both','identity_retrieval_pixel','identity_retrieval_latent','residual_universality','transplant_validity','collapsed','holes','stroke_kept')}), 'real', json.dumps(r['real_target_images']), 'sel', sel, 'time', sum(r['timings_s'].values()))" >> $OUT/summary.txt 2>>$OUT/err.txt) & }
S='"edit_scales":[1.0,1.125,1.25,1.375,1.5],"alpha_select":[0.7,0.75,0.8],"sweep_alphas":[],"arch":["mnist",32,64],"ae_epochs":30,"clf_arch":["mnist",16,32]'
O='"oracle_epochs":10,"oracle2_epochs":10,"identity_weight":40.0,"code_prior_weight":1.0,"erase_weight":3.0'
for s in ${SEEDS:-0 1 2 3 4 5}; do
t P1i40e3_s$s mnist improved "{$S,$O,\"seed\":$s}"
done
wait
cd /tmp/tr && tar czf $OUT/scan.tgz --exclude=checkpoints --exclude=counterfactuals.npz --exclude=resume */results.json */*.png *.log
sort $OUT/summary.txt; cat $OUT/err.txt
