"""The outline measures (metrics.outline_kept, new this session) of the session-19 trials and
of the preset's earlier runs, from their saved counterfactuals (kept under /tmp on the machine
that ran them; the npz files are not in the repository):

    python docs/results/mnist_session19_trials/outline.py /tmp/cpu5/E10r6M_s0 ... > outline.txt
"""
import sys

import numpy as np

from cgen_jax import metrics

for d in sys.argv[1:]:
    z = np.load(f"{d}/counterfactuals.npz")
    x, x_cf = z["originals"], z["counterfactuals"]
    kept = metrics.outline_kept(x, x_cf)
    other = metrics.outline_kept(x, np.roll(x_cf, 1, 0))
    print(f"{d.rstrip('/').split('/')[-1]:12s} n {len(x):3d}  stroke kept {metrics.stroke_kept(x, x_cf):.3f}"
          f"  outline within 1 px {kept.mean():.3f} (share >= 0.9: {np.mean(kept >= 0.9):.2f})"
          f"  against another zero's counterfactual {other.mean():.3f} ({np.mean(other >= 0.9):.2f})")
