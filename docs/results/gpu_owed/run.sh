#!/bin/bash
# The owed GPU runs in one device call, side by side, each from scratch with the presets as they
# are now (IM autoencoders at equal steps, the paper presets scored on the test originals):
# MNIST improved_gpu seeds 0 to 4 (3 and 4 fresh: session 19 chose its prices on 0 to 2), and
# the three paper presets (MNIST, glasses, smile). From the repository root, carry [".devdata"] (.devdata/mnist, .devdata/celeba_subset from faces_webp.py):
#   MEMF=0.1 T=480 bash docs/results/gpu_owed/run.sh
export PYTHONPATH=$PWD PYTHONUNBUFFERED=1 CGEN_DATA_DIR=$PWD/.devdata XLA_PYTHON_CLIENT_MEM_FRACTION=${MEMF:-0.1}
R=/tmp/owed; mkdir -p $R
nvidia-smi --query-gpu=name --format=csv,noheader > $OUT/gpu.txt
python3 -c "import jax; print(jax.__version__, jax.devices())" >> $OUT/gpu.txt 2>&1
python3 docs/results/celeba_code_prior_trials/faces_webp.py unpack .devdata/celeba_subset >> $OUT/gpu.txt 2>&1 || exit 1
go() { name=$1; shift; (timeout ${T:-480} python3 -u "$@" --out $R/$name --no-progress > $R/$name.log 2>&1; echo "rc $?" >> $R/$name.log) & }
for s in ${SEEDS:-0 1 2 3 4}; do go mnist_improved_gpu_s$s experiments/mnist.py --preset improved_gpu --seed $s; done
go mnist_paper experiments/mnist.py --preset paper
go celeba_eyeglasses_paper experiments/celeba.py --attribute Eyeglasses --preset paper
go celeba_smiling_paper experiments/celeba.py --attribute Smiling --preset paper
wait
for d in $R/*/; do n=$(basename $d); [ -f $d/results.json ] && python3 -c "
import json; r=json.load(open('$d/results.json'))
print('$n', json.dumps({k: (round(v,3) if isinstance(v,float) else v) for k,v in r.items() if k in ('alpha','edit_scale','validity','validity_oracle2','validity_both','identity_retrieval_pixel','identity_retrieval_latent','residual_universality','residual_universality_core','transplant_validity','diversity','proximity_l2','im1','im2','stroke_kept','collapsed','n')}), 'time', round(sum(r['timings_s'].values())))" >> $OUT/summary.txt; done
cd $R && tar czf $OUT/owed.tgz --exclude=checkpoints --exclude=resume --exclude='celeba*/counterfactuals.npz' */ *.log
cat $OUT/gpu.txt $OUT/summary.txt; tail -3 $R/*.log
