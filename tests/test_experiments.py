"""End-to-end smoke tests of the experiment scripts on their tiny presets, and CLI errors."""

import ast
import importlib.util
import json
import os
import subprocess
import sys

import jax
import numpy as np
import pytest

from cgen_jax.io import dumps
from tests.conftest import REPO


def _load_script(name):
    spec = importlib.util.spec_from_file_location(f"exp_{name}", REPO / "experiments" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _check_provenance(res):
    """Every results.json says what made it: versions, device, commit and a clean flag."""
    prov = res["provenance"]
    assert {"jax", "jaxlib", "flax", "optax", "mujoco", "mujoco-mjx"} <= set(prov["versions"])
    assert prov["versions"]["jax"] and prov["device"] == res["device"]
    assert {"commit", "clean", "backend", "host_cpu", "xla_flags"} <= set(prov)


def _check_outputs(out, h, w, c):
    res = json.loads((out / "results.json").read_text())
    _check_provenance(res)
    for k in ("validity", "proximity_l1", "proximity_l2", "sparsity", "im1", "im2",
              "ms_per_counterfactual", "n", "alpha"):
        assert k in res and np.isfinite(res[k]), k
        assert k in res["identity_baseline"] or k in ("n", "alpha", "ms_per_counterfactual")
    assert {"l_g", "l_c", "l_p", "l_cgen", "c_acc", "c_real", "c_fake"} <= set(
        res["cgen_history"][0])
    for k in ("validity_oracle2", "validity_both", "identity_retrieval_pixel",
              "identity_retrieval_latent", "residual_universality", "residual_universality_core",
              "transplant_validity",
              "diversity", "im1_median", "im2_median"):
        assert np.isfinite(res[k]) and np.isfinite(res["identity_baseline"][k]), k
    assert isinstance(res["collapsed"], bool)
    assert res["validity_both"] <= min(res["validity"], res["validity_oracle2"])
    assert res["identity_baseline"]["identity_retrieval_pixel"] == 1.0  # x' = x keeps all
    assert res["oracle"]["oracle2"]["val_accuracy"] > 0
    steps = res["oracle"]["im_autoencoder_steps"]  # IM1 / IM2: equal steps for the three
    assert set(steps) == {"target", "original", "all"} and len(set(steps.values())) == 1
    for rep in (res["oracle"], res["oracle"]["oracle2"]):  # per-class recall, by class name
        assert set(rep["val_recall"]) == {res["original_class"], res["target_class"]} or len(
            rep["val_recall"]) == 10
        assert np.mean(list(rep["val_recall"].values())) == pytest.approx(
            rep["val_balanced_accuracy"])
    real = res["real_target_images"]  # the oracles on the report split's real targets
    assert real["n"] > 0 and 0 <= real["validity_both"] <= min(real["validity"],
                                                              real["validity_oracle2"])
    assert set(res["timings_s"]) >= {"pretrain_generator_s", "cgen_train_s", "alpha_sweep_s"}
    if c == 1:  # digits: the strokes' holes (beside the real targets') and the stroke kept
        for d in (res, res["identity_baseline"], real):
            assert set(d["holes"]) == {"0", "1", "2", "3+"}
            assert sum(d["holes"].values()) == pytest.approx(1.0)
        assert res["identity_baseline"]["stroke_kept"] == 1.0 and 0 <= res["stroke_kept"] <= 1
        assert res["identity_baseline"]["outline_kept"] == 1.0
        assert res["identity_baseline"]["outline_kept_share"] == 1.0
        assert res["stroke_kept"] <= res["outline_kept"] <= 1 and 0 <= res["outline_kept_other"] <= 1
        assert (out / "strokes.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    else:
        assert "holes" not in res and "stroke_kept" not in res and "outline_kept" not in res
        assert not (out / "strokes.png").exists()
    assert sorted(p.name for p in out.iterdir() if p.name.startswith(".")) == []  # no temp
    arr = np.load(out / "counterfactuals.npz")
    assert arr["originals"].shape == arr["counterfactuals"].shape == (res["n"], h, w, c)
    assert arr["counterfactuals"].dtype == np.float32
    assert 0.0 <= arr["counterfactuals"].min() and arr["counterfactuals"].max() <= 1.0
    # The saved counterfactuals are the evaluated ones: their L2 to the originals is the result.
    l2 = np.linalg.norm((arr["counterfactuals"] - arr["originals"]).reshape(res["n"], -1), axis=1)
    assert float(l2.mean()) == pytest.approx(res["proximity_l2"], rel=1e-4)
    for png in ("counterfactuals.png", "alpha_tradeoff.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (out / "checkpoints" / "generator").is_dir()
    return res


@pytest.mark.slow
def test_celeba_tiny_end_to_end(celeba_dir, tmp_path):
    out = tmp_path / "celeba"
    rc = _load_script("celeba").main(["--preset", "tiny", "--attribute", "Eyeglasses",
                                      "--data-dir", str(celeba_dir), "--out", str(out),
                                      "--no-progress"])
    assert rc == 0
    res = _check_outputs(out, 64, 64, 3)
    assert res["target_class"] == "Eyeglasses"
    # Same seed, same numbers: a second run from nothing writes the same results.json (but for
    # the fields that time the machine) and the same counterfactuals, bit for bit.
    from cgen_jax.pipelines.common import without_timings
    again = tmp_path / "again"
    assert _load_script("celeba").main(["--preset", "tiny", "--attribute", "Eyeglasses",
                                        "--data-dir", str(celeba_dir), "--out", str(again),
                                        "--no-progress"]) == 0
    assert without_timings(res) == without_timings(
        json.loads((again / "results.json").read_text()))
    np.testing.assert_array_equal(np.load(out / "counterfactuals.npz")["counterfactuals"],
                                  np.load(again / "counterfactuals.npz")["counterfactuals"])
    # The tiny CelebA preset plays the critic game: a frozen class signal (L_p), a critic.
    assert res["config"]["method"] == "critic" and res["cgen_history"][0]["l_p"] > 0
    # ... and judges with the normalised ResNet, as the improved CelebA presets do
    from cgen_jax import checkpoint
    o2 = checkpoint.restore(out / "checkpoints" / "oracle2")
    assert sum("GroupNorm" in k for k in o2) == 9  # 2 per block (2 stages x 2) + the head
    # C and the critic are sized by clf_arch (width 6), G by arch (width 4)
    import jax
    def conv_widths(name):
        return {x.shape[-1] for x in jax.tree.leaves(checkpoint.restore(out / "checkpoints" / name))
                if x.ndim == 4}
    assert conv_widths("adversary") == {6, 12, 24, 48}
    assert 4 in conv_widths("generator") and 6 not in conv_widths("generator")


def test_cli_missing_data_is_one_line(tmp_path, capsys):
    rc = _load_script("mnist").main(["--data-dir", str(tmp_path / "absent"), "--no-download",
                                     "--out", str(tmp_path / "o"), "--no-progress"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err.count("\n") == 0
    assert err.startswith("error: MNIST folder") and "--data-dir" in err
    assert not (tmp_path / "o").exists()  # nothing half-written


def test_experiments_ask_for_deterministic_gpu_kernels_only_while_they_can():
    """deterministic_gpu appends XLA's flag before the backends start, keeps a user's own
    setting of it (=false included), and changes nothing once they have started."""
    from cgen_jax.pipelines.common import DETERMINISTIC_GPU, deterministic_gpu
    env = {"XLA_FLAGS": "--xla_dump_to=/tmp/x"}
    assert deterministic_gpu(env, started=False)
    assert env["XLA_FLAGS"] == f"--xla_dump_to=/tmp/x {DETERMINISTIC_GPU}"
    assert deterministic_gpu(env, started=False) and env["XLA_FLAGS"].count("determin") == 1
    env = {}
    assert deterministic_gpu(env, started=False) and env["XLA_FLAGS"] == DETERMINISTIC_GPU
    off = {"XLA_FLAGS": "--xla_gpu_deterministic_ops=false"}
    assert not deterministic_gpu(off, started=False)
    assert off["XLA_FLAGS"] == "--xla_gpu_deterministic_ops=false"
    late = {}
    assert not deterministic_gpu(late, started=True) and late == {}
    jax.devices()  # this process's backends have started now
    assert not deterministic_gpu({})


def test_provenance_takes_the_source_commit_of_a_copy(monkeypatch):
    """A copy of the work tree elsewhere (a GPU machine's) records the commit it was given."""
    from cgen_jax.pipelines.common import provenance
    monkeypatch.delenv("CGEN_COMMIT", raising=False)
    own = provenance()
    assert "commit_from" not in own and own["clean"] in (True, False, None)
    monkeypatch.setenv("CGEN_COMMIT", "abc1234")
    monkeypatch.setenv("CGEN_CLEAN", "1")
    p = provenance()
    assert (p["commit"], p["clean"], p["commit_from"]) == ("abc1234", True, "CGEN_COMMIT")
    monkeypatch.setenv("CGEN_CLEAN", "0")
    assert provenance()["clean"] is False
    # Within fixed_source (a script's main_guard) the state it was entered with is kept.
    from cgen_jax.pipelines.common import fixed_source
    with fixed_source():
        monkeypatch.setenv("CGEN_COMMIT", "def5678")
        assert provenance()["commit"] == "abc1234"
    assert provenance()["commit"] == "def5678"


def test_cli_rejects_alpha_out_of_range(mnist_dir, tmp_path, capsys):
    rc = _load_script("mnist").main(["--alpha", "1.5", "--data-dir", str(mnist_dir),
                                     "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err == "error: alpha must be a number in [0, 1], got 1.5; pass e.g. alpha=0.8"
    assert not (tmp_path / "o").exists()


def test_celeba_cli_unknown_attribute(celeba_dir, tmp_path, capsys):
    rc = _load_script("celeba").main(["--attribute", "Glasses", "--data-dir", str(celeba_dir),
                                      "--out", str(tmp_path / "o"), "--no-progress"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "unknown CelebA attribute 'Glasses'" in err and "Eyeglasses" in err


@pytest.mark.slow
def test_notebook_executes(mnist_dir, tmp_path, monkeypatch):
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    monkeypatch.setenv("CGEN_DATA_DIR", str(mnist_dir.parent))
    monkeypatch.setenv("CGEN_NOTEBOOK_PRESET", "tiny")
    nb = nbformat.read(REPO / "notebooks" / "01_mnist_counterfactuals.ipynb", as_version=4)
    client = nbclient.NotebookClient(nb, timeout=600, kernel_name="python3",
                                     resources={"metadata": {"path": str(tmp_path)}})
    client.execute()
    assert (tmp_path / "runs" / "notebook_mnist_tiny" / "results.json").is_file()


@pytest.mark.slow
@pytest.mark.parametrize("name, made", [
    ("02_husky_latent_search", ["runs/notebook_husky_tiny/notebook_counterfactuals.png"]),
    ("03_robustness_sweep", ["runs/notebook_robustness_tiny/notebook_noise.png",
                             "runs/notebook_robustness_tiny/notebook_heatmap.png"]),
    ("04_bring_your_own_controller", ["runs/notebook_byo_tiny/results.json",
                                      "runs/notebook_byo_tiny/scene_all_demos_pose.png"])])
def test_husky_notebooks_execute(name, made, tmp_path, monkeypatch):
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    monkeypatch.setenv("CGEN_NOTEBOOK_PRESET", "tiny")
    nb = nbformat.read(REPO / "notebooks" / f"{name}.ipynb", as_version=4)
    assert all(not c.get("outputs") for c in nb.cells if c.cell_type == "code"), \
        "notebooks are stored without outputs"
    client = nbclient.NotebookClient(nb, timeout=600, kernel_name="python3",
                                     resources={"metadata": {"path": str(tmp_path)}})
    client.execute()
    for f in made:
        assert (tmp_path / f).stat().st_size > 1000, f


def _readme_block(heading: str) -> str:
    text = (REPO / "README.md").read_text()
    section = text.split(heading, 1)[1]
    return section.split("```python", 1)[1].split("```", 1)[0]


@pytest.mark.slow
def test_readme_api_snippet_runs_as_written(mnist_dir, tmp_path, monkeypatch):
    monkeypatch.setenv("CGEN_DATA_DIR", str(mnist_dir.parent))
    monkeypatch.chdir(tmp_path)
    scope: dict = {}
    exec(compile(_readme_block("## API in a few lines"), "README.md", "exec"), scope)
    assert scope["x_cf"].shape == scope["x"].shape
    # Its last lines are the MNIST experiment end to end (the CLI is the CelebA test's).
    res = _check_outputs(tmp_path / "runs" / "mnist_tiny", 28, 28, 1)
    assert res == json.loads(dumps(scope["results"]))  # returned = written (7 digits)
    assert res["original_class"] == "0" and res["target_class"] == "8"
    assert [r["alpha"] for r in res["alpha_sweep"]] == [0.2, 0.8]
    assert res["config"]["dataset"] == "mnist" and res["seed"] == 0


def test_import_leaves_matplotlib_backend_alone():
    code = ("import matplotlib; b = matplotlib.rcParams['backend']; import cgen_jax, "
            "cgen_jax.plots, cgen_jax.pipelines.classification; "
            "assert matplotlib.rcParams['backend'] == b, matplotlib.rcParams['backend']; "
            "import sys; assert 'matplotlib.pyplot' not in sys.modules")
    env = {**os.environ, "MPLBACKEND": "svg"}
    subprocess.run([sys.executable, "-c", code], check=True, env=env, cwd=REPO)


def test_library_modules_import_no_pipeline_and_draw_nothing():
    """Data flows one way: library modules never import a pipeline, the plots or matplotlib."""
    lib = [p for p in (REPO / "cgen_jax").rglob("*.py")
           if "pipelines" not in p.parts and p.name != "plots.py"]
    assert len(lib) > 15
    for path in lib:
        for node in ast.walk(ast.parse(path.read_text())):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            if isinstance(node, ast.ImportFrom) and node.module == "cgen_jax":
                names += [f"cgen_jax.{a.name}" for a in node.names]
            for n in names:
                assert not n.startswith(("cgen_jax.pipelines", "cgen_jax.plots", "matplotlib")), (
                    f"{path.relative_to(REPO)} imports {n}")


def test_reproduce_plans_every_seed_and_rejects_unknown_names(capsys):
    from cgen_jax.pipelines import reproduce as rp
    steps = rp.plan("quick")
    mnist = [argv for e, argv in steps if e.name == "mnist"]
    assert [a[a.index("--seed") + 1] for a in mnist] == ["0", "1", "2", "3", "4"]
    arm = [argv for e, argv in steps if e.name == "arm"]
    assert len(arm) == 1 and arm[0][arm[0].index("--seeds") + 1:][:3] == ["0", "1", "2"]
    script = _load_script("reproduce")
    assert script.main(["--only", "cartpole", "--dry-run"]) == 2
    assert "unknown experiment(s) cartpole" in capsys.readouterr().err
    with pytest.raises(ValueError, match="unknown preset"):
        rp.plan("tpu")


def test_reproduce_reads_finished_seeds_back_and_writes_their_summary_and_table(tmp_path):
    """A seed whose folder holds a finished run of the preset is not run again; the summary
    is over those runs and the README's table is rewritten from it."""
    import dataclasses

    from cgen_jax.io import to_jsonable
    from cgen_jax.pipelines import classification, reproduce as rp
    e = rp.EXPERIMENTS["mnist"]
    cfg = to_jsonable(dataclasses.asdict(classification.get_config("mnist", "improved")))
    for s, v in zip(e.seeds["quick"], (0.9, 0.8, 1.0, 0.9, 0.9)):
        d = tmp_path / e.folder("quick") / f"seed_{s}"
        d.mkdir(parents=True)
        (d / "results.json").write_text(json.dumps({
            "seed": s, "config": {**cfg, "alpha": 0.75}, "n": 100, "device": "cpu",
            "validity_both": v, "validity": v, "validity_oracle2": v,
            "identity_retrieval_pixel": 0.95, "residual_universality": 0.5,
            "collapsed": s == 4, "proximity_l2": 5.0, "timings_s": {"a_s": 1.0}}))
    (tmp_path / "docs").mkdir(exist_ok=True)
    start, end = rp.BLOCKS["results"]
    for f in ("README.md", "docs/RESULTS.md"):
        (tmp_path / f).write_text(f"# x\n{start}\n{end}\n")
    def no_training(*_):
        raise AssertionError("a finished seed was run again")
    out = rp.run("quick", only=["mnist"], root=tmp_path, log=lambda *_: None,
                 runner=no_training)
    assert out["mnist"]["validity_both"]["mean"] == pytest.approx(0.9)
    assert out["mnist"]["collapsed"]["per_seed"] == [0, 0, 0, 0, 1]
    table = (tmp_path / "README.md").read_text()
    assert "| mnist | CPU default | 0, 1, 2, 3, 4 | valid by both oracles 0.900 [" in table
    assert "flagged collapsed on 1 of 5" in table and "owed" in table  # the arm's row
    assert "| 0.0 min |" in table  # each run's timings_s: 1 s a seed
    assert rp.seed_minutes({"runs": [{"total_s": 60.0}, {"total_s": None}, {"total_s": 180.0}]}
                           ) == "2.0 min"
    assert rp.seed_minutes({"runs": [{}]}) == "–"
    # a run of another preset's config is not a finished run of this one
    bad = tmp_path / e.folder("quick") / "seed_0" / "results.json"
    r = json.loads(bad.read_text())
    for config in ({**r["config"], "rounds": r["config"]["rounds"] + 1},
                   {**r["config"], "alpha": 0.95}):  # an α the preset does not choose among
        bad.write_text(json.dumps({**r, "config": config}))
        assert rp.class_finished(bad, e, "quick", 0) is None
    assert rp.class_finished(bad.parents[1] / "seed_1" / "results.json", e, "quick", 0) is None
    # a command that fails leaves the others running and says which failed, in one line
    bad.unlink()
    calls = []
    def fails(script, argv, root):
        calls.append(argv)
        return 2
    with pytest.raises(RuntimeError, match="1 command.s. failed: python experiments/mnist.py"):
        rp.run("quick", only=["mnist"], root=tmp_path, log=lambda *_: None, runner=fails)
    assert len(calls) == 1 and calls[0][-1].endswith("seed_0")
    with pytest.raises(ValueError, match="seed_0/results.json is no finished run"):
        rp._summary(e, "quick", tmp_path)


def test_the_robustness_script_prints_a_single_seed_without_an_interval():
    """``robustness.py --seeds 2`` alone: one seed has no interval, and the summary's lines say
    the mean alone instead of failing on it."""
    ci = _load_script("robustness")._ci
    assert ci({"mean": 0.25, "ci": None}, "+.3f") == "+0.250"
    assert ci({"mean": 0.25, "ci": [0.1, 0.4]}, ".2f") == "0.25 [0.10, 0.40]"
    assert ci({"mean": None}, ".3f") == "nan"


def test_the_robustness_script_refuses_augmentation_flags_that_would_do_nothing(capsys):
    script = _load_script("robustness")
    for argv in (["--augment", "--augment-frames", "8"],  # the failure decks use layouts
                 ["--augment", "--augment-decks", "goal", "--augment-layouts", "8"],
                 ["--augment", "--augment-decks", "goal", "--augment-eval-layouts", "8"],
                 ["--augment-eval-layouts", "8"],
                 ["--augment", "--space", "latent", "--augment-decks", "goal"]):
        with pytest.raises(SystemExit):
            script.main(["--preset", "tiny", *argv])
        assert "--augment-" in capsys.readouterr().err
    # The library's mapping (which reproduce shares) says so as a ValueError.
    from cgen_jax.pipelines import robustness
    with pytest.raises(ValueError, match="need --augment"):
        robustness.config_from_args(robustness.parser().parse_args(["--augment-tours", "8"]))
    cfg = robustness.config_from_args(robustness.parser().parse_args(
        ["--preset", "tiny", "--augment", "--augment-tours", "8", "--modes", "pose"]))
    assert cfg.augment.tour_layouts == 8 and cfg.husky.scene_search.modes == ("pose",)


def test_a_run_saved_before_a_config_field_existed_matches_only_at_its_default():
    """``same_config``: a field the saved config lacks is the old behaviour only at the field's
    default (the arm's CPU runs predate ``presence_grad``; the GPU preset's value is not it)."""
    import dataclasses

    from cgen_jax.io import to_jsonable
    from cgen_jax.pipelines import regression
    from cgen_jax.pipelines.common import same_config
    for preset, same in (("quick", True), ("gpu", False)):
        cfg = regression.get_config(preset)
        saved = to_jsonable(dataclasses.asdict(cfg))
        assert same_config(saved, cfg)
        del saved["presence_grad"]
        assert same_config(saved, cfg) is same
    saved["n_slots"] = 5
    assert not same_config(saved, regression.get_config("quick"))
    assert not same_config(None, regression.get_config("quick"))


def test_an_augmentation_summary_of_other_settings_is_owed(tmp_path):
    """``_stale``: the robustness_augment row is current only when every seed's run is of the
    config the reproduction's command gives (here: a second draw of 64 layouts, not 256)."""
    import dataclasses

    from cgen_jax.io import write_json
    from cgen_jax.pipelines import reproduce as rp
    e = rp.EXPERIMENTS["robustness_augment"]
    cfg = rp._augment_config(e, "quick")
    assert cfg.augment.tour_layouts == 256 and cfg.augment.eval_layouts == 256
    seeds = list(e.seeds["quick"])
    summary = {"seeds": seeds, "augment": {"decks": "failure"}}
    for c, stale in ((cfg, None), (dataclasses.replace(cfg, augment=dataclasses.replace(
            cfg.augment, eval_layouts=64)), "seed 0's run is not of the preset's config")):
        for k in seeds:
            write_json(tmp_path / e.folder("quick") / f"seed_{k}" / "results.json",
                       {"seed": k, "space": "scene", "augment": {"controller": "b"},
                        "config": dataclasses.asdict(c)})
        assert rp._stale(e, "quick", summary, tmp_path) == stale
    assert "not the failure decks" in rp._stale(e, "quick", {**summary, "augment": {
        "decks": "goal"}}, tmp_path)
