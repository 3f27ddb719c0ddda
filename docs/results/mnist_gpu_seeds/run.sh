#!/bin/bash
# The MNIST GPU preset (improved_gpu) over seeds 0 1 2 in one device call, the three seeds side by
# side on the one GPU (XLA_PYTHON_CLIENT_MEM_FRACTION=0.3 each): their timings are for a shared GPU.
# Carry [".devdata/mnist", ".devdata/part0"] (part0 is only copied to /tmp/dd for a later CelebA call).
# From the repository root on the device:  T=540 bash docs/results/mnist_gpu_seeds/run.sh
export CGEN_COMMIT=${CGEN_COMMIT:-d6bda9f} CGEN_CLEAN=${CGEN_CLEAN:-1} PYTHONUNBUFFERED=1 PYTHONPATH=$PWD
export CGEN_DATA_DIR=$PWD/.devdata XLA_PYTHON_CLIENT_MEM_FRACTION=0.3
mkdir -p /tmp/dd runs/mnist_gpu_seeds
[ -f .devdata/part0/faces.npz ] && cp .devdata/part0/faces.npz /tmp/dd/faces.npz
nvidia-smi --query-gpu=name --format=csv,noheader > $OUT/gpu.txt
python3 -c "import jax; print(jax.__version__); print(jax.devices())" >> $OUT/gpu.txt 2>&1
for s in ${SEEDS:-0 1 2}; do
  d=runs/mnist_gpu_seeds/seed_$s; mkdir -p $d
  ( start=$(date +%s)
    timeout ${T:-540} python3 -u experiments/mnist.py --preset improved_gpu --no-progress --seed $s \
      --out $d --no-download > $d/log.txt 2>&1
    echo "rc $? wall_s $(( $(date +%s) - start ))" >> $d/log.txt ) &
  pids="$pids $!"
done
( while sleep 60; do for s in ${SEEDS:-0 1 2}; do echo "$(date +%T) seed_$s: $(tail -n 1 runs/mnist_gpu_seeds/seed_$s/log.txt | cut -c1-150)"; done; done ) &
mon=$!
wait $pids
kill $mon
cd runs/mnist_gpu_seeds && tar czf $OUT/mnist_gpu_seeds.tgz --exclude=checkpoints --exclude=counterfactuals.npz \
  --exclude=data --exclude=resume seed_*
for s in ${SEEDS:-0 1 2}; do echo "== seed_$s"; tail -n 3 seed_$s/log.txt; ls seed_$s; done
cat $OUT/gpu.txt
