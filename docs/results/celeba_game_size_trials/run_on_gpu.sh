#!/bin/bash
# Session 12 scan: does a stronger class classifier C / critic rescue the CPU-sized G? (validation decides)
# usage, from the repository root: OUT=out JOBS="$(cat docs/results/celeba_game_size_trials/jobs_1.txt)" bash docs/results/celeba_game_size_trials/run_on_gpu.sh
export PYTHONPATH=$PWD PYTHONUNBUFFERED=1 CGEN_DATA_DIR=${CGEN_DATA_DIR:-$PWD/.devdata} XLA_PYTHON_CLIENT_MEM_FRACTION=${MEMF:-0.08}
nvidia-smi --query-gpu=name --format=csv,noheader > $OUT/gpu.txt
python3 -c "
from cgen_jax.data import load_celeba
load_celeba(None, attribute='Smiling', image_size=64, progress=False)" > $OUT/cache.log 2>&1
t() { (timeout ${T:-520} python3 -u docs/results/celeba_game_size_trials/trial.py "$@" > /tmp/$1.log 2>&1; echo "rc $?" >> /tmp/$1.log; grep -H "on validation\|chose\|validity .* wrote\|^rc\|Error" /tmp/$1.log | sed 's#^/tmp/##' >> $OUT/summary.txt; python3 -c "
import json,sys; r=json.load(open('/tmp/$1/results.json')); print('$1', json.dumps({k: r.get(k) for k in ('alpha','validity','validity_oracle2','validity_both','identity_retrieval_pixel','residual_universality','transplant_validity','diversity','collapsed','proximity_l2','timings_s','real_target_images')}))" >> $OUT/summary.txt 2>/dev/null) & }
S='"alpha_select":[0.5,0.6,0.7],"sweep_alphas":[]'
eval "$JOBS"
wait
cd /tmp && tar czf $OUT/scan.tgz --exclude=checkpoints --exclude=counterfactuals.npz --exclude=resume */results.json */*.png *.log
cat $OUT/summary.txt
