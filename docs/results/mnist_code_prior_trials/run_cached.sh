#!/bin/bash
# bash docs/results/mnist_code_prior_trials/run_cached.sh NAME FROM_DIR 'EXTRA JSON'  (then look in $TRIAL_ROOT/NAME)
# The wide-G setting of mnist_oracle10_trials/run_trial.sh, with G's autoencoder and the judges
# loaded from FROM_DIR (a finished run of that setting and the same seed; cached_trial.py).
export CGEN_DATA_DIR=${CGEN_DATA_DIR:-/work/shared/data} JAX_PLATFORMS=cpu PYTHONUNBUFFERED=1 TRIAL_ROOT=${TRIAL_ROOT:-/tmp/cpu2}
S='"identity_weight":0.0,"code_prior_weight":0.0,"erase_weight":0.0,"edit_scales":[],"sweep_alphas":[],"arch":["mnist",32,64,"matmul"],"ae_epochs":30,"clf_arch":["mnist",16,32],"oracle_epochs":10,"oracle2_epochs":10'
mkdir -p $TRIAL_ROOT
python -u docs/results/mnist_code_prior_trials/cached_trial.py $1 $2 "{$S,$3}" > $TRIAL_ROOT/$1.log 2>&1
