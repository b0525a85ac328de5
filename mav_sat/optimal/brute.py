"""A brute-force P1 for tiny instances: the reference the fast methods are tested against.

It shares no code with the lattice, DP or MILP: it enumerates every legal single-agent
trajectory in area-frame metres straight from ``scenario.action_deltas_m`` (a move leaving
``[0, area_x_m] x [0, area_y_m]`` is dropped), scores each with
:func:`mav_sat.learning.rewards.detection_matrix`, and tries every multiset of ``N`` trajectories.
Agents only interact through ``N_t^i = any agent detects i``, so a trajectory matters only
through its set of detected ``(t, i)``; the search runs over the distinct sets. numpy only.
"""

from __future__ import annotations

import itertools

import numpy as np

from mav_sat.learning.rewards import detection_matrix
from mav_sat.learning.scenario import Scenario

MAX_PATHS = 500_000


def brute_force_one(scenario: Scenario, targets_m: np.ndarray) -> tuple[int, np.ndarray]:
    """Exact P1 of one episode by enumeration.

    Args:
        targets_m: ``(T + 1, M, 2)`` target positions at steps ``0..T`` (area frame, m).

    Returns:
        ``(F, positions_m)`` with ``positions_m`` of shape ``(N, T + 1, 2)``.

    Raises:
        ValueError: if the instance has more than :data:`MAX_PATHS` single-agent trajectories.
    """
    deltas = scenario.action_deltas_m
    paths = np.array([[scenario.agent_start_m]], dtype=np.float64)  # (P, t + 1, 2)
    for _ in range(scenario.horizon_steps):
        nxt = paths[:, -1, None, :] + deltas[None]  # (P, A, 2)
        ok = ((nxt[..., 0] >= 0) & (nxt[..., 0] <= scenario.area_x_m)
              & (nxt[..., 1] >= 0) & (nxt[..., 1] <= scenario.area_y_m))
        p_idx, a_idx = np.nonzero(ok)
        if len(p_idx) > MAX_PATHS:
            raise ValueError(f"brute force: more than {MAX_PATHS} trajectories; use a tinier instance")
        paths = np.concatenate([paths[p_idx], nxt[p_idx, a_idx][:, None]], axis=1)
    # det[p, t, i] for t = 1..T: this trajectory alone detects target i at step t
    det = detection_matrix(paths[:, 1:, None, :], np.asarray(targets_m)[None, 1:], scenario.detection_radius_m)
    det = det[:, :, 0, :].reshape(len(paths), -1)
    masks, first = np.unique(det, axis=0, return_index=True)
    best_f, best_combo = -1, None
    for combo in itertools.combinations_with_replacement(range(len(masks)), scenario.n_agents):
        f = int(np.any(masks[list(combo)], axis=0).sum())
        if f > best_f:
            best_f, best_combo = f, combo
    assert best_combo is not None
    return best_f, paths[first[list(best_combo)]]
