"""Figures saved as PNG next to the JSON results.

Drawn on ``matplotlib.figure.Figure`` objects, never through ``pyplot``: importing this module
does not choose or change matplotlib's backend, and no figure is left open. Only pipelines and
notebooks import it; no library module draws.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np
from matplotlib.figure import Figure

from cgen_jax.io import write_figure


def _figure(n_rows: int, n_cols: int, figsize, **kw):
    fig = Figure(figsize=figsize)
    return fig, fig.subplots(n_rows, n_cols, squeeze=False, **kw)


def _show(ax, img: np.ndarray) -> None:
    img = np.asarray(img)
    img = np.clip(img.astype(np.float32) / (255.0 if img.dtype == np.uint8 else 1.0), 0.0, 1.0)
    if img.shape[-1] == 1:
        ax.imshow(img[..., 0], cmap="gray", vmin=0.0, vmax=1.0)
    else:
        ax.imshow(img)
    ax.set_xticks([])
    ax.set_yticks([])


def counterfactual_grid(originals: np.ndarray, counterfactuals: np.ndarray, path,
                        *, title: str = "", row_labels: Sequence[str] = ("original",
                                                                         "counterfactual"),
                        captions: Sequence[str] | None = None) -> Path:
    """Top row originals, bottom row their counterfactuals (as in the paper's figures).

    Args:
      originals, counterfactuals: [N, H, W, C] in [0, 1].
      captions: optional text under each counterfactual (e.g. the oracle's label).
    """
    n = len(originals)
    fig, axes = _figure(2, n, (1.2 * n, 2.7))
    for j in range(n):
        _show(axes[0, j], originals[j])
        _show(axes[1, j], counterfactuals[j])
        if captions is not None:
            axes[1, j].set_xlabel(captions[j], fontsize=8)
    for i, lab in enumerate(row_labels):
        axes[i, 0].set_ylabel(lab, fontsize=9)
    if title:
        fig.suptitle(title, fontsize=10)
    return write_figure(fig, path)


def stroke_overlay(originals: np.ndarray, counterfactuals: np.ndarray, path, *,
                   title: str = "", threshold: float = 0.5) -> Path:
    """Grey images [N, H, W, 1]: originals, counterfactuals, and a map of the strokes (pixels
    above ``threshold``): white kept, red the original's erased, green added."""
    n = len(originals)
    fig, axes = _figure(3, n, (1.2 * n, 3.9))
    for j in range(n):
        s, s_cf = originals[j, ..., 0] > threshold, counterfactuals[j, ..., 0] > threshold
        rgb = np.zeros(s.shape + (3,), np.float32)
        rgb[s & s_cf], rgb[s & ~s_cf], rgb[~s & s_cf] = (1, 1, 1), (1, 0, 0), (0, 1, 0)
        for i, img in enumerate((originals[j], counterfactuals[j], rgb)):
            _show(axes[i, j], img)
    for i, lab in enumerate(("original", "counterfactual", "kept / erased / added")):
        axes[i, 0].set_ylabel(lab, fontsize=8)
    if title:
        fig.suptitle(title, fontsize=10)
    return write_figure(fig, path)


def alpha_tradeoff(sweep: list[dict], path, *, title: str = "") -> Path:
    """Validity (oracle; and by both oracles where the points have ``validity_both``) against
    proximity (mean L2) for each α of a sweep, annotated with α (and t, where given)."""
    fig, axes = _figure(1, 1, (4.6, 3.6))
    ax = axes[0, 0]
    l2 = [r["proximity_l2"] for r in sweep]
    ax.plot(l2, [r["validity"] for r in sweep], "o-", color="tab:blue", label="oracle")
    if sweep and all("validity_both" in r for r in sweep):
        ax.plot(l2, [r["validity_both"] for r in sweep], "s--", color="tab:orange",
                label="both oracles")
        ax.legend(fontsize=8, loc="lower right")
    for r in sweep:  # with t where the points carry one (a chosen latent-shift factor)
        at = f"α={r['alpha']:g}" + (f", t={r['edit_scale']:g}" if "edit_scale" in r else "")
        ax.annotate(at, (r["proximity_l2"], r["validity"]),
                    textcoords="offset points", xytext=(5, -10), fontsize=8)
    ax.set_xlabel("proximity: mean L2 distance to the original")
    ax.set_ylabel("validity (independent oracle)")
    ax.set_ylim(-0.03, 1.03)
    ax.grid(alpha=0.3)
    if title:
        ax.set_title(title, fontsize=10)
    return write_figure(fig, path)


def _overview(ax, row: dict) -> None:
    """A deck overview (``row["overview"]`` over ``row["extent"]``) with ``row["trajectory"]``
    drawn in cyan from a white start dot."""
    ax.imshow(np.clip(row["overview"], 0, 1), extent=row["extent"])
    ax.plot(row["trajectory"][:, 0], row["trajectory"][:, 1], "-", color="cyan", lw=1.0)
    ax.plot(*row["trajectory"][0], "o", color="white", ms=4)
    ax.set_xticks([])
    ax.set_yticks([])


def husky_gallery(rows: list[dict], path, *, title: str = "") -> Path:
    """One row per regime: the whole deck with the demonstrated path, then egocentric frames
    with the demonstrated next positions (+1..+5 s) as yellow dots.

    Each row: ``name``; ``overview`` [h, w, 3]; ``extent`` (x0, x1, y0, y1) metres of the
    overview; ``trajectory`` [T, 2]; ``frames`` [F, H, W, 3]; ``dots`` [F, 5, 2] in pixels
    (row, col) of the frames.
    """
    n_f = max(len(r["frames"]) for r in rows)
    fig, axes = _figure(len(rows), n_f + 1, (2.0 * n_f + 3.2, 2.3 * len(rows)),
                        gridspec_kw={"width_ratios": [1.6] + [1] * n_f})
    for i, r in enumerate(rows):
        _overview(axes[i, 0], r)
        axes[i, 0].set_ylabel(r["name"], fontsize=9)
        for j in range(n_f):
            ax = axes[i, j + 1]
            if j < len(r["frames"]):
                _show(ax, r["frames"][j])
                ax.plot(r["dots"][j][:, 1], r["dots"][j][:, 0], ".", color="yellow", ms=5)
            else:
                ax.axis("off")
    if title:
        fig.suptitle(title, fontsize=10)
    return write_figure(fig, path)


def arm_gallery(images: np.ndarray, chains: list[np.ndarray], traces: list[np.ndarray] | None,
                captions: list[str], path, *, n_cols: int = 6, title: str = "") -> Path:
    """Arm scenes with the hop chain (white, pixel (row, col) points) and the simulated
    end-effector trace (cyan) drawn over each image."""
    n = len(images)
    n_rows = -(-n // n_cols)
    fig, axes = _figure(n_rows, n_cols, (1.9 * n_cols, 2.1 * n_rows))
    for k, ax in enumerate(axes.flat):
        if k >= n:
            ax.axis("off")
            continue
        _show(ax, images[k])
        ax.plot(chains[k][:, 1], chains[k][:, 0], "-", color="white", lw=1.2)
        if traces is not None:
            ax.plot(traces[k][:, 1], traces[k][:, 0], ":", color="cyan", lw=1.2)
        ax.set_xlabel(captions[k], fontsize=8)
    if title:
        fig.suptitle(title, fontsize=10)
    return write_figure(fig, path)


def scatter_predictions(truth: np.ndarray, pred: np.ndarray, path, *, xlabel: str, ylabel: str,
                        title: str = "", threshold: float | None = None) -> Path:
    """Predicted against reference values with the identity line (and, when given, a decision
    threshold on the prediction as a horizontal line)."""
    fig, axes = _figure(1, 1, (4.2, 4.0))
    ax = axes[0, 0]
    ax.plot(truth, pred, ".", ms=3, alpha=0.6)
    lo, hi = float(min(truth.min(), pred.min())), float(max(truth.max(), pred.max()))
    ax.plot([lo, hi], [lo, hi], "k--", lw=0.8)
    if threshold is not None:
        ax.axhline(threshold, color="tab:red", ls=":", lw=1.2, label=f"threshold {threshold:g}")
        ax.legend(loc="upper left", fontsize=8)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    if title:
        ax.set_title(title, fontsize=10)
    return write_figure(fig, path)


_SERIES_COLOURS = ("yellow", "red", "cyan", "magenta", "white")


def waypoint_grid(images: np.ndarray, series: dict, path, *, title: str = "") -> Path:
    """Images with point series drawn over them (``series[name]``: [N, 5, 2] pixel (row, col)).
    The first series is drawn as large yellow dots (the demonstration, as in the paper)."""
    n = len(images)
    fig, axes = _figure(1, n, (2.1 * n, 2.5))
    for j, ax in enumerate(axes[0]):
        _show(ax, images[j])
        for k, (name, pts) in enumerate(series.items()):
            ax.plot(pts[j][:, 1], pts[j][:, 0], "o" if k == 0 else "x-",
                    color=_SERIES_COLOURS[k % len(_SERIES_COLOURS)], ms=4 if k == 0 else 3,
                    lw=0.8, label=name if j == 0 else None)
    fig.legend(loc="lower center", ncol=len(series), fontsize=8, frameon=False)
    if title:
        fig.suptitle(title, fontsize=10)
    return write_figure(fig, path)


def tours(rows: list[dict], path, *, title: str = "") -> Path:
    """Deck overviews with a driven trajectory each (``name, overview, extent, trajectory``)."""
    fig, axes = _figure(1, len(rows), (4.0 * len(rows), 3.4))
    for ax, r in zip(axes[0], rows):
        _overview(ax, r)
        ax.set_title(r["name"], fontsize=9)
    if title:
        fig.suptitle(title, fontsize=10)
    return write_figure(fig, path)


def counterfactual_triptych(originals: np.ndarray, counterfactuals: np.ndarray, path, *,
                            captions: Sequence[str] | None = None, title: str = "") -> Path:
    """The paper's three panels for each scene, one scene per column: the original (top), the
    counterfactual (middle) and their difference (bottom: ``|x' - x|`` summed over channels,
    brighter = more changed, on one scale for all scenes).

    Args:
      originals, counterfactuals: [N, H, W, C] in [0, 1] (or uint8).
      captions: optional text under each scene's difference panel.
    """
    def as_float(a):
        a = np.asarray(a)
        return a.astype(np.float32) / (255.0 if a.dtype == np.uint8 else 1.0)

    x, x_cf = as_float(originals), as_float(counterfactuals)
    diff = np.abs(x_cf - x).sum(-1)
    top = max(float(diff.max()), 1e-6)
    n = len(x)
    fig, axes = _figure(3, n, (1.8 * n, 5.8))
    for j in range(n):
        _show(axes[0, j], x[j])
        _show(axes[1, j], x_cf[j])
        axes[2, j].imshow(diff[j], cmap="magma", vmin=0.0, vmax=top)
        axes[2, j].set_xticks([])
        axes[2, j].set_yticks([])
        if captions is not None:
            axes[2, j].set_xlabel(captions[j], fontsize=7)
    for i, lab in enumerate(("original", "counterfactual", "|difference|")):
        axes[i, 0].set_ylabel(lab, fontsize=9)
    if title:
        fig.suptitle(title, fontsize=10)
    return write_figure(fig, path)


def husky_counterfactuals(originals: np.ndarray, counterfactuals: np.ndarray, pred0, pred,
                          goal, path, *, captions: Sequence[str] | None = None,
                          title: str = "") -> Path:
    """The paper's Husky figure: top row the original frames with the controller's predicted
    next positions (yellow) and the goal (red), bottom row the counterfactuals with the
    controller's predictions on them (yellow) and the same goal (red).

    Args:
      originals, counterfactuals: [N, H, W, 3].
      pred0, pred, goal: [N, 5, 2] pixel (row, col) points on the originals, the
        counterfactuals and the goal.
    """
    n = len(originals)
    fig, axes = _figure(2, n, (1.9 * n, 4.3))
    for j in range(n):
        for i, (img, p) in enumerate(((originals[j], pred0[j]), (counterfactuals[j], pred[j]))):
            ax = axes[i, j]
            _show(ax, img)
            ax.plot(goal[j][:, 1], goal[j][:, 0], "o", color="red", ms=3.5)
            ax.plot(p[:, 1], p[:, 0], "o", color="yellow", ms=3, mec="black", mew=0.3)
            size = np.asarray(img).shape[0]
            ax.set_xlim(-0.5, size - 0.5)
            ax.set_ylim(size - 0.5, -0.5)
        if captions is not None:
            axes[1, j].set_xlabel(captions[j], fontsize=7)
    axes[0, 0].set_ylabel("original", fontsize=9)
    axes[1, 0].set_ylabel("counterfactual", fontsize=9)
    if title:
        fig.suptitle(title, fontsize=9)
    return write_figure(fig, path)


def noise_baseline(eta_star: dict, delta: dict, etas, epsilon: float, path, *,
                   title: str = "") -> Path:
    """The noise baseline per controller: left, the distribution of the critical gain η*
    (over scenarios × draws; never exceeded on the grid counted apart); right, the mean
    prediction change Δ(η) with ε marked."""
    fig, axes = _figure(1, 2, (10, 3.6))
    ax0, ax1 = axes[0]
    names = list(eta_star)
    finite = [np.asarray(eta_star[n])[np.isfinite(eta_star[n])].ravel() for n in names]
    ax0.boxplot([f if f.size else [np.nan] for f in finite], showmeans=True)
    ax0.set_xticks(range(1, len(names) + 1),
                   [f"{n}\n({np.mean(~np.isfinite(eta_star[n])) * 100:.0f} % never)"
                    for n in names])
    ax0.set_ylabel("critical gain η*")
    for k, n in enumerate(names):
        d = np.asarray(delta[n]).reshape(-1, len(etas))
        ax1.plot(etas[1:], d.mean(0)[1:], color=_SERIES_COLOURS[(k + 1) % len(_SERIES_COLOURS)],
                 label=f"controller {n}")
    ax1.axhline(epsilon, color="black", lw=0.8, ls="--", label=f"ε = {epsilon:g}")
    ax1.set_xlabel("noise gain η")
    ax1.set_ylabel("mean ‖P(x) − P(x + ημ)‖²")
    ax1.set_yscale("log")
    ax1.legend(fontsize=8)
    fig.suptitle(title or "noise baseline", fontsize=10)
    return write_figure(fig, path)


def heatmap(values: np.ndarray, row_labels, col_labels, path, *, title: str = "") -> Path:
    """``values [rows, cols]`` as a red heatmap (stronger red = higher), each cell annotated."""
    values = np.asarray(values, np.float64)
    fig, axes = _figure(1, 1, (1.2 * values.shape[1] + 2.5, 0.45 * values.shape[0] + 1.5))
    ax = axes[0, 0]
    im = ax.imshow(values, cmap="Reds", aspect="auto")
    for i in range(values.shape[0]):
        for j in range(values.shape[1]):
            ax.text(j, i, f"{values[i, j]:.3f}", ha="center", va="center", fontsize=7)
    ax.set_xticks(range(values.shape[1]), [f"controller {c}" for c in col_labels])
    ax.set_yticks(range(values.shape[0]), row_labels, fontsize=8)
    fig.colorbar(im, ax=ax)
    if title:
        ax.set_title(title, fontsize=9)
    return write_figure(fig, path)


def counterfactual_rows(originals: np.ndarray, rows: dict, path, *, title: str = "",
                        col_titles: Sequence[str] | None = None) -> Path:
    """Originals (top row) and, one row per entry of ``rows``, their counterfactuals."""
    n = len(originals)
    fig, axes = _figure(1 + len(rows), n, (1.5 * n, 1.6 * (1 + len(rows)) + 0.6))
    for j in range(n):
        _show(axes[0, j], originals[j])
        if col_titles is not None:
            axes[0, j].set_title(col_titles[j], fontsize=7)
        for i, imgs in enumerate(rows.values(), start=1):
            _show(axes[i, j], imgs[j])
    axes[0, 0].set_ylabel("original", fontsize=8)
    for i, name in enumerate(rows, start=1):
        axes[i, 0].set_ylabel(name, fontsize=8)
    if title:
        fig.suptitle(title, fontsize=9)
    return write_figure(fig, path)


def augmentation(models: dict, path, *, title: str = "") -> Path:
    """Tour completion (with its 95 % interval), mean tour progress and mean counterfactual
    loss per model: ``models`` name -> {"completion_rate", "completion_ci", "mean_progress",
    "cf_loss" (or None)}."""
    names = list(models)
    with_cf = [n for n in names if models[n].get("cf_loss") is not None]
    panels = 3 if with_cf else 2  # the scene-space augmentation has no loss to show
    fig, axes = _figure(1, panels, (1.0 + panels * (0.35 + 0.55 * len(names)), 3.2))
    ax = axes[0, 0]
    rate = np.array([models[n]["completion_rate"] for n in names])
    ci = np.array([models[n]["completion_ci"] for n in names])
    ax.bar(range(len(names)), rate, color="tab:blue", alpha=0.8)
    ax.errorbar(range(len(names)), rate, yerr=[rate - ci[:, 0], ci[:, 1] - rate], fmt="none",
                ecolor="k", capsize=3)
    ax.set_xticks(range(len(names)), names, fontsize=8, rotation=25)
    ax.set_ylim(0, 1)
    ax.set_ylabel("tours completed", fontsize=8)
    ax = axes[0, 1]
    ax.bar(range(len(names)), [models[n]["mean_progress"] for n in names], color="tab:green",
           alpha=0.8)
    ax.set_xticks(range(len(names)), names, fontsize=8, rotation=25)
    ax.set_ylim(0, 1)
    ax.set_ylabel("mean tour progress", fontsize=8)
    if title:
        fig.suptitle(title, fontsize=9)
    if not with_cf:
        return write_figure(fig, path)
    ax = axes[0, 2]
    ax.bar(range(len(with_cf)), [models[n]["cf_loss"] for n in with_cf], color="tab:red",
           alpha=0.8)
    ax.set_xticks(range(len(with_cf)), with_cf, fontsize=8)
    ax.set_ylabel("mean counterfactual loss L_cgen", fontsize=8)
    return write_figure(fig, path)


def rank_agreement(ra: dict, path, *, title: str = "") -> Path:
    """Each robustness measure against the ground truth's tour completion, one panel a measure,
    each controller a labelled point; the panel's title gives Kendall's τ and the MJX rollouts
    the measure cost (``pipelines.robustness.rank_agreement``'s result)."""
    names, truth = ra["controllers"], np.asarray(ra["ground_truth"]["completion_rate"])
    measures = list(ra["measures"])
    cols = min(4, len(measures))
    rows = -(-len(measures) // cols)
    fig, axes = _figure(rows, cols, (3.0 * cols, 3.2 * rows), gridspec_kw={"hspace": 0.6})
    for ax, m in zip(axes.ravel(), measures):
        r = ra["measures"][m]
        ok = [v is not None for v in r["values"]]
        x = np.asarray([v for v, o in zip(r["values"], ok) if o], np.float64)
        y = truth[np.asarray(ok, bool)]
        ax.scatter(x, y, s=18, color="tab:blue")
        for xi, yi, n in zip(x, y, [n for n, o in zip(names, ok) if o]):
            ax.annotate(n, (xi, yi), fontsize=6, xytext=(2, 2), textcoords="offset points")
        tau = "n/a" if r["kendall_tau"] is None else f"{r['kendall_tau']:+.2f}"
        ax.set_title(f"{m}\nτ {tau}, {r['mjx_rollouts']:,} MJX rollouts", fontsize=7)
        ax.set_xlabel(("larger" if r["larger_is_more_robust"] else "smaller")
                      + " = more robust", fontsize=6)
        ax.set_ylabel("tours completed (truth)", fontsize=6)
        ax.tick_params(labelsize=6)
        ax.locator_params(axis="x", nbins=4)
    for ax in axes.ravel()[len(measures):]:
        ax.axis("off")
    fig.suptitle(title or f"each measure against the ground truth "
                          f"({ra['ground_truth_cost']['mjx_rollouts']:,} tours a controller)",
                 fontsize=8)
    return write_figure(fig, path)


def seed_summary(summary: dict, path, *, title: str = "",
                 keys=("noise_eta_star_mean", "cf_loss", "cf_loss_g", "cf_loss_p")) -> Path:
    """Per controller, mean ± std over seeds of each number in ``keys``
    (``pipelines.robustness.summarise_seeds``)."""
    names = list(summary["controllers"])
    fig, axes = _figure(1, len(keys), (2.6 * len(keys), 2.8))
    for ax, k in zip(axes[0], keys):
        m = [summary["controllers"][n][k]["mean"] or 0.0 for n in names]
        e = [summary["controllers"][n][k]["std"] or 0.0 for n in names]
        ax.bar(range(len(names)), m, yerr=e, capsize=3, color="tab:red", alpha=0.75)
        ax.set_xticks(range(len(names)), names)
        ax.set_title(k, fontsize=8)
    if title:
        fig.suptitle(title, fontsize=9, y=1.04)  # above the panels' own titles
    return write_figure(fig, path)


def over_seeds(summary: dict, keys, path, *, title: str = "", ylim=None) -> Path:
    """One panel per number in ``keys`` of a summary over seeds (``metrics.over_seeds``
    entries): each seed's value as a dot, the mean as a bar and its 95 % interval; ``ylim``
    (lo, hi) puts every panel on one scale."""
    fig, axes = _figure(1, len(keys), (2.4 * len(keys), 2.6))
    for ax, k in zip(axes[0], keys):
        d = summary[k]
        vals = [v for v in d["per_seed"] if v is not None]
        ax.bar([0], [d["mean"] or 0.0], color="tab:blue", alpha=0.5, width=0.6)
        if d["ci"] is not None:
            ax.errorbar([0], [d["mean"]], yerr=[[d["mean"] - d["ci"][0]], [d["ci"][1] - d["mean"]]],
                        color="k", capsize=4)
        ax.plot(np.linspace(-0.15, 0.15, len(vals)) if len(vals) > 1 else [0], vals, "o",
                color="tab:red", ms=4)
        ax.set_xticks([])
        ax.set_xlim(-0.8, 0.8)
        if ylim is not None:
            ax.set_ylim(*ylim)
        ax.set_title(k, fontsize=8)
    if title:
        fig.suptitle(title, fontsize=9, y=1.04)
    return write_figure(fig, path)


_EDIT_MARKS = {"added": ("+", "lime"), "removed": ("x", "red"), "moved": ("o", "orange")}


def _deck(ax, img, extent, trail, colour: str, edits=(), goal=None) -> None:
    """A whole-deck render over ``extent`` (x0, x1, y0, y1) with a driven path, the goal's
    world points (red) and the edits' marks (``_EDIT_MARKS``)."""
    x0, x1, y0, y1 = extent
    ax.imshow(np.clip(np.asarray(img), 0, 1), extent=(x0, x1, y0, y1), origin="upper")
    ax.plot(*np.asarray(trail).T, "-", color=colour, lw=1.2)
    if goal is not None:
        ax.plot(*np.asarray(goal).T, "o", color="red", ms=2)
    for x, y, kind in edits:
        m, c = _EDIT_MARKS[kind]
        ax.plot([x], [y], m, color=c, ms=7, mew=1.8, mfc="none")
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_xticks([])
    ax.set_yticks([])


def husky_scene_counterfactuals(originals, counterfactuals, pred0, pred, goal, overview0,
                                overview1, extent, path0, path1, goal_world0, goal_world1,
                                edits, path, *, captions: Sequence[str] | None = None,
                                title: str = "") -> Path:
    """Scene counterfactuals, one pair per column: the egocentric original and counterfactual
    frames (P's predicted positions yellow, the goal red), then the whole deck before and
    after with the MJX-driven path (white before, cyan after), the goal ray (red) and the
    edits (green +: added, red x: removed, orange o: moved).

    Args:
      originals, counterfactuals: [N, H, W, 3]; pred0, pred, goal: [N, 5, 2] pixel
        (row, col) points on them.
      overview0, overview1: [N, h, w, 3] whole-deck renders; extent: their (x0, x1, y0, y1).
      path0, path1: per pair [T, 2] world positions driven; goal_world0 / 1: [5, 2] world
        goal points from the original / counterfactual pose; edits: per pair a list of
        (x, y, "added" | "removed" | "moved").
    """
    n = len(originals)
    fig, axes = _figure(4, n, (2.3 * n, 8.6))
    for j in range(n):
        for i, (img, p) in enumerate(((originals[j], pred0[j]), (counterfactuals[j], pred[j]))):
            ax = axes[i, j]
            _show(ax, img)
            size = np.asarray(img).shape[0]
            ax.plot(goal[j][:, 1], goal[j][:, 0], "o", color="red", ms=3)
            ax.plot(p[:, 1], p[:, 0], "o", color="yellow", ms=3, mec="black", mew=0.3)
            ax.set_xlim(-0.5, size - 0.5)
            ax.set_ylim(size - 0.5, -0.5)
        _deck(axes[2, j], overview0[j], extent, path0[j], "white", goal=goal_world0[j])
        _deck(axes[3, j], overview1[j], extent, path1[j], "cyan", edits[j], goal_world1[j])
        if captions is not None:
            axes[3, j].set_xlabel(captions[j], fontsize=6)
    for i, label in enumerate(("original view", "counterfactual view", "original deck",
                               "counterfactual deck")):
        axes[i, 0].set_ylabel(label, fontsize=8)
    if title:
        fig.suptitle(title, fontsize=9)
    return write_figure(fig, path)


def husky_decks(overview0, overview1, extent, path0, path1, edits, path, *,
                captions: Sequence[str] | None = None,
                labels: tuple[str, str] = ("original deck", "edited deck"),
                title: str = "") -> Path:
    """Whole decks before (top) and after (bottom) an edit, one deck per column, with the
    MJX-driven paths (white before, cyan after) and the edits (green +: added, red x: removed,
    orange o: moved). ``overview0 / 1`` [N, h, w, 3] renders of ``extent`` (x0, x1, y0, y1);
    ``path0 / 1`` per deck [T, 2] world positions; ``edits`` per deck (x, y, kind) marks."""
    n = len(overview0)
    fig, axes = _figure(2, n, (2.3 * n, 4.6))
    for j in range(n):
        _deck(axes[0, j], overview0[j], extent, path0[j], "white")
        _deck(axes[1, j], overview1[j], extent, path1[j], "cyan", edits[j])
        if captions is not None:
            axes[1, j].set_xlabel(captions[j], fontsize=7)
    for i, label in enumerate(labels):
        axes[i, 0].set_ylabel(label, fontsize=8)
    if title:
        fig.suptitle(title, fontsize=9)
    return write_figure(fig, path)


def soft_hard_gap(points: dict, path, *, title: str = "") -> Path:
    """P's goal error (m) on the relaxed deck at the search's end (x) against the projected
    deck (y), one panel per label; the diagonal is no gap."""
    n = len(points)
    fig, axes = _figure(1, n, (3.0 * n, 3.2))
    for ax, (label, (soft, hard)) in zip(axes[0], points.items()):
        soft, hard = np.asarray(soft), np.asarray(hard)
        top = float(np.nanmax([soft.max(), hard.max(), 0.1])) * 1.05
        ax.plot([0, top], [0, top], "-", color="grey", lw=0.8)
        ax.plot(soft, hard, ".", ms=3, alpha=0.6)
        ax.set_xlim(0, top)
        ax.set_ylim(0, top)
        ax.set_title(f"{label}: mean gap {np.mean(hard - soft):+.3f} m", fontsize=8)
        ax.set_xlabel("relaxed deck: P's goal error (m)", fontsize=7)
        ax.set_ylabel("projected deck (m)", fontsize=7)
        ax.tick_params(labelsize=6)
    if title:
        fig.suptitle(title, fontsize=9)
    return write_figure(fig, path)
