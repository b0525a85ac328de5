"""The paper's agent state: own position and, per quadrant, targets and other agents.

For agent ``j`` at ``a_j`` (area frame, m) the state is 18 numbers::

    [x_j, y_j,  (n_tgt_q, mean_dist_tgt_q, n_agt_q, mean_dist_agt_q) for q in 0..3]

Quadrant of a point ``p`` seen from ``a_j``: with ``dx, dy = p - a_j``,
``q = (dx < 0) + 2 * (dy < 0)``; so q0 = (+x, +y), q1 = (-x, +y), q2 = (+x, -y),
q3 = (-x, -y), and a point at ``dx = 0`` or ``dy = 0`` falls on the non-negative side.
Targets count only when *known*: detected at this step (by any pursuer when the team shares
its detections, ``Scenario.share_detections``, else by agent ``j`` itself). An empty
quadrant's mean distance is ``empty_distance_m``. The state has the same size for any N, M.

:func:`agent_features` is the one definition, plain loops that numba compiles for the
training kernel; :func:`team_features` applies it to every agent. numpy only.
"""

from __future__ import annotations

import math

import numpy as np

from mav_sat._util.jit import njit

N_FEATURES = 18
#: Index of each feature, for readers of the state vector.
FEATURE_NAMES: tuple[str, ...] = ("x_m", "y_m") + tuple(
    f"q{q}_{name}" for q in range(4) for name in ("n_targets", "dist_targets_m", "n_agents", "dist_agents_m")
)
#: Which features are counts (tile width 1) and which are lengths (tile width in metres).
IS_COUNT = np.array([False, False] + [True, False, True, False] * 4)

#: Default encoding of an empty quadrant's mean distance (m): "nothing there".
DEFAULT_EMPTY_DISTANCE_M = 0.0


def _agent_features(
    j: int,
    agents_m: np.ndarray,
    targets_m: np.ndarray,
    known: np.ndarray,
    empty_distance_m: float,
    out: np.ndarray,
) -> None:
    ax = agents_m[j, 0]
    ay = agents_m[j, 1]
    out[0] = ax
    out[1] = ay
    for k in range(2, N_FEATURES):
        out[k] = 0.0
    for i in range(targets_m.shape[0]):
        if known[i]:
            dx = targets_m[i, 0] - ax
            dy = targets_m[i, 1] - ay
            q = (1 if dx < 0.0 else 0) + (2 if dy < 0.0 else 0)
            out[2 + 4 * q] += 1.0
            out[3 + 4 * q] += math.sqrt(dx * dx + dy * dy)
    for k in range(agents_m.shape[0]):
        if k != j:
            dx = agents_m[k, 0] - ax
            dy = agents_m[k, 1] - ay
            q = (1 if dx < 0.0 else 0) + (2 if dy < 0.0 else 0)
            out[4 + 4 * q] += 1.0
            out[5 + 4 * q] += math.sqrt(dx * dx + dy * dy)
    for q in range(4):
        for c in (2, 4):
            n = out[c + 4 * q]
            if n > 0.0:
                out[c + 1 + 4 * q] = out[c + 1 + 4 * q] / n
            else:
                out[c + 1 + 4 * q] = empty_distance_m


agent_features = njit(_agent_features)
"""Write agent ``j``'s 18 features into ``out`` (see module docstring)."""


def team_features(
    agents_m: np.ndarray,
    targets_m: np.ndarray,
    known: np.ndarray,
    empty_distance_m: float = DEFAULT_EMPTY_DISTANCE_M,
) -> np.ndarray:
    """Features of every agent: ``(N, 18)`` for agents ``(N, 2)``, targets ``(M, 2)`` and
    ``known`` ``(M,)`` bool (or ``(N, M)`` per-agent knowledge)."""
    agents = np.ascontiguousarray(agents_m, dtype=np.float64)
    targets = np.ascontiguousarray(targets_m, dtype=np.float64)
    kn = np.asarray(known, dtype=np.bool_)
    out = np.empty((agents.shape[0], N_FEATURES))
    for j in range(agents.shape[0]):
        kj = kn[j] if kn.ndim == 2 else kn
        _agent_features(j, agents, targets, kj, float(empty_distance_m), out[j])
    return out


def known_targets(det: np.ndarray, share_detections: bool) -> np.ndarray:
    """Which targets each agent knows, ``(N, M)`` bool, from the detection matrix ``(N, M)``."""
    if share_detections:
        return np.repeat(np.any(det, axis=0, keepdims=True), det.shape[0], axis=0)
    return det.copy()
