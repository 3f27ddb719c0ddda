"""Experiment pipelines: presets, the order of stages, the files written.

Each module holds frozen-dataclass configs, named ``PRESETS``, ``get_config(...)`` and
``run(cfg, out_dir, *, seed, ...)``, which writes ``out_dir/results.json``, figures, arrays and
checkpoints. ``experiments/<name>.py`` parses flags and calls ``pipelines.<name>.run``. Library
modules never import a pipeline.

- ``classification``: MNIST / CelebA cGen (pre-train, alternate, evaluate, sweep α).
- ``make_data``: the simulated datasets (Husky demonstrations, arm scenes) and galleries.
- ``controllers``: the arm's classical controller and surrogate, the Husky MPC predictors and
  their closed loop.
- ``regression``: the arm regression cGen, verified in MJX.
- ``husky``: the Husky latent search (``prepare`` builds what it needs), verified in closed loop.
- ``robustness``: the paper's robustness analysis (noise baseline, counterfactual loss sweep).
"""
