"""The smallest deck edit at which a controller stops working, found in scene space and
confirmed by driving it: the paper's "level of modification to the environment that causes
the controller to cease to be operational".

For each deck (a fresh layout, the robot at the tour's start corner) ``failure_edits`` draws
random local edits of its obstacles (``scenes.husky.space.random_edit``: add, remove or move up to
``start_edits`` obstacles near the robot's view; the robot's pose is left alone, because a
turn of the robot costs every controller about the same) and ranks them with
``FailureScore``: the controller's kinematic closed loop on the edited deck (pure JAX, one
pass a control step), where a drive whose footprint meets an obstacle ranks by the size of
the edit, the smallest first, and one that passes ranks after every failing one by its
closest approach. The best ``keep`` edits a deck are projected, checked and driven in MJX:

- the controller from the same start pose for ``horizon_s``: a failure is a collision its drive
  on the original deck did not have;
- where the controller failed, the demonstrator (the privileged expert the controllers learned
  from, ``sim.demos``) on the edited deck from the tour's start, ``EXPERT_EXTRA_S`` further:
  it must drive it without a collision, so that the deck can be driven and the failure is the
  controller's.

A verified failure is realisable, fails the controller and not the expert. The measure of a
deck is the smallest verified failure's number of obstacle edits; 0 where the controller
already collides on the original deck, and ``start_edits + 1`` (censored: more than the
search tried) where no failure was verified. Larger is more robust.
"""

from __future__ import annotations

import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np

from cgen_jax import metrics, plots, search
from cgen_jax.pipelines import husky_scene
from cgen_jax.scenes import render as rd
from cgen_jax.scenes.husky import controller as mpc
from cgen_jax.scenes.husky import demos
from cgen_jax.scenes.husky import sim as hk
from cgen_jax.scenes.husky import space as hs

PROBE_S = 15.0  # s: the drive that ranks the edits (kinematic) and confirms them (MJX)
EXPERT_EXTRA_S = 5.0  # s: the expert drives the same stretch and this much further
_PASSED = 100.0  # a passing drive's score offset: after every failing edit


@dataclasses.dataclass(frozen=True)
class FailureConfig:
    """The failure search.

    Attributes:
      space: what an edit may change (obstacles only: the robot's pose is fixed here) and how
        many obstacle edits a draw makes at most (``start_edits``).
      draws: random edits scored a deck; keep: the best of them driven in MJX.
      horizon_s: the controller's drive, kinematic and in MJX, from the start corner.
    """

    space: hs.SceneSpaceConfig = hs.SceneSpaceConfig(start_edits=3).environment_only
    draws: int = 64
    keep: int = 4
    horizon_s: float = PROBE_S

    def __post_init__(self):
        if self.draws < 1 or not 1 <= self.keep <= self.draws:
            raise ValueError(f"need draws >= 1 and 1 <= keep <= draws, got draws={self.draws}, "
                             f"keep={self.keep}")
        if self.horizon_s <= 0:
            raise ValueError(f"horizon_s must be positive, got {self.horizon_s}")
        if self.space.pose_xy or self.space.pose_yaw or self.space.start_edits < 1:
            raise ValueError("the failure search edits obstacles only: pass a space with the "
                             "pose fixed (SceneSpaceConfig(...).environment_only) and "
                             "start_edits >= 1")


def _penetration(space: hs.SceneSpace, deck: hs.Deck, pose) -> jax.Array:
    """How far (m) the robot's footprint at ``pose`` reaches into the nearest present
    obstacle (negative: the gap to it; -10 with none present)."""
    rx, ry = space.scene.cfg.robot_half_m
    centres, radii, p = hs._flat_discs(space, deck)
    zero = jnp.zeros(centres.shape[:-1], jnp.float32)
    sd = rd.signed_distance(centres, pose[:2], jnp.asarray([rx, ry]), zero + pose[2], zero)
    return jnp.maximum(jnp.max(jnp.where(p > 0.5, radii - sd, -jnp.inf)), -10.0)


def _count(parts: dict, x: hs.SceneInstance, deck: hs.Deck) -> jax.Array:
    """``edit_count`` from the deck's ``scenes.husky.space.edit_parts`` (hard)."""
    lay = x.layout
    far = lambda a, b: jnp.linalg.norm(a - b, axis=-1) > hs.MOVED_MIN_M  # noqa: E731
    moved = (jnp.sum(jnp.asarray(lay.cone_mask) * deck.cone_p * far(deck.cone_xy, lay.cone_xy))
             + jnp.sum(jnp.asarray(lay.barrier_mask) * deck.barrier_p
                       * far(deck.barrier_xy, lay.barrier_xy)))
    return jnp.round(parts["added"] + parts["removed"] + moved)


def edit_count(space: hs.SceneSpace, x: hs.SceneInstance, deck: hs.Deck) -> jax.Array:
    """Obstacle edits of a hard deck against the original (an integer): added, removed and
    moved (by more than ``scenes.husky.space.MOVED_MIN_M``) obstacles."""
    return _count(hs.edit_parts(space, x, deck, hard=True), x, deck)


@dataclasses.dataclass(frozen=True)
class FailureScore:
    """A random edit's score for ``search.random_search`` (lower first; hashable, so a static
    argument): the edit's size (``edit_count``, metres moved / 100 breaking ties) where the
    controller's kinematic drive of ``horizon_s`` on the projected deck meets an obstacle,
    else ``_PASSED`` plus its closest approach (m, at most 10); inf for a deck that pays a
    plausibility price. Costs one controller pass a control step."""

    horizon_s: float = PROBE_S

    def __call__(self, space: hs.SceneSpace, critic, predict, params, cfg,
                 x: hs.SceneInstance, goal, aux, z: hs.DeckVars) -> jax.Array:
        del critic, cfg, goal, aux
        policy = lambda im: predict(params.predictor, im[None])[0]  # noqa: E731
        d = space.deck(x, z, hard=True)
        path = mpc.kinematic_rollout(space.scene, policy,
                                     mpc.MPCConfig(horizon_s=self.horizon_s), d.layout(),
                                     d.pose)
        reach = jnp.max(jax.vmap(lambda p: _penetration(space, d, p))(path))  # m
        parts = hs.edit_parts(space, x, d, hard=True)
        score = jnp.where(reach > 0.0, _count(parts, x, d) + 0.01 * parts["moved_m"],
                          _PASSED - reach)
        return jnp.where(hs.plausibility(space, d) > 1e-6, jnp.inf, score)


def start_poses(scene: hk.HuskyScene, keys, layouts: hk.Layout) -> np.ndarray:
    """The tour's start pose (``HuskyScene.reset``'s jittered corner) for each key [N, 3]."""
    return np.asarray(jax.jit(jax.vmap(lambda k, lay: scene.pose(scene.reset(k, lay))))(
        keys, layouts))


def _drive(scene, predict, params, keys, layouts, poses, horizon_s):
    """The controller in MJX from ``poses`` for ``horizon_s``: whether it collided, and the
    poses it drove [N, T + 1, 3]."""
    out = mpc.batch_rollout(scene, predict, mpc.MPCConfig(horizon_s=horizon_s), params, keys,
                            jax.tree.map(jnp.asarray, layouts), poses=jnp.asarray(poses))
    return np.asarray(out["collisions"]) > 0, np.asarray(out["pose"])


def _expert_passes(scene, keys, layouts, horizon_s: float) -> np.ndarray:
    """The demonstrator on each deck from the tour's start for ``horizon_s``: no collision.
    The batch is padded to a power of two (a handful of compiled sizes)."""
    n = len(keys)
    size = 1 << max(n - 1, 0).bit_length()
    pad = lambda a: np.concatenate([a, np.repeat(a[-1:], size - n, 0)])  # noqa: E731
    r = demos.batch_rollout(scene, demos.DemoConfig(horizon_s=horizon_s),
                            jnp.concatenate([keys, jnp.repeat(keys[-1:], size - n, 0)]),
                            jax.tree.map(lambda a: jnp.asarray(pad(np.asarray(a))), layouts))
    return (np.asarray(r.collisions) == 0)[:n]


# failure_edits is 81 lines, 20 of them its docstring: draw edits, rank them by the kinematic
# drive, confirm the smallest in MJX; the three steps share their arrays.
def failure_edits(cfg: FailureConfig, scene: hk.HuskyScene, predict, params, layouts: hk.Layout,
                  key) -> dict:
    """The smallest verified failure-inducing edit of each deck for one controller.

    Args:
      predict: the controller, ``(params, image [H, W, 3] or [B, H, W, 3]) -> [10] / [B, 10]``
        (pass the same object each call); params: its parameters.
      layouts: hard ``Layout`` batch [N, ...] (e.g. ``husky.sample_layouts``); key: the world
        keys (start poses, the expert's noise) and the edits' draws.

    Returns NumPy arrays per deck: ``min_edits`` (the measure: 0 already failing, the number
    of obstacle edits of the smallest verified failure, ``start_edits + 1`` none found),
    ``failed_before``, ``found``, the world keys of the drives (``keys``), the original decks
    (``layout_before``, ``pose_before``) and the controller's MJX path on them (``path_before`` [N, T + 1, 3]), per deck the
    smallest verified failure's candidate (``chosen``; the first kept one where none is
    verified), its deck, path and edit count (``layout_chosen``, ``path_chosen``,
    ``edits_chosen``), ``candidates_failed`` / ``candidates_unrealisable`` /
    ``candidates_expert_failed`` (of the ``keep`` driven a deck), the kept decks' ``layout``
    and ``pose``, ``mjx_rollouts`` (the controller's drives and the expert's) and the seconds
    they simulate (``simulated_s``); and
    ``evaluations_per_deck`` (controller passes), ``search_s`` / ``verify_s``.
    """
    space = husky_scene.scene_space(scene, cfg.space)
    layouts = jax.tree.map(np.asarray, jax.device_get(layouts))
    n = len(layouts.cone_mask)
    k_world, k_draw = jax.random.split(key)
    keys = jax.random.split(k_world, n)
    poses = start_poses(scene, keys, jax.tree.map(jnp.asarray, layouts))
    xs = hs.instances(space, jax.tree.map(jnp.asarray, layouts), poses)
    sp = search.SearchParams(None, None, params)
    t0 = time.perf_counter()
    rr = search.random_search(space, search.no_critic, predict, sp, xs, jnp.zeros((n, 10)),
                              jax.random.split(k_draw, n), cfg=search.SearchConfig(),
                              budgets=(cfg.draws,), keep=cfg.keep,
                              score=FailureScore(cfg.horizon_s), evaluations_per_draw=round(
                                  cfg.horizon_s / scene.cfg.control_dt_s))
    k = cfg.keep
    z = jax.tree.map(lambda a: jnp.asarray(a[:, 0]).reshape((n * k,) + a.shape[3:]), rr.z)
    rep = lambda t: jax.tree.map(lambda a: jnp.repeat(jnp.asarray(a), k, 0), t)  # noqa: E731
    pj = jax.tree.map(np.asarray, jax.device_get(hs.project_batch(space, rep(xs), z)))
    count = np.asarray(jax.vmap(lambda x, zz: edit_count(space, x, space.deck(x, zz, True)))(
        rep(xs), z)).reshape(n, k)
    t_search = time.perf_counter() - t0
    t0 = time.perf_counter()
    reasons = np.asarray(hs.check_decks(scene.cfg, pj["layout"], pj["pose"],
                                        walkway_tol_m=space.cfg.walkway_tol_m), object)
    ok = (reasons == "").reshape(n, k)
    both = jax.tree.map(lambda a, b: np.concatenate([a, b]), layouts, pj["layout"])
    keys_all = jnp.concatenate([keys, jnp.repeat(keys, k, 0)])
    hit, paths = _drive(scene, predict, params, keys_all, both,
                        np.concatenate([poses, np.repeat(poses, k, 0)]), cfg.horizon_s)
    before, after = hit[:n], hit[n:].reshape(n, k) & ok
    broke = after & ~before[:, None]  # realisable, and a collision the original did not have
    # the expert drives only the candidates that broke the controller, a little further
    need = np.flatnonzero(broke.reshape(-1))
    expert = np.zeros(n * k, bool)
    expert_s = cfg.horizon_s + EXPERT_EXTRA_S
    if need.size:
        expert[need] = _expert_passes(scene, jnp.repeat(keys, k, 0)[need], jax.tree.map(
            lambda a: np.asarray(a)[need], pj["layout"]), expert_s)
    expert = expert.reshape(n, k)
    tours = broke.sum(1)
    verified = broke & expert
    censored = cfg.space.start_edits + 1
    smallest = np.where(verified, count, np.inf).min(1)
    min_edits = np.where(before, 0.0, np.where(np.isfinite(smallest), smallest, censored))
    # per deck the smallest verified failure's candidate (else the first kept one)
    chosen = np.argmin(np.where(verified, count, np.inf), 1)
    rows = np.arange(n) * k + chosen
    return {"min_edits": min_edits, "failed_before": before, "found": verified.any(1),
            "keys": keys, "layout_before": layouts, "pose_before": poses, "path_before": paths[:n],
            "chosen": chosen, "layout_chosen": jax.tree.map(lambda a: np.asarray(a)[rows],
                                                           pj["layout"]),
            "path_chosen": paths[n:][rows], "edits_chosen": count[np.arange(n), chosen],
            "candidates_failed": after.sum(1), "candidates_unrealisable": (~ok).sum(1),
            "candidates_expert_failed": (broke & ~expert).sum(1),
            "layout": pj["layout"], "pose": pj["pose"], "censored_at": censored,
            "mjx_rollouts": 1 + k + tours,
            "simulated_s": (1 + k) * cfg.horizon_s + tours * expert_s,
            "evaluations_per_deck": int(rr.evaluations[0]),
            "search_s": t_search, "verify_s": time.perf_counter() - t0}


def summarise(res: dict) -> dict:
    """One controller's failure numbers for ``results.json``: the mean smallest failure edit
    over the decks (a bootstrap interval), how many already failed, were broken by the search,
    or held out past it (censored), and the cost."""
    m = np.asarray(res["min_edits"], np.float64)
    n = len(m)
    before, found = np.asarray(res["failed_before"]), np.asarray(res["found"])
    _, lo, hi = metrics.bootstrap_mean_ci(m)
    return {"decks": n, "min_edits_mean": float(m.mean()), "min_edits_ci": [lo, hi],
            "failed_before_rate": float(before.mean()),
            "broken_rate": float((found & ~before).mean()),
            "broken_ci": list(metrics.wilson_interval(int((found & ~before).sum()), n)),
            "held_rate": float((~found & ~before).mean()), "censored_at": res["censored_at"],
            "min_edits_when_broken": (float(m[found & ~before].mean())
                                      if (found & ~before).any() else None),
            "candidates_unrealisable": int(np.sum(res["candidates_unrealisable"])),
            "candidates_expert_failed": int(np.sum(res["candidates_expert_failed"])),
            "mjx_rollouts": int(np.sum(res["mjx_rollouts"])),
            "simulated_s": float(np.sum(res["simulated_s"])),
            "evaluations_per_deck": res["evaluations_per_deck"],
            "search_s": round(res["search_s"], 2), "verify_s": round(res["verify_s"], 2)}


def figure(scene: hk.HuskyScene, res: dict, path, *, k: int = 6, title: str = ""):
    """The smallest verified failures of ``res`` (``failure_edits``; up to ``k`` decks, the
    smallest edits first, then the deck order): each deck before and after the edit, with the
    controller's MJX drive from the same start (white before, cyan after) and the edits
    marked. Returns the path, or None when no failure was verified."""
    broken = np.flatnonzero(np.asarray(res["found"]) & ~np.asarray(res["failed_before"]))
    if not broken.size:
        return None
    picks = broken[np.argsort(np.asarray(res["min_edits"])[broken], kind="stable")][:k]
    take = lambda lay: jax.tree.map(lambda a: jnp.asarray(np.asarray(a)[picks]), lay)  # noqa
    over = jax.vmap(scene.render_overview)
    poses = jnp.asarray(np.asarray(res["pose_before"])[picks])
    ov0 = np.asarray(over(take(res["layout_before"]), poses))
    ov1 = np.asarray(over(take(res["layout_chosen"]), poses))
    marks = {"layout_before": res["layout_before"], "layout": res["layout_chosen"]}
    caps = [f"{int(res['min_edits'][i])} obstacle edit(s)" for i in picks]
    return plots.husky_decks(
        ov0, ov1, scene.overview_extent(),
        [np.asarray(res["path_before"][i])[:, :2] for i in picks],
        [np.asarray(res["path_chosen"][i])[:, :2] for i in picks],
        [husky_scene.edit_marks(marks, int(i)) for i in picks], path, captions=caps,
        labels=("original deck", "smallest failing edit"), title=title)
