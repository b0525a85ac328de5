"""Detections and the two rewards of the paper: global G and difference D.

At step ``t`` pursuer ``j`` detects target ``i`` when ``|a_j - x_i| <= R0`` (area frame, m).
Target ``i`` is detected, ``N_t^i = 1``, when at least one pursuer detects it. Then

* ``G_t = sum_i N_t^i``, the number of targets detected (the same for every agent);
* ``D_t^j = G_t - G_t^{(-j)}``, where ``G_t^{(-j)}`` removes agent ``j``'s detections: the
  number of targets that agent ``j`` alone detects;
* the objective is ``F = sum_t G_t`` over ``t = 1..T``.

These functions are the single definition of scoring used by the learning simulator, the
optimum planner and the sitl's ground truth. numpy only.
"""

from __future__ import annotations

from typing import Literal, get_args

import numpy as np

#: The team reward (G: global) or each agent's difference reward (D).
Reward = Literal["G", "D"]
REWARDS: tuple[Reward, ...] = get_args(Reward)


def detection_matrix(agents_m: np.ndarray, targets_m: np.ndarray, radius_m: float) -> np.ndarray:
    """``det[..., j, i]`` is True when agent ``j`` is within ``radius_m`` of target ``i``.

    Args:
        agents_m: ``(..., N, 2)`` pursuer positions.
        targets_m: ``(..., M, 2)`` target positions.
    """
    a = np.asarray(agents_m, dtype=np.float64)[..., :, None, :]
    x = np.asarray(targets_m, dtype=np.float64)[..., None, :, :]
    d2 = np.sum((a - x) ** 2, axis=-1)
    return d2 <= radius_m * radius_m


def global_reward(det: np.ndarray) -> np.ndarray:
    """``G = sum_i any_j det[j, i]``: shape ``det.shape[:-2]``."""
    return np.sum(np.any(det, axis=-2), axis=-1)


def difference_rewards(det: np.ndarray) -> np.ndarray:
    """``D^j = G - G^{(-j)}``, the targets agent ``j`` alone detects: shape ``det.shape[:-1]``."""
    count = np.sum(det, axis=-2, keepdims=True)  # detectors per target
    return np.sum(det & (count == 1), axis=-1)


def agent_rewards(det: np.ndarray, reward: Reward) -> np.ndarray:
    """Per-agent rewards ``(..., N)`` for ``reward`` in ``{"G", "D"}``."""
    if reward == "G":
        g = global_reward(det)
        return np.repeat(g[..., None], det.shape[-2], axis=-1)
    if reward == "D":
        return difference_rewards(det)
    raise ValueError(f"reward must be 'G' or 'D', got {reward!r}")

