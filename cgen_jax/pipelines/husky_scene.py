"""Scene-space Husky counterfactuals, end to end for one controller: search the deck itself,
project it, check it exactly, drive it in MJX, and beside it the random baseline at equal
budget.

``counterfactual_decks`` runs ``search.batch_search`` over ``scenes.husky.space.SceneSpace``
(restarts batched with the instances), projects every result to a hard deck and pose
(``scenes.husky.space.project_batch``), tests it (``scenes.husky.space.check_deck``: an
unrealisable deck is counted with its reason, never dropped), and drives the controller in MJX
on the original and on the counterfactual deck from its (possibly offset) pose
(``scenes.husky.verify.verify_decks``).
The random baseline (``search.random_search``: random local edits of the same deck, scored by
the same objective) gets budgets of multiples of the gradient search's controller
evaluations and is driven the same way; the screened baseline is the same search with each
draw scored by the kinematic closed loop (``scenes.husky.space.closed_loop_score``), and ``pool``
joins its driven decks to the gradient search's. ``summarise`` turns one such result into the
numbers of ``results.json``; ``figure`` draws it.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from cgen_jax import plots, search
from cgen_jax.io import columns
from cgen_jax.pipelines import common
from cgen_jax.scenes.husky import verify as vh
from cgen_jax.scenes.husky import sim as hk
from cgen_jax.scenes.husky import space as hs

MODES = ("pose", "environment")  # the robot's pose offset on / obstacle edits only


@dataclasses.dataclass(frozen=True)
class SceneSearchConfig:
    """How the scene counterfactuals are searched and compared.

    Attributes:
      space: what may change and its prices (``scenes.husky.space.SceneSpaceConfig``); the
        "environment" mode is the same with the robot's pose fixed.
      search: the gradient search (steps, Adam's step, L_p's unit; α, β, γ the paper's).
      restarts: searches per pair, batched with the pairs (the first from the original deck,
        the others from random local edits of it).
      random_budgets: the random baseline's budgets, as multiples of the controller
        evaluations one gradient search of a pair spends (all restarts); 0: no baseline.
      screened_budgets: the same for the *screened* random baseline (simulation-based
        falsification with a cheap simulator): each random edit scored by the controller's
        kinematic closed loop on it (``scenes.husky.controller.kinematic_rollout``, one
        controller pass a control step of the 5 s drive) instead of one view, the best
        ``restarts`` driven in MJX. () : not run.
      modes: which of "pose" and "environment" to run.
      chunk_size: searches at a time (None: one vmap over all of them).
    """

    space: hs.SceneSpaceConfig = hs.SceneSpaceConfig()
    search: search.SearchConfig = search.SearchConfig(steps=50, lr=0.1, p_unit=0.5)
    restarts: int = 8
    random_budgets: tuple[float, ...] = (1.0,)
    screened_budgets: tuple[float, ...] = ()
    modes: tuple[str, ...] = MODES
    chunk_size: int | None = None

    def __post_init__(self):
        if self.restarts < 1:
            raise ValueError(f"restarts must be >= 1, got {self.restarts}")
        if any(b < 0 for b in self.random_budgets + self.screened_budgets):
            raise ValueError(f"random_budgets and screened_budgets must be >= 0, got "
                             f"{self.random_budgets}, {self.screened_budgets}")
        bad = sorted(set(self.modes) - set(MODES))
        if bad or not self.modes:
            raise ValueError(f"unknown mode(s) {bad or '(none)'}; choose from "
                             f"{', '.join(MODES)}")

    def space_for(self, mode: str) -> hs.SceneSpaceConfig:
        return self.space if mode == "pose" else self.space.environment_only

    @property
    def views(self) -> int:
        """Frames the controller sees per evaluation of a deck: the first view and the goal's
        further ones."""
        return 1 + len(self.space.lookahead_s)

    @property
    def evaluations_per_step(self) -> int:
        """Controller passes of one step of one search, per view: the relaxed deck forward
        and backward (a backward counted as one pass) and the projected deck forward."""
        return 3 * self.views

    @property
    def evaluations_per_pair(self) -> int:
        """Every search of a pair: its steps and the three projected evaluations at its end
        (the last z, the best z, z0)."""
        return self.restarts * (self.search.steps * self.evaluations_per_step + 3 * self.views)


@functools.lru_cache(maxsize=16)
def scene_space(scene: hk.HuskyScene, cfg: hs.SceneSpaceConfig) -> hs.SceneSpace:
    """One ``SceneSpace`` per (scene, config): the jitted searches are compiled once for it."""
    return hs.SceneSpace(scene, cfg)


def _np(tree):
    return jax.tree.map(np.asarray, jax.device_get(tree))


def _edits(before: hk.Layout, after: hk.Layout, pose0, pose1) -> dict:
    """Per-pair edit counts between two hard deck batches and poses."""
    b, a = _np(before), _np(after)
    both_c, both_b = b.cone_mask & a.cone_mask, b.barrier_mask & a.barrier_mask
    move_c = np.where(both_c, np.linalg.norm(a.cone_xy - b.cone_xy, axis=-1), 0.0)
    move_b = np.where(both_b, np.linalg.norm(a.barrier_xy - b.barrier_xy, axis=-1), 0.0)
    turn = np.degrees(np.asarray(pose1)[:, 2] - np.asarray(pose0)[:, 2])
    return {"cones_added": (~b.cone_mask & a.cone_mask).sum(-1),
            "cones_removed": (b.cone_mask & ~a.cone_mask).sum(-1),
            "barriers_added": (~b.barrier_mask & a.barrier_mask).sum(-1),
            "barriers_removed": (b.barrier_mask & ~a.barrier_mask).sum(-1),
            "moved": hs.moved_count(b, a), "moved_m": move_c.sum(-1) + move_b.sum(-1),
            "robot_turn_deg": turn,
            "robot_shift_m": np.linalg.norm(np.asarray(pose1)[:, :2] - np.asarray(pose0)[:, :2],
                                            axis=-1)}


def _project_and_drive(space, scene, predict, params, xs, z, layouts, poses, goals, vcfg,
                       key, objective, k: int = 1, before: dict | None = None) -> dict:
    """Project, check and drive ``k`` candidate decks per pair (``z`` and ``objective``
    instance-major, N·k; ``scenes.husky.verify.verify_decks``, the originals driven once, or not
    again when ``before`` holds their drives); per pair keep the verified candidate with the
    lowest driven error, or, where none is verified, the one with the lowest objective.
    Returns the kept candidates' numbers (N rows) and, to show what the choice by execution
    buys, ``verified_by_objective`` (the lowest-objective candidate verified) and
    ``verified_first`` (candidate 0 verified)."""
    n = len(poses)
    rep = lambda t: jax.tree.map(lambda a: jnp.repeat(jnp.asarray(a), k, 0), t)  # noqa: E731
    pj = _np(hs.project_batch(space, rep(xs) if k > 1 else xs, z))
    reasons = np.asarray(hs.check_decks(scene.cfg, pj["layout"], pj["pose"],
                                        walkway_tol_m=space.cfg.walkway_tol_m), object)
    ok = reasons == ""
    v = vh.verify_decks(scene, predict, params, layouts, poses, pj["layout"], pj["pose"],
                        goals, ok, vcfg, key=key, before=before)
    ver = v["verified"].reshape(n, k)
    obj = np.where(np.isfinite(objective), objective, np.inf).reshape(n, k)
    by_obj = np.argmin(obj, 1)
    pick = np.where(ver.any(1), np.argmin(np.where(ver, v["error_after"].reshape(n, k),
                                                   np.inf), 1), by_obj)
    rows = np.arange(n) * k + pick
    sel = lambda a: np.asarray(a)[rows]  # noqa: E731
    lay1 = jax.tree.map(sel, pj["layout"])
    pose1 = sel(pj["pose"])
    out = {"layout": lay1, "pose": pose1, "image": sel(pj["image"]),
           "reason": [str(r) for r in sel(reasons)], "realisable": sel(ok),
           "candidate": pick, "objective": obj[np.arange(n), pick],
           **{key_: v[key_] for key_ in v if key_.endswith("_before")},
           **{key_: sel(v[key_]) for key_ in ("error_after", "heading_error_after",
                                              "collided_after", "driven_after", "path_after",
                                              "improved", "verified")},
           "verified_by_objective": ver[np.arange(n), by_obj], "verified_first": ver[:, 0],
           "mjx_rollouts_per_pair": k,
           # every candidate's deck, the ones not kept too: none is dropped unseen
           "candidates_unrealisable": (~ok).reshape(n, k).sum(1),
           "candidate_reasons": [str(r) for r in reasons if r]}
    return {**out, **_edits(layouts, lay1, poses, pose1), "rows": rows}


def _paper_parts(parts, scfg: search.SearchConfig) -> dict:
    """The loss parts with L_p in metres² (the search prices it in units of ``p_unit``) and
    the paper's ``L_cgen = α·L_g + β·L_c + γ·L_p`` recomputed from them: the numbers the
    latent path (L_p in metres²) reports, so the two spaces compare."""
    d = {k: np.asarray(v, np.float64) for k, v in parts._asdict().items()}
    d["l_p"] = d["l_p"] * scfg.p_unit ** 2
    d["l_cgen"] = scfg.alpha * d["l_g"] + scfg.beta * d["l_c"] + scfg.gamma * d["l_p"]
    return d


@functools.partial(jax.jit, static_argnums=(0, 1))
def _soft_predictions(space, predict, params, xs, z):
    """P on the relaxed deck at the search's end (its last softness): the soft side of the
    soft -> hard gap."""
    img = jax.vmap(lambda x, zz: space.render(None, x, zz, None, 1.0, None))(xs, z)
    return predict(params, img), img


def _draws(cfg: SceneSearchConfig, budgets, per_draw: int) -> dict:
    """Budget multiple -> draws a pair at ``per_draw`` controller passes a draw (two multiples
    rounding to one count: one budget)."""
    draws = {}
    for b in sorted(b for b in budgets if b > 0):
        d = max(1, int(round(b * cfg.evaluations_per_pair / per_draw)))
        if d not in draws.values():
            draws[b] = d
    return draws


# counterfactual_decks is 86 lines, 20 of them its docstring: search, project, check, drive, in
# that order, on the same batch of pairs.
def counterfactual_decks(cfg: SceneSearchConfig, scene: hk.HuskyScene, predict, critic,
                         params: search.SearchParams, layouts: hk.Layout, poses, goals, key,
                         *, mode: str = "pose", verify: vh.HuskyVerifyConfig =
                         vh.HuskyVerifyConfig(), random: bool = True, thetas=None) -> dict:
    """Scene counterfactuals of one controller over N (deck, pose, goal) instances.

    Args:
      predict, critic: the controllers' predictor and the shared critic (apply functions);
        params: ``SearchParams(None, critic_params, controller_params)``.
      layouts: hard ``Layout`` batch [N, ...]; poses [N, 3]; goals [N, 5, 2].
      mode: "pose" (the robot's pose may be offset) or "environment" (obstacles only).
      random: also run the random baseline (``cfg.random_budgets``).
      thetas: [N] the goals' angles (degrees), kept for the figures and per-goal numbers.

    Returns a dict of NumPy arrays: the search (``objective``, ``objective0``, ``parts``
    (weighted, the paper's L_cgen in ``parts["l_cgen"]``), ``prediction`` / ``prediction0``
    on the projected / original frame, ``prediction_soft``, ``restart``), the projected
    decks and their drives (``_project_and_drive``: ``layout``, ``pose``, ``image``,
    ``reason``, ``realisable``, ``verified``, errors, edits, paths) and, with ``random``,
    ``random`` / ``screened`` {budget multiple: the same for the baseline's best draws} and,
    with ``screened``, ``pooled`` (``pool`` of the search's and the smallest screened budget's
    decks); timings in ``search_s`` / ``verify_s`` / ``random_s`` / ``screened_s``, costs in
    ``evaluations_per_pair``.
    """
    space = scene_space(scene, cfg.space_for(mode))
    layouts = _np(layouts)
    poses = np.asarray(poses, np.float32)
    goals = np.asarray(goals, np.float32)
    n = len(poses)
    k_search, k_drive, k_rand = jax.random.split(key, 3)
    xs = hs.instances(space, jax.tree.map(jnp.asarray, layouts), poses)
    t0 = time.perf_counter()
    r_ = cfg.restarts
    out = jax.block_until_ready(search.batch_search(
        space, critic, predict, params, xs, goals, jax.random.split(k_search, n),
        cfg=cfg.search, restarts=r_, chunk_size=cfg.chunk_size, select=False))
    t_search = time.perf_counter() - t0
    t0 = time.perf_counter()
    res = _project_and_drive(space, scene, predict, params.predictor, xs, out.z, layouts,
                             poses, goals, verify, k_drive, np.asarray(out.objective), r_)
    rows = res.pop("rows")
    out = jax.tree.map(lambda a: np.asarray(a)[rows], out)
    xs_rows = jax.tree.map(lambda a: jnp.repeat(a, r_, 0)[rows], xs) if r_ > 1 else xs
    soft_pred, _ = _soft_predictions(space, predict, params.predictor, xs_rows,
                                     jax.tree.map(jnp.asarray, out.z))
    res.update(objective0=np.asarray(out.objective0), price=np.asarray(out.price),
               parts=_paper_parts(out.parts, cfg.search), parts0=_paper_parts(out.parts0,
                                                                             cfg.search),
               prediction=np.asarray(out.prediction).reshape(n, 5, 2),
               prediction0=np.asarray(out.prediction0).reshape(n, 5, 2),
               prediction_soft=np.asarray(soft_pred).reshape(n, 5, 2),
               restart=res["candidate"],
               search_s=t_search, verify_s=time.perf_counter() - t0, mode=mode,
               evaluations_per_pair=cfg.evaluations_per_pair,
               original_image=np.asarray(xs.image), goals=goals, layout_before=layouts,
               pose_before=poses, theta=(np.zeros(n) if thetas is None else
                                         np.asarray(thetas, np.float64)))
    baselines = {  # name: (budgets, passes a draw, score, key)
        "random": (cfg.random_budgets, cfg.views, search.objective_score, k_rand),
        "screened": (cfg.screened_budgets, space.closed_loop_passes, hs.closed_loop_score,
                     jax.random.fold_in(key, 3))}  # a stream of its own beside the split three
    for name, (budgets, per_draw, score, k_base) in baselines.items():
        if not (random and any(b > 0 for b in budgets)):
            continue
        t0 = time.perf_counter()
        draws = _draws(cfg, budgets, per_draw)
        k_base, k_bdrive = jax.random.split(k_base)
        rr = search.random_search(space, critic, predict, params, xs, goals,
                                  jax.random.split(k_base, n), cfg=cfg.search,
                                  budgets=tuple(draws.values()), evaluations_per_draw=per_draw,
                                  chunk_size=cfg.chunk_size, keep=r_, score=score)
        res[name] = {}
        for j, b in enumerate(sorted(draws, key=draws.get)):  # its best r_ driven: as many
            z_b = jax.tree.map(lambda a, j=j: jnp.asarray(a[:, j]).reshape(  # rollouts
                (n * r_,) + a.shape[3:]), rr.z)
            r = _project_and_drive(space, scene, predict, params.predictor, xs, z_b, layouts,
                                   poses, goals, verify, jax.random.fold_in(k_bdrive, j),
                                   np.asarray(rr.objective[:, j]).reshape(-1), r_,
                                   before=res)  # the originals' drives, not driven again
            r.pop("rows")
            r.update(draws=draws[b], evaluations_per_pair=int(rr.evaluations[j]))
            res[name][b] = r
        res[f"{name}_s"] = time.perf_counter() - t0
    if "screened" in res:  # both driven, the screened at its smallest budget: pooled
        res["pooled"] = pool([res, res["screened"][min(res["screened"])]])
    return res


def pool(results: list[dict]) -> dict:
    """Candidate sets of the same pairs, each projected and driven (``_project_and_drive``'s
    rows, e.g. the gradient search's and the screened baseline's), pooled: per pair the
    verified deck with the lowest driven error, else the first set's. Controller passes, MJX
    rollouts and unrealisable candidates add up; ``source`` [N] says which set each pair's
    deck came from (its ``candidate`` and ``objective`` are that set's, in that set's units);
    ``verified_by_objective`` and ``verified_first`` are the first set's."""
    first, keys = results[0], [k for k in results[1] if k != "draws"]
    n = len(first["realisable"])
    err = np.stack([np.where(r["verified"], r["error_after"], np.inf) for r in results])
    pick = np.where(np.isfinite(err).any(0), np.argmin(err, 0), 0)
    out = {"source": pick}
    for k in keys:
        vals = [r[k] for r in results]
        if k.endswith("_before"):  # the originals' drives: the same in every set
            out[k] = first[k]
        elif k in ("mjx_rollouts_per_pair", "evaluations_per_pair"):
            out[k] = sum(int(v) for v in vals)
        elif k == "candidates_unrealisable":
            out[k] = np.sum(vals, 0)
        elif k in ("verified_by_objective", "verified_first"):  # choices without execution
            out[k] = first[k]
        elif k == "candidate_reasons":
            out[k] = [reason for v in vals for reason in v]
        elif isinstance(vals[0], list):
            out[k] = [vals[pick[i]][i] for i in range(n)]
        else:
            out[k] = jax.tree.map(lambda *a: np.stack(a)[pick, np.arange(n)], *vals)
    return out


def by_mode(cfg: SceneSearchConfig, scene: hk.HuskyScene, predict, critic,
            params: search.SearchParams, layouts: hk.Layout, poses, goals, key, *,
            verify: vh.HuskyVerifyConfig, thetas, stages, name: str,
            cache_dir=None) -> dict:
    """``counterfactual_decks`` for every mode of ``cfg`` (one key each, split from ``key``),
    each a timed stage ``scene_<mode>_<name>``: mode -> result. With ``cache_dir``, each
    mode's result is kept there (``scene_<mode>_<name>.pkl``) and read back by a later call of
    the same config, inputs, key, package sources, device and package versions instead of
    searched and driven again (its ``reused`` is then True)."""
    out = {}
    source = None if cache_dir is None else {  # what computed it: the code and the machine
        "sources": common.source_digest(), "device": common.device_kind(),
        "backend": jax.default_backend(), "versions": common.provenance()["versions"],
        "x64": bool(jax.config.jax_enable_x64)}
    for mode, k in zip(cfg.modes, jax.random.split(key, len(cfg.modes))):
        with stages(f"scene_{mode}_{name}", f"controller {name}: {len(poses)} scene searches "
                    f"({mode}, {cfg.restarts} restarts, {cfg.search.steps} steps), random "
                    f"baseline x {list(cfg.random_budgets)}"
                    + (f", screened x {list(cfg.screened_budgets)}" if cfg.screened_budgets
                       else "") + ", every deck driven in MJX"):
            def compute(k=k, mode=mode):
                return counterfactual_decks(cfg, scene, predict, critic, params, layouts,
                                            poses, goals, k, mode=mode, verify=verify,
                                            thetas=thetas)
            if cache_dir is None:
                out[mode] = compute()
                continue
            spec = {"mode": mode, "name": name, "config": dataclasses.asdict(cfg),
                    "verify": dataclasses.asdict(verify), "scene": dataclasses.asdict(
                        scene.cfg), "source": source,
                    "inputs": common.digest(params, layouts, poses, goals, k, thetas)}
            res, reused = common.cached_result(Path(cache_dir) / f"scene_{mode}_{name}.pkl",
                                               spec, compute)
            out[mode] = {**res, "reused": reused}
    return out


# ----------------------------------------------------------------------------- numbers
def _mean(a) -> float | None:
    a = np.asarray(a, np.float64)
    a = a[np.isfinite(a)]
    return float(a.mean()) if a.size else None


def rate_ci(x, *, z: float = 1.96) -> list[float] | None:
    """Wilson's 95 % interval of a rate from bool samples."""
    x = np.asarray(x, bool)
    n = x.size
    if n == 0:
        return None
    p = x.mean()
    d = 1 + z ** 2 / n
    centre = (p + z ** 2 / (2 * n)) / d
    half = z * np.sqrt(p * (1 - p) / n + z ** 2 / (4 * n ** 2)) / d
    return [float(centre - half), float(centre + half)]


EDIT_KEYS = ("cones_added", "cones_removed", "barriers_added", "barriers_removed", "moved",
             "moved_m", "robot_turn_deg", "robot_shift_m")


# The measures of the per-goal breakdown, a column each (the row above it has them all).
PER_GOAL = ("n", "verified_rate", "verified_ci", "improved_rate", "unrealisable_rate",
            "new_collision_rate", "closed_loop_error_before", "closed_loop_error_after")


def _outcome(r: dict, sel=None) -> dict:
    """The verified / improved / halved / unrealisable rates and the edits of one batch of
    driven decks (``sel`` bool [N] restricts it)."""
    sel = np.ones(len(r["realisable"]), bool) if sel is None else np.asarray(sel, bool)
    ok = r["realisable"][sel]
    e0, e1 = r["error_before"][sel], r["error_after"][sel]
    with np.errstate(invalid="ignore"):
        halved = ok & (e1 <= 0.5 * e0)
    reasons = {}
    for reason in np.asarray(r["reason"], object)[sel]:
        if reason:
            reasons[reason] = reasons.get(reason, 0) + 1
    out = {"n": int(sel.sum()),
           "verified_rate": float(r["verified"][sel].mean()),
           "verified_ci": rate_ci(r["verified"][sel]),
           "verified_by_objective_rate": float(r["verified_by_objective"][sel].mean()),
           "verified_first_rate": float(r["verified_first"][sel].mean()),
           "mjx_rollouts_per_pair": int(r["mjx_rollouts_per_pair"]),
           "unrealisable_candidate_rate": float(np.mean(r["candidates_unrealisable"][sel])
                                                / r["mjx_rollouts_per_pair"]),
           "improved_rate": float(r["improved"][sel].mean()),
           "halved_rate": float(halved.mean()),
           "unrealisable_rate": float(1.0 - ok.mean()), "unrealisable_reasons": reasons,
           "new_collision_rate": float(np.mean(r["collided_after"][sel]
                                               & ~r["collided_before"][sel])),
           "closed_loop_error_before": _mean(e0), "closed_loop_error_after": _mean(e1[ok]),
           "edits": _mean_edits(r, sel)}
    return out


def _mean_edits(r: dict, sel) -> dict:
    """The mean of each of ``EDIT_KEYS`` and of the robot's absolute turn over the pairs
    ``sel`` (bool [N])."""
    e = {k: _mean(np.asarray(r[k], np.float64)[sel]) for k in EDIT_KEYS}
    e["robot_turn_abs_deg"] = _mean(np.abs(np.asarray(r["robot_turn_deg"])[sel]))
    return e


def verified_edits(r: dict) -> dict | None:
    """The mean edits of the verified decks alone (what it took to reach the goal), with
    ``obstacles``: cones and barriers added or removed a pair. None where none verified."""
    v = np.asarray(r["verified"], bool)
    if not v.any():
        return None
    e = _mean_edits(r, v)
    e["obstacles"] = sum(e[k] for k in ("cones_added", "cones_removed", "barriers_added",
                                        "barriers_removed"))
    e["n"] = int(v.sum())
    return e


def summarise(res: dict, thetas) -> dict:
    """The numbers of one controller's scene counterfactuals (``counterfactual_decks``) for
    ``results.json``: outcome rates with Wilson intervals, the edits, P's goal error on the
    original, the relaxed and the projected frame (the soft -> hard gap), the paper's loss
    parts at the counterfactual, per goal angle, and the random baseline beside."""
    thetas = np.asarray(thetas)
    pred0, _ = vh.goal_errors(res["prediction0"], _goals(res))
    pred1, _ = vh.goal_errors(res["prediction"], _goals(res))
    soft, _ = vh.goal_errors(res["prediction_soft"], _goals(res))
    row = {"mode": res["mode"], **_outcome(res),
           "prediction_goal_error_before": _mean(pred0),
           "prediction_goal_error_after": _mean(pred1),
           "prediction_goal_error_soft": _mean(soft),
           "soft_hard_gap_m": _mean(pred1 - soft),
           "loss": {k: _mean(v) for k, v in res["parts"].items()},
           "loss_at_start": {k: _mean(v) for k, v in res["parts0"].items()},
           "objective": _mean(res["objective"]), "objective_at_start": _mean(res["objective0"]),
           "search_s": round(float(res["search_s"]), 3),
           "verify_s": round(float(res["verify_s"]), 3),
           "evaluations_per_pair": int(res["evaluations_per_pair"]),
           "restart_chosen": np.bincount(res["restart"]).tolist(),
           "verified_edits": verified_edits(res)}
    row["per_goal"] = columns([{"theta_deg": float(t), **{k: v for k, v in _outcome(
        res, thetas == t).items() if k in PER_GOAL}} for t in np.unique(thetas)])
    for name in ("random", "screened"):  # "objective": the score the draws were ranked by
        if name in res:
            row[name] = {f"{b:g}x": {"draws": int(r["draws"]),
                                     "evaluations_per_pair": int(r["evaluations_per_pair"]),
                                     "objective": _mean(r["objective"]), **_outcome(r)}
                         for b, r in res[name].items()}
            row[f"{name}_s"] = round(float(res[f"{name}_s"]), 3)
    if "pooled" in res:  # the gradient search's and the screened baseline's decks pooled
        p = res["pooled"]
        row["pooled"] = {"evaluations_per_pair": int(p["evaluations_per_pair"]),
                         "from_screened_rate": float(np.mean(p["source"] == 1)), **_outcome(p),
                         "verified_edits": verified_edits(p)}
    return row


def _goals(res: dict) -> np.ndarray:
    return res["goals"]


def figure(scene: hk.HuskyScene, res: dict, picks, path, *, title: str = ""):
    """Original | counterfactual for the pairs ``picks``: the egocentric frames with P's
    predicted positions (yellow) and the goal (red), and the whole deck with the driven MJX
    paths (before: white, after: cyan), the goal ray and the edits marked."""
    cfg = scene.cfg
    picks = np.asarray(picks)
    size = res["image"].shape[1]
    px = lambda p: hk.robot_to_pixel(cfg, np.asarray(p).reshape(-1, 5, 2), size)  # noqa: E731
    over = jax.vmap(lambda lay, pose: scene.render_overview(lay, pose))
    take = lambda lay: jax.tree.map(lambda a: jnp.asarray(np.asarray(a)[picks]), lay)  # noqa
    ov0 = np.asarray(over(take(res["layout_before"]), jnp.asarray(res["pose_before"][picks])))
    ov1 = np.asarray(over(take(res["layout"]), jnp.asarray(res["pose"][picks])))
    goals = res["goals"][picks]
    goal_world = lambda pose, g: vh.robot_to_world(pose, g)  # noqa: E731
    caps = []
    for i in picks:
        state = ("verified" if res["verified"][i] else
                 "unrealisable: " + res["reason"][i] if not res["realisable"][i] else
                 "not verified")
        caps.append(f"θ={res['theta'][i]:+.0f}° {state}\n"
                    f"cones +{res['cones_added'][i]} -{res['cones_removed'][i]}, barriers "
                    f"+{res['barriers_added'][i]} -{res['barriers_removed'][i]}, moved "
                    f"{res['moved'][i]}\nrobot turned {res['robot_turn_deg'][i]:+.0f}°; "
                    f"error {res['error_before'][i]:.2f} → {res['error_after'][i]:.2f} m")
    return plots.husky_scene_counterfactuals(
        res["original_image"][picks], res["image"][picks], px(res["prediction0"][picks]),
        px(res["prediction"][picks]), px(goals), ov0, ov1, scene.overview_extent(),
        [res["path_before"][i][:, :2] for i in picks],
        [res["path_after"][i][:, :2] for i in picks],
        [goal_world(res["pose_before"][i], goals[j]) for j, i in enumerate(picks)],
        [goal_world(res["pose"][i], goals[j]) for j, i in enumerate(picks)],
        [edit_marks(res, i) for i in picks], path, captions=caps, title=title)


def edit_marks(res: dict, i: int) -> list[tuple[float, float, str]]:
    """(x, y, "added" | "removed" | "moved") world marks of deck ``i``'s edits, from the
    hard layouts ``res["layout_before"]`` and ``res["layout"]``."""
    b = jax.tree.map(lambda a: np.asarray(a)[i], res["layout_before"])
    a = jax.tree.map(lambda a_: np.asarray(a_)[i], res["layout"])
    marks = []
    for xy0, m0, xy1, m1 in ((b.cone_xy, b.cone_mask, a.cone_xy, a.cone_mask),
                             (b.barrier_xy, b.barrier_mask, a.barrier_xy, a.barrier_mask)):
        for s in range(len(m0)):
            if m1[s] and not m0[s]:
                marks.append((*xy1[s], "added"))
            elif m0[s] and not m1[s]:
                marks.append((*xy0[s], "removed"))
            elif m0[s] and m1[s] and np.linalg.norm(xy1[s] - xy0[s]) > hs.MOVED_MIN_M:
                marks.append((*xy1[s], "moved"))
    return marks


def pick_examples(res: dict, thetas, k: int = 6) -> np.ndarray:
    """``k`` pairs for a figure: goals spread over the grid, verified ones first where there
    are any, one unverified where there is one."""
    thetas = np.asarray(thetas)
    grid = np.unique(thetas)
    want = grid[np.linspace(0, len(grid) - 1, k).round().astype(int)]
    picks = []
    for j, t in enumerate(want):
        cand = np.nonzero(thetas == t)[0]
        good = cand[res["verified"][cand]] if j < k - 1 else cand[~res["verified"][cand]]
        pool = good if len(good) else cand
        picks.append(int(pool[(j * 7) % len(pool)]))
    return np.asarray(picks)


def soft_hard_figure(results: dict, path, *, title: str = ""):
    """P's goal error on the relaxed deck at the search's end vs on the projected one, per
    controller and mode: the soft -> hard gap. ``results``: label -> ``counterfactual_decks``
    result (with ``goals``)."""
    pts = {}
    for label, res in results.items():
        soft, _ = vh.goal_errors(res["prediction_soft"], res["goals"])
        hard, _ = vh.goal_errors(res["prediction"], res["goals"])
        pts[label] = (soft, hard)
    return plots.soft_hard_gap(pts, path, title=title)
