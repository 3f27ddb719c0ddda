"""Same seed, same numbers: two MNIST classification runs from nothing with one seed write the
same results.json (but for the fields that time the machine) and the same counterfactuals.
(CelebA, the arm, the controllers and robustness.py are checked beside their end-to-end
tests.)"""

import json

import numpy as np
import pytest

from cgen_jax.pipelines import classification
from cgen_jax.pipelines.common import without_timings


@pytest.mark.slow
def test_mnist_same_seed_same_results(mnist_dir, tmp_path):
    # α chosen on the validation half, the report on the held-out one: the selection path too
    cfg = classification.get_config("mnist", "tiny", report_split="test", alpha_select=(0.2, 0.8))
    for i in range(2):
        classification.run(cfg, tmp_path / f"run{i}", seed=3, data_dir=mnist_dir,
                           download=False, progress=False, log=lambda m: 0)
    a, b = (json.loads((tmp_path / f"run{i}" / "results.json").read_text()) for i in range(2))
    assert "timings_s" in a and without_timings(a) == without_timings(b)
    # the tiny preset trains on the first max_train training images only
    y = classification.load_task(cfg, mnist_dir, seed=3, download=False).train_y
    assert cfg.max_train == 2000 and len(y) > 2000
    assert (a["n_train_original"], a["n_train_target"]) == (np.sum(y[:2000] == 0),
                                                            np.sum(y[:2000] == 8))
    sel = a["alpha_selection"]
    assert [c["alpha"] for c in sel] == [0.2, 0.8] and "alpha_select_s" in a["timings_s"]
    assert a["alpha"] == sel[classification.choose_alpha(sel)]["alpha"]
    np.testing.assert_array_equal(np.load(tmp_path / "run0" / "counterfactuals.npz")["counterfactuals"],
                                  np.load(tmp_path / "run1" / "counterfactuals.npz")["counterfactuals"])
