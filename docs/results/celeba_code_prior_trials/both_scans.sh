#!/bin/bash
# One device call for both owed scans, side by side: MNIST improved_gpu (mnist_code_prior_trials,
# seeds $MSEEDS) and the glasses with the code prior (this folder, seeds $GSEEDS), each to its
# own folder under $OUT. Carry [".devdata"] with .devdata/mnist and .devdata/celeba_subset.
#   MSEEDS="0 1 2" GSEEDS="2 3" T=470 bash docs/results/celeba_code_prior_trials/both_scans.sh
mkdir -p $OUT/m $OUT/g
(OUT=$OUT/m SEEDS=${MSEEDS:-0 1 2} bash docs/results/mnist_code_prior_trials/gpu_scan.sh > /tmp/m_stdout.txt 2>&1) &
(OUT=$OUT/g SEEDS=${GSEEDS:-2 3} SEEDS3=" " bash docs/results/celeba_code_prior_trials/gpu_scan.sh > /tmp/g_stdout.txt 2>&1) &
wait
cat $OUT/m/summary.txt $OUT/g/summary.txt
