#!/bin/bash
# The CelebA GPU preset (improved_gpu) for one attribute (A=Smiling or A=Eyeglasses) over seeds 0 1 2
# in one device call, the three seeds side by side on the one GPU (XLA_PYTHON_CLIENT_MEM_FRACTION=0.3
# each): their timings are for a shared GPU. The faces travel in two halves: an earlier call on the
# same warm machine copied .devdata/part0/faces.npz to /tmp/dd/faces.npz (docs/results/mnist_gpu_seeds/run.sh);
# this one carries [".devdata/part1", ".devdata/list_attr_celeba.txt", ".devdata/list_eval_partition.txt",
# ".devdata/faces_webp.py"] (faces_webp.py: git show 75c2227:docs/results/celeba_code_prior_trials/faces_webp.py)
# and rebuilds the loader's cache as docs/results/celeba_cpu_budget_trials/gpu_scan.sh does.
# From the repository root on the device:  A=Smiling (or A=Eyeglasses) T=540 bash docs/results/celeba_smiling_gpu_seeds/run.sh
export CGEN_COMMIT=${CGEN_COMMIT:-d6bda9f} CGEN_CLEAN=${CGEN_CLEAN:-1} PYTHONUNBUFFERED=1 PYTHONPATH=$PWD
export CGEN_DATA_DIR=$PWD/.devdata XLA_PYTHON_CLIENT_MEM_FRACTION=0.3
A=${A:-Smiling}; a=$(echo $A | tr A-Z a-z); R=runs/celeba_${a}_gpu_seeds
mkdir -p .devdata/celeba_subset $R
nvidia-smi --query-gpu=name --format=csv,noheader > $OUT/gpu.txt
python3 -c "import jax; print(jax.__version__); print(jax.devices())" >> $OUT/gpu.txt 2>&1
if [ ! -f .devdata/celeba_subset/faces_webp.npz ]; then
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
python3 .devdata/faces_webp.py unpack .devdata/celeba_subset >> $OUT/gpu.txt 2>&1 || exit 1
fi
pids=
for s in ${SEEDS:-0 1 2}; do
  d=$R/seed_$s; mkdir -p $d
  ( start=$(date +%s)
    timeout ${T:-540} python3 -u experiments/celeba.py --preset improved_gpu --attribute $A --no-progress \
      --seed $s --out $d > $d/log.txt 2>&1
    echo "rc $? wall_s $(( $(date +%s) - start ))" >> $d/log.txt ) &
  pids="$pids $!"
done
( while sleep 60; do for s in ${SEEDS:-0 1 2}; do echo "$(date +%T) seed_$s: $(tail -n 1 $R/seed_$s/log.txt | cut -c1-150)"; done; done ) &
mon=$!
wait $pids
kill $mon
cd $R && tar czf $OUT/celeba_${a}_gpu_seeds.tgz --exclude=checkpoints --exclude=counterfactuals.npz \
  --exclude=data --exclude=resume seed_*
for s in ${SEEDS:-0 1 2}; do echo "== seed_$s"; tail -n 3 seed_$s/log.txt; ls seed_$s; done
cat $OUT/gpu.txt
