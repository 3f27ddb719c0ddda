"""Every published number from one command: each experiment over its seeds, summaries, tables.

``EXPERIMENTS`` names, per experiment and per machine preset (``quick``: each experiment's CPU
default; ``gpu``: its GPU preset), the script, its arguments and its seeds. ``run`` runs them
into ``docs/results/<folder>/seed_<s>/`` (a seed already finished there with the same settings
is read back, not run again), writes ``<folder>/seeds.json`` (mean, std and the 95 % Student-t
interval over the seeds of each headline number, with the provenance of every run) and
rewrites the headline tables of the README and ``docs/RESULTS.md`` from those JSON files
(``render``): no number inside the tables' markers is typed by hand.
"""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path
from typing import Callable, NamedTuple

import numpy as np

from cgen_jax import metrics, plots
from cgen_jax.io import as_written, write_json
from cgen_jax.pipelines import classification, regression, robustness
from cgen_jax.pipelines.common import (finished_results, mean_ci, run_record, runs_line,
                                       same_config)

ROOT = Path(__file__).resolve().parents[2]
PRESETS = {"quick": "CPU default", "gpu": "GPU preset"}


class Experiment(NamedTuple):
    """One experiment of the reproduction: ``script`` in ``experiments/``, its arguments per
    machine preset (an experiment preset among them), the seeds per machine preset, and
    whether the script takes ``--seeds`` itself (else it runs once a seed here)."""
    name: str
    script: str
    args: dict[str, tuple[str, ...]]
    seeds: dict[str, tuple[int, ...]]
    own_seeds: bool = False

    def flags(self, preset: str) -> dict[str, str]:
        """The script's ``--flag value`` arguments at ``preset``, as a dict."""
        return dict(zip(self.args[preset][::2], self.args[preset][1::2]))

    def folder(self, preset: str) -> str:
        return f"docs/results/{self.name}_{'cpu' if preset == 'quick' else 'gpu'}_seeds"


def _celeba(attr: str) -> Experiment:
    return Experiment(f"celeba_{attr.lower()}", "celeba",
                      {"quick": ("--preset", "cpu", "--attribute", attr),
                       "gpu": ("--preset", "improved_gpu", "--attribute", attr)},
                      {"quick": (0, 1, 2), "gpu": (0, 1, 2)})


EXPERIMENTS = {e.name: e for e in (
    Experiment("robustness", "robustness", {"quick": ("--preset", "quick"),
                                            "gpu": ("--preset", "gpu")},
               {"quick": (0, 1, 2, 3, 4), "gpu": (0, 1, 2)}, own_seeds=True),
    # Counterfactual data augmentation of b (KING's scheme: its failure-inducing decks): its own
    # run, since it retrains b three ways and tours every model on 256 held-out layouts a seed.
    Experiment("robustness_augment", "robustness",
               {p: ("--preset", p, "--augment", "b", "--augment-tours", "256")
                for p in ("quick", "gpu")},
               {"quick": (0, 1, 2, 3, 4), "gpu": (0, 1, 2)}, own_seeds=True),
    # The same for a, competent among cones and barriers, on its own failures: KING's setting.
    Experiment("robustness_augment_a", "robustness",
               {p: ("--preset", p, "--augment", "a", "--augment-tours", "256")
                for p in ("quick", "gpu")},
               {"quick": (0, 1, 2, 3, 4), "gpu": (0, 1, 2)}, own_seeds=True),
    Experiment("arm", "arm", {"quick": ("--preset", "quick"), "gpu": ("--preset", "gpu")},
               {"quick": (0, 1, 2), "gpu": (0, 1, 2)}, own_seeds=True),
    Experiment("mnist", "mnist", {"quick": ("--preset", "improved"),
                                  "gpu": ("--preset", "improved_gpu")},
               {"quick": (0, 1, 2, 3, 4), "gpu": (0, 1, 2)}),
    _celeba("Eyeglasses"),
    _celeba("Smiling"),
)}

# The classification numbers a summary over seeds keeps: name -> (reader, bounds).
CLASS_KEYS: dict[str, tuple[Callable[[dict], float], tuple[float, float]]] = {
    "validity_both": (lambda r: r["validity_both"], (0, 1)),
    "validity": (lambda r: r["validity"], (0, 1)),
    "validity_oracle2": (lambda r: r["validity_oracle2"], (0, 1)),
    "identity_retrieval": (lambda r: r["identity_retrieval_pixel"], (0, 1)),
    "residual_universality": (lambda r: r["residual_universality"], (0, 1)),
    "collapsed": (lambda r: float(r["collapsed"]), (0, 1)),
    "proximity_l2": (lambda r: r["proximity_l2"], (0, np.inf)),
    "total_s": (lambda r: float(sum(r["timings_s"].values())), (0, np.inf)),
}


def class_finished(path, exp: Experiment, preset: str, seed: int) -> dict | None:
    """The classification ``results.json`` at ``path`` when a finished run of this
    experiment's preset and seed wrote it (its config equal but for α, which a run chooses
    among the preset's ``alpha_select``), else None."""
    r = finished_results(path, seed=seed)
    if r is None:
        return None
    a = exp.flags(preset)
    dataset = "mnist" if exp.script == "mnist" else "celeba"
    over = {"attribute": a["--attribute"]} if "--attribute" in a else {}
    want = as_written(dataclasses.asdict(classification.get_config(dataset, a["--preset"],
                                                                    **over)))
    got = dict(r.get("config") or {})
    alphas = want["alpha_select"] or (want["alpha"],)  # the α a run of the preset may use
    same = got.get("alpha") in alphas and {**got, "alpha": None} == {**want, "alpha": None}
    return r if same else None


def summarise_classification(runs: list[dict], command: list[str]) -> dict:
    """Each of ``CLASS_KEYS`` over seeds (``metrics.over_seeds``), the command of one seed
    and each run's provenance (``run_record``), in the layout of the arm's ``seeds.json``."""
    return {"seeds": [r["seed"] for r in runs], "n": [r["n"] for r in runs],
            "command": command,
            **{k: metrics.over_seeds([f(r) for r in runs], b) for k, (f, b) in CLASS_KEYS.items()},
            "runs": [run_record(r) for r in runs]}


def plan(preset: str, only=None) -> list[tuple[Experiment, list[str]]]:
    """The commands ``run`` gives, in order: (experiment, the argv of its script), each
    ``--out`` relative to the repository's root."""
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; choose one of {', '.join(PRESETS)}")
    names = list(EXPERIMENTS) if not only else list(dict.fromkeys(only))
    unknown = [n for n in names if n not in EXPERIMENTS]
    if unknown:
        raise ValueError(f"unknown experiment(s) {', '.join(unknown)}; choose among "
                         f"{', '.join(EXPERIMENTS)}")
    out = []
    for n in names:
        e = EXPERIMENTS[n]
        argv = [*e.args[preset], "--no-progress"]
        if e.own_seeds:
            out.append((e, [*argv, "--seeds", *map(str, e.seeds[preset]),
                            "--out", e.folder(preset)]))
        else:
            out += [(e, [*argv, "--seed", str(s), "--out", f"{e.folder(preset)}/seed_{s}"])
                    for s in e.seeds[preset]]
    return out


def run_script(script: str, argv: list[str], root: Path) -> int:
    """``python experiments/<script>.py *argv`` in its own process from ``root``: its exit
    status."""
    return subprocess.run([sys.executable, str(root / "experiments" / f"{script}.py"), *argv],
                          cwd=root).returncode


def _summary(e: Experiment, preset: str, root: Path) -> dict:
    """Write and return a classification experiment's ``seeds.json`` from its finished
    seeds; one line naming the first seed that is not finished."""
    folder = root / e.folder(preset)
    runs = []
    for s in e.seeds[preset]:
        r = class_finished(folder / f"seed_{s}" / "results.json", e, preset, s)
        if r is None:
            raise ValueError(f"{folder / f'seed_{s}' / 'results.json'} is no finished run of "
                             f"{e.name}'s {preset} preset: run `python experiments/reproduce.py "
                             f"--preset {preset} --only {e.name}`")
        runs.append(r)
    summary = summarise_classification(runs, [*e.args[preset], "--seed", "<s>"])
    plots.over_seeds(summary, ("validity_both", "identity_retrieval", "residual_universality"),
                     folder / "seeds.png", title=f"{e.name} ({preset}), seeds "
                     f"{', '.join(map(str, summary['seeds']))}")
    write_json(folder / "seeds.json", summary)
    return summary


def run(preset: str, *, only=None, root: Path = ROOT, log=print, runner=run_script) -> dict:
    """Run ``plan(preset, only)`` from ``root`` (finished seeds are read back), each
    experiment's ``seeds.json`` as soon as its seeds are done, then rewrite the tables. A
    failed command does not stop the others; the failures are raised together at the end
    (RuntimeError), after the tables are rewritten from what finished. Returns
    {experiment: its seeds.json}."""
    steps = plan(preset, only)
    summaries, failed = {}, {}
    for i, (e, argv) in enumerate(steps):
        cmd = f"python experiments/{e.script}.py {' '.join(argv)}"
        seed = None if e.own_seeds else int(argv[argv.index("--seed") + 1])
        if seed is not None and class_finished(root / argv[-1] / "results.json", e, preset,
                                               seed) is not None:
            log(f"[reproduce] {i + 1}/{len(steps)} {e.name} seed {seed}: finished, read back")
        else:
            log(f"[reproduce] {i + 1}/{len(steps)} {cmd}")
            if runner(e.script, argv, root) != 0:
                failed.setdefault(e.name, []).append(cmd)
        if (i + 1 == len(steps) or steps[i + 1][0].name != e.name) and e.name not in failed:
            summaries[e.name] = (json.loads((root / e.folder(preset) / "seeds.json").read_text())
                                 if e.own_seeds else _summary(e, preset, root))
    for path in (root / "README.md", root / "docs" / "RESULTS.md"):
        path.write_text(render(path.read_text(), root))
        log(f"[reproduce] rewrote the tables of {path}")
    if failed:
        cmds = [c for cs in failed.values() for c in cs]
        raise RuntimeError(f"{len(cmds)} command(s) failed: " + "; ".join(cmds))
    return summaries


# ----------------------------------------------------------------------------- the tables
BLOCKS = {
    "headline": ("<!-- headline: experiments/reproduce.py writes this table; do not edit -->",
                 "<!-- /headline -->"),
    "results": ("<!-- results: experiments/reproduce.py writes this table; do not edit -->",
                "<!-- /results -->"),
}


def _augment_config(e: Experiment, preset: str) -> robustness.Config:
    """The config ``robustness.py`` runs with this experiment's arguments at ``preset``: its
    own parser and flag-to-config mapping (``robustness.parser``, ``config_from_args``)."""
    return robustness.config_from_args(robustness.parser().parse_args(list(e.args[preset])))


def _stale(e: Experiment, preset: str, s: dict, root: Path = ROOT) -> str | None:
    """Why the summary ``s`` is not this experiment's current result at ``preset`` (other
    seeds, another config or command), else None."""
    if list(s.get("seeds", [])) != list(e.seeds[preset]):
        return f"its seeds are {s.get('seeds')}, the reproduction's {list(e.seeds[preset])}"
    if e.name == "arm":
        if not same_config(s.get("config"), regression.get_config(e.flags(preset)["--preset"])):
            return "its runs' config is not the preset's"
    elif e.name.startswith("robustness_augment"):
        if (s.get("augment") or {}).get("decks") != "failure":
            return "its augmentation is not the failure decks --augment runs"
        cfg, folder = _augment_config(e, preset), root / e.folder(preset)
        for k in s["seeds"]:
            if robustness.finished_run(folder / f"seed_{k}" / "results.json", cfg, seed=k,
                                       augment=e.flags(preset)["--augment"]) is None:
                return f"seed {k}'s run is not of the preset's config"
    elif not e.own_seeds and s.get("command") != [*e.args[preset], "--seed", "<s>"]:
        return "its command is not the reproduction's"
    return None


def headline_table(root: Path = ROOT) -> str:
    """The robustness headline (``robustness.headline_table``) from its two seeds.json."""
    e = EXPERIMENTS["robustness"]
    summaries = {}
    for preset, label in PRESETS.items():
        path = root / e.folder(preset) / "seeds.json"
        if not path.is_file():
            raise ValueError(f"{path} is missing: run `python experiments/reproduce.py "
                             f"--preset {preset} --only robustness` first")
        summaries[label] = (f"{e.folder(preset)}/seeds.json", json.loads(path.read_text()))
    return robustness.headline_table(summaries)


def seed_minutes(summary: dict) -> str:
    """A summary's mean wall time a seed in minutes, from its ``total_s`` (over seeds) or its
    runs' (each run's own, as far as they recorded it): "–" where none did. A seed read back
    from an earlier run counts that run's time."""
    total = summary.get("total_s")
    vals = (total.get("per_seed") if isinstance(total, dict) else
            [r.get("total_s") for r in summary.get("runs", [])])
    vals = [v for v in vals or [] if v is not None]
    return f"{np.mean(vals) / 60:.1f} min" if vals else "–"


def results_table(root: Path = ROOT) -> str:
    """Every other experiment over its seeds, one row a preset, from its seeds.json (a row
    says "owed" with the command where that file is absent)."""
    lines = ["| experiment | preset | seeds | result (mean [95 % t-interval] over seeds) "
             "| time a seed | machine, versions, commit |", "|---|---|---|---|---|---|"]
    for name, e in EXPERIMENTS.items():
        if name == "robustness":
            continue
        for preset, label in PRESETS.items():
            path = root / e.folder(preset) / "seeds.json"
            if not path.is_file():
                lines.append(f"| {name} | {label} | – | owed: `python experiments/reproduce.py "
                             f"--preset {preset} --only {name}` | – | – |")
                continue
            s = json.loads(path.read_text())
            stale = _stale(e, preset, s, root)
            if stale:
                lines.append(f"| {name} | {label} | {', '.join(map(str, s['seeds']))} | owed: "
                             f"{stale}; `python experiments/reproduce.py --preset {preset} "
                             f"--only {name}` | – | – |")
                continue
            if name.startswith("robustness_augment"):
                res = _augment_row(s["augment"], e.flags(preset)["--augment"])
            elif name == "arm":
                res = (f"MJX-verified success {mean_ci(s['mjx_success_rate'])}; classical on the "
                       f"image {mean_ci(s['classical_success_rate'])}; unmodified "
                       f"{mean_ci(s['identity_mjx_success_rate'])}; cubes added "
                       f"{mean_ci(s['objects_added'], '.2f')}")
            else:
                n_coll = sum(bool(v) for v in s["collapsed"]["per_seed"])
                res = (f"valid by both oracles {mean_ci(s['validity_both'])}; identity retrieval "
                       f"{mean_ci(s['identity_retrieval'])}; universality "
                       f"{mean_ci(s['residual_universality'])}; flagged collapsed on {n_coll} of "
                       f"{len(s['seeds'])}")
            line = runs_line(s).split("; ", 1)[1]
            lines.append(f"| {name} | {label} | {', '.join(map(str, s['seeds']))} | {res} | "
                         f"{seed_minutes(s)} | {line} (`{e.folder(preset)}/seeds.json`) |")
    return "\n".join(lines) + "\n"


def _augment_row(aug: dict, c: str) -> str:
    """An augmentation summary's row: controller ``c``'s tours with each deck set, and the
    paired progress differences with their verdicts."""
    tours, pp = aug["models"], aug["paired_progress"]
    res = (f"tours completed, {c} + counterfactual / random / source decks: "
           + " / ".join(mean_ci(tours[f"{c}+{k}"]["completion_rate"], ".2f")
                        for k in ("cf", "random", "source"))
           + f" ({c} alone {mean_ci(tours[c]['completion_rate'], '.2f')}); progress cf − random "
           f"{mean_ci(pp[f'{c}+cf - {c}+random'], '+.3f')}: {pp[f'{c}+cf - {c}+random']['verdict']}"
           f"; cf − source {mean_ci(pp[f'{c}+cf - {c}+source'], '+.3f')}: "
           f"{pp[f'{c}+cf - {c}+source']['verdict']}")
    if pf := aug.get("paired_progress_failure_decks"):
        res += (f"; on {c}'s failure decks of a fresh draw, progress cf − random "
                f"{mean_ci(pf[f'{c}+cf - {c}+random'], '+.3f')}: "
                f"{pf[f'{c}+cf - {c}+random']['verdict']}")
    return res


def render(text: str, root: Path = ROOT) -> str:
    """``text`` with the body of each marker pair of ``BLOCKS`` it holds rewritten from the
    JSON under ``root`` (a text without a block's markers keeps that block out)."""
    makers = {"headline": headline_table, "results": results_table}
    for name, (start, end) in BLOCKS.items():
        if text.count(start) + text.count(end) == 0:
            continue
        if text.count(start) != 1 or text.count(end) != 1:
            raise ValueError(f"the {name} table needs one {start!r} and one {end!r} line")
        head, rest = text.split(start)
        _, tail = rest.split(end)
        text = f"{head}{start}\n{makers[name](root)}{end}{tail}"
    return text
