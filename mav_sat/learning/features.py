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
training kernel; :func:`team_features` applies it to every agent.

Feature sets (recorded in a policy's metadata, ``features.set``): ``paper`` is the 18 numbers
above; ``paper+step`` appends a 19th, the step index ``t`` of the state (0 at the
start, ``t`` after ``t`` moves), which a controller knows from its episode clock (decision
``k`` sees the state of step ``k - 1``). The tile coder says which one a policy uses
(``TileCoderConfig.step_width``). numpy only.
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

#: The feature sets: name -> number of features (see module docstring).
FEATURE_SETS: dict[str, int] = {"paper": N_FEATURES, "paper+step": N_FEATURES + 1}


def feature_count(with_step: bool) -> int:
    """Numbers in the state: 18, or 19 with the step feature."""
    return N_FEATURES + (1 if with_step else 0)


def feature_set_name(n_features: int) -> str:
    """The name of the feature set of ``n_features`` numbers (ValueError if none)."""
    for name, n in FEATURE_SETS.items():
        if n == n_features:
            return name
    raise ValueError(f"no feature set has {n_features} features (known: {FEATURE_SETS})")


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
    step: int | None = None,
) -> np.ndarray:
    """Features of every agent: ``(N, 18)`` for agents ``(N, 2)``, targets ``(M, 2)`` and
    ``known`` ``(M,)`` bool (or ``(N, M)`` per-agent knowledge); ``(N, 19)`` with ``step`` (the
    ``paper+step`` set: the step index of the state as the 19th number)."""
    agents = np.ascontiguousarray(agents_m, dtype=np.float64)
    targets = np.ascontiguousarray(targets_m, dtype=np.float64)
    kn = np.asarray(known, dtype=np.bool_)
    out = np.empty((agents.shape[0], feature_count(step is not None)))
    for j in range(agents.shape[0]):
        kj = kn[j] if kn.ndim == 2 else kn
        _agent_features(j, agents, targets, kj, float(empty_distance_m), out[j])
    if step is not None:
        out[:, N_FEATURES] = float(step)
    return out


def known_targets(det: np.ndarray, share_detections: bool) -> np.ndarray:
    """Which targets each agent knows, ``(N, M)`` bool, from the detection matrix ``(N, M)``."""
    if share_detections:
        return np.repeat(np.any(det, axis=0, keepdims=True), det.shape[0], axis=0)
    return det.copy()
