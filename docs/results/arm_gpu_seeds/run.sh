#!/bin/bash
# The arm's GPU preset over seeds in one device call (carry [".whl"]: the cp312 MuJoCo wheels,
# see the README's GPU section). From the repository root: T=540 bash docs/results/arm_gpu_seeds/run.sh
export PYTHONPATH=$PWD PYTHONUNBUFFERED=1
python3 -m pip install -q --no-deps .whl/*.whl > $OUT/install.txt 2>&1
nvidia-smi --query-gpu=name --format=csv,noheader > $OUT/gpu.txt
python3 -c "import jax, mujoco; print(jax.__version__, mujoco.__version__, jax.devices())" >> $OUT/gpu.txt 2>&1
R=/tmp/arm_gpu; mkdir -p $R
( while sleep 30; do echo "$(date +%T) $(tail -c 300 $R/log.txt | tr '\r' '\n' | tail -1)"; done ) &
timeout ${T:-540} python3 -u experiments/arm.py --preset gpu --seeds ${SEEDS:-0 1 2} --out $R --no-progress > $R/log.txt 2>&1
echo "rc $?" >> $R/log.txt
kill %1
cp $R/log.txt $OUT/
[ -f $R/seeds.json ] && cp $R/seeds.json $R/seeds.png $OUT/
cd $R && tar czf $OUT/arm_gpu.tgz --exclude=checkpoints --exclude=resume --exclude='*.npz' seed_*/ 2>/dev/null
tail -30 $OUT/log.txt
