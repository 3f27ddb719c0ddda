"""Where a run's edits differ from face to face: the energy of the mean edit and of the per-face
rest, Δ = x' − x (the latent-shift G₀ is the identity), by image row, and the share of each in
the 16 rows that hold most of the mean edit (the eyes, for the glasses).

  python docs/results/celeba_code_prior_trials/edit_energy.py RUN/counterfactuals.npz
"""
import sys

import numpy as np

d = np.load(sys.argv[1])
x, x_cf = (d[k].astype(np.float64) for k in ("originals", "counterfactuals"))
delta = x_cf - x
mean = delta.mean(0)
rest = delta - mean
e_mean, e_rest = (mean ** 2).sum(-1), (rest ** 2).mean(0).sum(-1)  # [H, W] per pixel
band = np.sort(np.argsort(-e_mean.sum(1))[:16])
print(f"n {len(x)}; residual universality {e_mean.sum() / (e_mean.sum() + e_rest.sum()):.3f}")
print(f"energy per face: mean edit {e_mean.sum():.1f}, per-face rest {e_rest.sum():.1f}")
print(f"the mean edit's 16 strongest rows: {band.tolist()}")
print(f"share in those rows: mean edit {e_mean[band].sum() / e_mean.sum():.3f}, per-face rest "
      f"{e_rest[band].sum() / e_rest.sum():.3f} (16 of {x.shape[1]} rows: "
      f"{16 / x.shape[1]:.3f} if spread evenly)")
inside = e_mean[band].sum() / (e_mean[band].sum() + e_rest[band].sum())
outside = (e_mean.sum() - e_mean[band].sum()) / (e_mean.sum() + e_rest.sum() - e_mean[band].sum()
                                                 - e_rest[band].sum())
print(f"universality within those rows {inside:.3f}, outside them {outside:.3f}")
