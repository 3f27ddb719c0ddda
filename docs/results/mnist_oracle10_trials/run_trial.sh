#!/bin/bash
# The session-13 MNIST trials (this 2-core CPU), from the repository root:
#   bash docs/results/mnist_oracle10_trials/run_trial.sh NAME 'EXTRA JSON'   (then look in $TRIAL_ROOT/NAME)
# Wo_s2:   '"seed":2'
# Wom0_s2: '"class_loss":"margin","class_margin":0.0,"seed":2'    Wom1_s2: the same with 1.0
# Wot_s0 / Wot_s1: '"edit_scales":[0.875,1.0,1.125,1.25,1.5],"seed":0' (1)
# Wotc_s0: '"edit_scales":[0.875,1.0,1.125,1.25,1.5],"critic_weight":0.3,"seed":0'
# Wo and Wom ran two at a time; Wot and Wotc alone.
export CGEN_DATA_DIR=${CGEN_DATA_DIR:-/work/shared/data} JAX_PLATFORMS=cpu PYTHONUNBUFFERED=1 TRIAL_ROOT=${TRIAL_ROOT:-/tmp/cpu}
S='"identity_weight":0.0,"code_prior_weight":0.0,"erase_weight":0.0,"edit_scales":[],"alpha_select":[0.7,0.75,0.8],"sweep_alphas":[],"arch":["mnist",32,64,"matmul"],"ae_epochs":30,"clf_arch":["mnist",16,32],"oracle_epochs":10,"oracle2_epochs":10'
# The first four fields keep the `improved` preset as it was before MNIST_SHAPE (2026-12-17);
# the extra JSON overrides them.
python -u docs/results/celeba_game_size_trials/trial.py $1 mnist improved "{$S,$2}" > $TRIAL_ROOT/$1.log 2>&1
