"""Potential-based reward shaping for training (the ``scaled`` method's), both forms.

During training only, agent ``j``'s reward may carry ``gamma Phi_j(s') - Phi_j(s)`` with::

    Phi_j(s) = -per_m * min_i |a_j - x_i|     over the targets i that no *other* agent detects
                                              (count_i - det[j, i] == 0); 0 if there is none

(area frame, m; ``x_i`` the true target positions, which the policy never sees: its state is
the paper's). The potential pulls each agent towards the nearest target not already covered by
a team-mate, a dense signal where the difference reward is zero until a detection.

:func:`_potential` is the loop the training kernel inlines; :func:`potential` is the numpy
form the plain reference uses; tests hold the kernel and the reference equal. numpy only.
"""

from __future__ import annotations

import math

import numpy as np


def _potential(j: int, pos: np.ndarray, targets: np.ndarray, det: np.ndarray, counts: np.ndarray,
               per_m: float) -> float:
    """``Phi_j`` of agent ``j`` from positions ``pos (N, 2)``, ``targets (M, 2)``, detections
    ``det (N, M)`` and detectors per target ``counts (M,)``."""
    best = np.inf
    for i in range(targets.shape[0]):
        if counts[i] - (1 if det[j, i] else 0) == 0:
            dx = pos[j, 0] - targets[i, 0]
            dy = pos[j, 1] - targets[i, 1]
            d = math.sqrt(dx * dx + dy * dy)
            if d < best:
                best = d
    return 0.0 if best == np.inf else -per_m * best


def potential(agents: np.ndarray, targets: np.ndarray, det: np.ndarray, per_m: float) -> np.ndarray:
    """``Phi_j`` of every agent, ``(N,)``: the same definition as :func:`_potential`."""
    others = det.sum(axis=0)[None, :] - det  # (N, M): detectors of target i other than j
    dist = np.sqrt(((agents[:, None, :] - targets[None, :, :]) ** 2).sum(axis=-1))
    d = np.where(others == 0, dist, np.inf).min(axis=1)
    return np.where(np.isfinite(d), -per_m * d, 0.0)
