#!/bin/bash
# carry [".whl"]; from the repository root: bash docs/results/arm_gpu_seeds/trials.sh
export PYTHONPATH=$PWD PYTHONUNBUFFERED=1
python3 -m pip install -q --no-deps .whl/*.whl > /dev/null 2>&1
mkdir -p /tmp/trials && timeout ${T:-540} python3 docs/results/arm_gpu_seeds/trials.py /tmp/trials $NAMES 2>&1 | grep -v "^\[arm\]" | tail -20
cp /tmp/trials/trials.json $OUT/ 2>/dev/null
for n in /tmp/trials/*/; do [ -f $n/counterfactuals.png ] && cp $n/counterfactuals.png $OUT/$(basename $n).png; done
