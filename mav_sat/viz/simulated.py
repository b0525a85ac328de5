"""Record the learning simulator's episodes and P1's trajectories the way a flight is recorded.

The same hooks as the sitl and the controllers (:meth:`Recorder.log_world_step`,
:meth:`Recorder.log_decision`) under another label (``sim/...``, ``p1/...``), on the same
timelines, so the simulator's greedy team, P1 and a flight of the same episode play side by
side in one recording.

Step ``k`` (0..T) of episode ``e``: ``step = global_step(e, k, T)``, ``sim_time = step * dt_s``;
the world at ``k`` (positions, detections, ``F_k`` for k >= 1, F so far), then each agent's
decision at the state of ``k`` (k < T), whose setpoint is its position at ``k + 1``. With a
policy, the Q-values are ``policy.q_values(j, s_j)`` at the simulator's state
``s = team_features(agents_k, targets_k, known_k)``, exactly the state the kernel used.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from mav_sat.learning.episodes import Episodes
from mav_sat.learning.features import known_targets, team_features
from mav_sat.learning.rewards import detection_matrix
from mav_sat.learning.scenario import Scenario
from mav_sat.viz.paths import global_step
from mav_sat.viz.recorder import Recorder

if TYPE_CHECKING:
    from mav_sat.optimal import OptimalResults
    from mav_sat.policy import Policy


def infer_actions(scenario: Scenario, positions_m: np.ndarray) -> np.ndarray:
    """Action indices ``(E, T, N)`` of lattice moves ``positions[t + 1] - positions[t]``
    (``-1`` where no action matches, which a legal trajectory never has)."""
    pos = np.asarray(positions_m, dtype=np.float64)
    moves = pos[:, 1:] - pos[:, :-1]  # (E, T, N, 2)
    d = np.linalg.norm(moves[..., None, :] - scenario.action_deltas_m, axis=-1)  # (E, T, N, A)
    act = np.argmin(d, axis=-1)
    return np.where(np.min(d, axis=-1) < 1e-6, act, -1)


def record_simulated_episodes(
    recorder: Recorder,
    scenario: Scenario,
    policy: Policy | None,
    episodes: Episodes,
    positions_m: np.ndarray,
    detections: np.ndarray | None = None,
    actions: np.ndarray | None = None,
    *,
    label: str = "sim",
    blueprint: bool = True,
) -> np.ndarray:
    """Record episodes of agent trajectories into ``recorder`` under ``label``.

    Args:
        policy: the :class:`~mav_sat.policy.Policy` that chose the moves (Q-values are
            logged), or None (P1: moves only).
        positions_m: ``(E, T + 1, N, 2)`` agent positions (``greedy_scores(..., record=True)``
            order; for P1's ``(E, N, T + 1, 2)`` use :func:`record_optimal_episodes`).
        detections: ``(E, T + 1, N, M)``; computed with :mod:`mav_sat.learning.rewards` when None.
        actions: ``(E, T, N)`` action indices; inferred from the moves when None.
        blueprint: send the layout (with every label recorded so far) at the start.

    Returns:
        ``(E,)`` the F logged for each episode (``sum_{k=1..T} F_k``).
    """
    sc = scenario
    traj = episodes.trajectories(sc)  # (E, T+1, M, 2)
    pos = np.asarray(positions_m, dtype=np.float64)
    e_n, t1 = traj.shape[0], traj.shape[1]
    if pos.shape[:2] != (e_n, t1) or pos.shape[-1] != 2:
        raise ValueError(f"positions_m must have shape (E={e_n}, T+1={t1}, N, 2), got {pos.shape}")
    n = pos.shape[2]
    det = (detection_matrix(pos, traj, sc.detection_radius_m) if detections is None
           else np.asarray(detections, dtype=bool))
    if det.shape != (e_n, t1, n, traj.shape[2]):
        raise ValueError(f"detections must have shape {(e_n, t1, n, traj.shape[2])}, got {det.shape}")
    act = infer_actions(sc, pos) if actions is None else np.asarray(actions, dtype=np.int64)
    names = sc.action_names
    recorder.log_scene(sc, label=label, blueprint=blueprint)
    horizon = t1 - 1
    f_out = np.zeros(e_n)
    for e in range(e_n):
        total = 0
        for k in range(t1):
            step = global_step(e, k, horizon)
            t_s = step * sc.dt_s
            f_k = None
            if k >= 1:
                f_k = int(det[e, k].any(axis=0).sum())
                total += f_k
            recorder.log_world_step(t_s, step, pos[e, k], traj[e, k], det[e, k], f_k, total, episode=e,
                                    detection_radius_m=sc.detection_radius_m, label=label)
            if k == horizon:
                break
            feats = None
            if policy is not None:
                known = known_targets(det[e, k], sc.share_detections)
                feats = team_features(pos[e, k], traj[e, k], known, policy.empty_distance_m,
                                      step=k if getattr(policy, "uses_step", False) else None)
            for j in range(n):
                a = int(act[e, k, j])
                q = policy.q_values(j, feats[j]) if policy is not None and feats is not None else None
                recorder.log_decision(j, t_s, step, pos[e, k, j], names[a] if a >= 0 else "?", q,
                                      pos[e, k + 1, j], action_index=a if a >= 0 else None, k=k + 1, label=label)
        f_out[e] = total
    return f_out


def record_greedy_episodes(recorder: Recorder, policy: Policy, episodes: Episodes, *, label: str = "sim",
                           blueprint: bool = True, max_episodes: int | None = None) -> np.ndarray:
    """Fly ``policy``'s greedy team in the simulator on ``episodes`` (the first
    ``max_episodes`` of them) and record it; returns their F."""
    from mav_sat.learning.training import greedy_scores

    if max_episodes is not None:
        episodes = episodes[: max(0, int(max_episodes))]
    sc = policy.scenario
    traj = episodes.trajectories(sc)
    f, pos, act, det = greedy_scores(sc, policy.coder, policy.weights, traj, policy.empty_distance_m, record=True)
    logged = record_simulated_episodes(recorder, sc, policy, episodes, pos, det, act, label=label,
                                       blueprint=blueprint)
    if not np.array_equal(logged, f):
        raise RuntimeError(f"recorded F {logged} differs from the simulator's {f}; this is a bug")
    return f


def record_optimal_episodes(recorder: Recorder, scenario: Scenario, episodes: Episodes,
                            results: OptimalResults | None = None, *, label: str = "p1", blueprint: bool = True,
                            max_episodes: int | None = None, **solve_kwargs: Any) -> Any:
    """Record P1's trajectories of ``episodes`` (the first ``max_episodes``), solving them with
    ``mav_sat.optimal.solve_episodes(scenario, episodes, **solve_kwargs)`` unless ``results``
    (for all of ``episodes``) is given; returns the results used (None if nothing recorded)."""
    k = len(episodes) if max_episodes is None else min(len(episodes), max(0, int(max_episodes)))
    if k == 0:
        return results
    if results is None:
        from mav_sat.optimal import solve_episodes

        results = solve_episodes(scenario, episodes[:k], **solve_kwargs)
    traj = np.asarray(results.trajectories_m)[:k]
    pos = np.moveaxis(traj, 1, 2)  # (E, N, T+1, 2) -> (E, T+1, N, 2)
    record_simulated_episodes(recorder, scenario, None, episodes[:k], pos, label=label, blueprint=blueprint)
    return results


def record_truth_jsonl(recorder: Recorder, truth_path: str | Path, *, label: str = "",
                       blueprint: bool = True) -> dict[int, int]:
    """Replay a sitl ground-truth file (``--truth``, JSON lines, ``docs/sitl.md``) as the
    flight's world steps (:meth:`Recorder.log_truth_record` per line): what the live sitl hook
    logs, for a flight recorded without it.

    Returns:
        ``{episode: F}`` from the ``episode`` lines.
    """
    totals: dict[int, int] = {}
    with open(truth_path, encoding="utf-8") as fh:
        lines = fh.read().splitlines()
    for n, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            obj = json.loads(line)
        except json.JSONDecodeError:
            if n == len(lines):  # a sitl killed mid-write leaves a partial last line
                break
            raise ValueError(f"{truth_path}: line {n} is not JSON") from None
        recorder.log_truth_record(obj, label=label, blueprint=blueprint)
        if obj.get("type") == "episode":
            totals[int(obj["episode"])] = int(obj["F"])
    return totals
