"""P1: the best team score when the target trajectories are known in advance.

``P1 = max over the agents' joint trajectories of F = sum_{t=1..T} sum_i N_t^i``, scored with
:mod:`mav_sat.learning.rewards` (the single definition of scoring). Agents start at
``scenario.agent_start_m`` at step 0 and take one action of ``scenario.action_deltas_m`` per
step, never leaving the area, so they live on a lattice (:mod:`.lattice`; the integers
0..50 for the paper).

Methods (``method=`` of :func:`solve_episodes`):

* ``"dp"``: dynamic programs over the lattice (:mod:`.dp`). With ``N = 1``, one DP whose
  reward is the number of targets covered: always exact. With ``N >= M``, one single-agent
  DP per target plus an upper bound: exact, with a certificate, when each target can be held
  by one agent for every step at which any agent could cover it; episodes without the
  certificate get status ``"not_certified"`` with the bound and gap. ``1 < N < M`` is
  refused.
* ``"milp"``: integer programs solved with highspy, for any ``N`` and ``M``. First the
  path model (:mod:`.colgen`): column generation priced by the lattice DP gives the LP bound
  (the same as the arc-flow model's) with ~100 rows, then an integer master over the
  generated paths, with diving, reaches it. If the gap stays open, the arc-flow MILP over
  the pruned time-expanded lattice (:mod:`.milp`) finishes the job, seeded with that
  incumbent and bound. A run that hits its time limit reports status ``"time_limit"``,
  its best solution, its bound and gap.
* ``"auto"`` (default): the DP where it is certified, the MILP for every other episode.

Every returned trajectory is legal and re-scored with :mod:`mav_sat.learning.rewards`; the reported F
is that score. numpy only, except the MILP (highspy, imported when needed).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal, get_args

import numpy as np

from mav_sat.errors import ConfigError
from mav_sat.learning.episodes import Episodes
from mav_sat.learning.rewards import detection_matrix, global_reward
from mav_sat.learning.scenario import Scenario
from mav_sat.optimal.brute import brute_force_one
from mav_sat.optimal.dp import target_dp, team_of_one
from mav_sat.optimal.lattice import Lattice, build_lattice, coverage_masks, reach_masks

__all__ = ["METHODS", "OptimalResults", "brute_force_one", "score_trajectories", "solve_episodes",
           "solve_one"]

log = logging.getLogger(__name__)

#: How P1 is solved: the certified DP where it applies else the MILP, the DP, or the MILP.
Method = Literal["auto", "dp", "milp"]
#: The MILP's formulation: the path model with column generation, or the arc-flow model.
MilpModel = Literal["paths", "arcs"]
METHODS: tuple[Method, ...] = get_args(Method)
MILP_MODELS: tuple[MilpModel, ...] = get_args(MilpModel)


@dataclass(frozen=True)
class OptimalResults:
    """P1 for a batch of ``E`` episodes.

    Attributes:
        per_episode_f: ``(E,)`` F of the returned trajectories (the optimum where status is
            ``"optimal"``).
        trajectories_m: ``(E, N, T + 1, 2)`` agent positions, area frame (m); step 0 is the start.
        actions: ``(E, N, T)`` index into ``scenario.action_deltas_m`` of each agent's action
            at steps ``1..T`` (to replay the optimum in a simulator).
        status: Per episode: ``"optimal"``, ``"not_certified"`` (method "dp" without its
            certificate), ``"time_limit"`` (MILP stopped early), ``"gap"`` (the path model left
            a gap and the arc-flow model was too large to build) or another HiGHS status.
        method: Per episode, the method that produced the trajectories: ``"dp"`` or ``"milp"``.
        milp_model: Per episode, the MILP model that settled it: ``"paths"``, ``"arcs"``, or
            ``""`` for DP episodes.
        bound: ``(E,)`` proven upper bound on P1 (equal to F when optimal).
        gap: ``(E,)`` relative gap ``(bound - F) / max(bound, 1)`` (0 when optimal).
        solve_s: ``(E,)`` MILP solve time per episode (wall s), 0 for DP episodes.
        total_wall_s: Wall time of the whole call (s).
    """

    per_episode_f: np.ndarray
    trajectories_m: np.ndarray
    actions: np.ndarray
    status: tuple[str, ...]
    method: tuple[str, ...]
    milp_model: tuple[str, ...]
    bound: np.ndarray
    gap: np.ndarray
    solve_s: np.ndarray
    total_wall_s: float

    @property
    def mean_f(self) -> float:
        return float(np.mean(self.per_episode_f))

    @property
    def std_f(self) -> float:
        """Standard deviation of F over episodes (ddof = 0)."""
        return float(np.std(self.per_episode_f))

    @property
    def all_optimal(self) -> bool:
        return all(s == "optimal" for s in self.status)


def score_trajectories(scenario: Scenario, targets_m: np.ndarray, agents_m: np.ndarray) -> np.ndarray:
    """F of agent trajectories, with :mod:`mav_sat.learning.rewards`.

    Args:
        targets_m: ``(E, T + 1, M, 2)`` target positions.
        agents_m: ``(E, N, T + 1, 2)`` agent positions.

    Returns:
        ``(E,)`` ``F = sum_{t=1..T} G_t``.
    """
    agents_t = np.moveaxis(np.asarray(agents_m), 1, 2)  # (E, T+1, N, 2)
    det = detection_matrix(agents_t[:, 1:], np.asarray(targets_m)[:, 1:], scenario.detection_radius_m)
    return global_reward(det).sum(axis=1)


def solve_episodes(
    scenario: Scenario, episodes: Episodes, method: Method = "auto", time_limit_s: float | None = None,
    progress: Callable[[int], None] | None = None, warm_start: bool = True, threads: int | None = None,
    milp_model: MilpModel = "paths",
) -> OptimalResults:
    """P1 of every episode (see the module docstring for the methods).

    Args:
        method: ``"auto"``, ``"dp"`` or ``"milp"``.
        time_limit_s: Per-episode MILP time limit (s); None for none.
        progress: Called with the number of episodes just finished, as they finish.
        warm_start: Give the MILP the DP paths as a first incumbent (and, for the path
            model, as its first columns).
        milp_model: ``"paths"``: the path model with DP pricing (:mod:`.colgen`), then, if
            it does not close the gap, the arc-flow MILP seeded with its incumbent and bound;
            ``"arcs"``: the arc-flow MILP alone (:mod:`.milp`).
        threads: HiGHS thread count (None: HiGHS' default).

    Raises:
        ValueError: unknown method, ``"dp"`` with fewer agents than targets, or a scenario
            whose step lengths are not on a common grid.
    """
    start_wall_s = time.perf_counter()
    if method not in METHODS:
        raise ConfigError(f"method must be one of {METHODS}, got {method!r}")
    n, m, t1 = scenario.n_agents, scenario.n_targets, scenario.horizon_steps + 1
    if method == "dp" and 1 < n < m:
        raise ConfigError(f"method 'dp' needs one agent or at least as many agents as targets "
                         f"(N={n}, M={m}); use 'milp' or 'auto'")
    if milp_model not in MILP_MODELS:
        raise ConfigError(f"milp_model must be one of {MILP_MODELS}, got {milp_model!r}")
    if time_limit_s is not None and not time_limit_s > 0:
        raise ConfigError(f"time limit must be > 0 s, got {time_limit_s!r}")
    targets = episodes.trajectories(scenario)
    n_ep = len(episodes)
    lattice = build_lattice(scenario)
    reach = reach_masks(lattice, scenario.horizon_steps)
    cells = np.empty((n_ep, n, t1, 2), dtype=np.int64)
    cells[:] = lattice.start
    status = ["optimal"] * n_ep
    used = ["dp"] * n_ep
    bound = np.zeros(n_ep)
    solve_wall_s = np.zeros(n_ep)
    models = [""] * n_ep

    k = min(n, m)
    if n == 1:
        best, path = team_of_one(lattice, targets, scenario.detection_radius_m)
        cells[:, 0] = path
        seeds = path[:, None]  # (E, 1, T+1, 2) paths to seed the MILP with
        bound[:] = best
        use_dp = np.full(n_ep, method != "milp")
    else:
        dp = target_dp(lattice, reach, targets, scenario.detection_radius_m)
        if n >= m:  # agent k follows target k's DP path; agents k >= M stay at the start
            cells[:, :m] = dp.paths
        else:  # a feasible plan all the same: the DP paths of the N best-covered targets
            best_targets = np.argsort(-dp.best, axis=1, kind="stable")[:, :k]
            cells[:, :k] = np.take_along_axis(dp.paths, best_targets[:, :, None, None], axis=1)
        seeds = dp.paths
        bound[:] = dp.upper.sum(axis=1)
        use_dp = dp.certified & (n >= m) if method != "milp" else np.zeros(n_ep, dtype=bool)
    if method == "dp":
        for e in np.nonzero(~use_dp)[0]:
            status[e] = "not_certified"
    if progress is not None and use_dp.any() and method != "dp":
        progress(int(use_dp.sum()))
    if method == "auto" and n >= m and not use_dp.all():
        log.info("P1: %d of %d episodes lack the DP certificate; solving them by MILP",
                 int((~use_dp).sum()), n_ep)

    if method != "dp":
        for e in np.nonzero(~use_dp)[0]:
            sol = _solve_milp_episode(lattice, reach, targets[e], scenario, seeds[e], cells[e, :k],
                                      time_limit_s, warm_start, threads, milp_model)
            used[e], models[e], status[e], solve_wall_s[e] = "milp", sol["model"], sol["status"], sol["solve_wall_s"]
            if sol["cells"] is not None:
                f_milp = _score_cells(scenario, lattice, targets[e], sol["cells"])
                f_dp = _score_cells(scenario, lattice, targets[e], cells[e])
                if sol["status"] == "optimal" and f_milp != round(sol["objective"]):
                    raise RuntimeError(f"episode {e}: MILP objective {sol['objective']} but its "
                                       f"trajectories score {f_milp}; this is a bug")
                if f_milp >= f_dp:
                    cells[e] = sol["cells"]
            if np.isfinite(sol["bound"]):
                bound[e] = min(bound[e], sol["bound"])
            if progress is not None:
                progress(1)
    elif progress is not None:
        progress(n_ep)

    positions = lattice.positions_m(cells)
    f = score_trajectories(scenario, targets, positions)
    bound = np.maximum(bound, f)
    for ep in range(n_ep):
        if status[ep] != "optimal" and f[ep] >= bound[ep]:
            status[ep] = "optimal"  # the incumbent meets the bound: proven optimal anyway
    gap = (bound - f) / np.maximum(bound, 1.0)
    return OptimalResults(per_episode_f=f, trajectories_m=positions,
                          actions=_actions(lattice, cells), status=tuple(status),
                          method=tuple(used), milp_model=tuple(models), bound=bound, gap=gap, solve_s=solve_wall_s,
                          total_wall_s=time.perf_counter() - start_wall_s)


def solve_one(scenario: Scenario, episodes: Episodes, index: int = 0, **kwargs) -> OptimalResults:
    """P1 of episode ``index`` alone (same arguments as :func:`solve_episodes`)."""
    return solve_episodes(scenario, episodes[index], **kwargs)


def _solve_milp_episode(lattice, reach, targets_m, scenario, seed_paths, team_cells, time_limit_s,
                        warm_start, threads, milp_model) -> dict:
    """One episode by the MILP route: the path model first, the arc-flow model if needed."""
    from mav_sat.optimal.colgen import solve_paths
    from mav_sat.optimal.milp import ModelTooLarge, solve_milp

    start_wall_s = time.perf_counter()
    cover = coverage_masks(lattice, targets_m, scenario.detection_radius_m)
    n = scenario.n_agents
    start = team_cells if warm_start else None
    upper = None
    if milp_model == "paths":
        init = seed_paths if warm_start else np.zeros((0, *seed_paths.shape[1:]), dtype=np.int64)
        ps = solve_paths(lattice, reach, cover, n, init, time_limit_s=time_limit_s, threads=threads)
        if ps.status == "optimal" or ps.status == "time_limit":
            return {"model": "paths", "status": ps.status, "objective": ps.objective, "bound": ps.bound,
                    "cells": ps.cells, "solve_wall_s": ps.solve_wall_s}
        start, upper = ps.cells, ps.bound
        log.info("P1: path model left a gap (F %g, bound %g); arc-flow MILP next", ps.objective, ps.bound)
        if time_limit_s is not None:
            time_limit_s = max(0.01, time_limit_s - ps.solve_wall_s)
    try:
        sol = solve_milp(lattice, reach, cover, n, time_limit_s=time_limit_s, start_cells=start,
                         threads=threads, upper_bound=upper)
    except ModelTooLarge as exc:
        if milp_model == "arcs":
            raise
        log.warning("P1: %s; keeping the path model's incumbent %g and bound %g", exc, ps.objective, ps.bound)
        return {"model": "paths", "status": "gap", "objective": ps.objective, "bound": ps.bound,
                "cells": ps.cells, "solve_wall_s": time.perf_counter() - start_wall_s}
    bound = sol.bound if upper is None else min(sol.bound, upper)
    return {"model": "arcs", "status": sol.status, "objective": sol.objective, "bound": bound,
            "cells": sol.cells, "solve_wall_s": time.perf_counter() - start_wall_s}


def _actions(lattice: Lattice, cells: np.ndarray) -> np.ndarray:
    """Action index of every step of ``(..., T + 1, 2)`` cell paths: ``(..., T)``."""
    steps = np.diff(cells, axis=-2)  # (..., T, 2)
    match = np.all(steps[..., None, :] == lattice.moves, axis=-1)  # (..., T, A)
    if not match.any(axis=-1).all():  # pragma: no cover - every solver returns legal paths
        raise RuntimeError("a returned path has a step that is not an action")
    return np.argmax(match, axis=-1)


def _score_cells(scenario: Scenario, lattice: Lattice, targets_m: np.ndarray, cells: np.ndarray) -> int:
    return int(score_trajectories(scenario, targets_m[None], lattice.positions_m(cells)[None])[0])
