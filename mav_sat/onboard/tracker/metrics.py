"""Tracking metrics: OSPA, GOSPA and position RMSE (area frame, metres).

* OSPA (Schuhmacher, Vo, Vo, "A consistent metric for performance evaluation of
  multi-object filters", IEEE TSP 2008), order ``p``, cut-off ``c``, for sets ``X`` (m
  points) and ``Y`` (n points), ``m <= n`` (swap otherwise)::

      d_c(x, y) = min(c, |x - y|)
      OSPA = ( (min_pi sum_i d_c(x_i, y_pi(i))^p + c^p (n - m)) / n ) ^ (1/p)

  0 when both sets are empty, ``c`` when exactly one is.
* GOSPA with ``alpha = 2`` (Rahmathullah, Garcia-Fernandez, Svensson, FUSION 2017)::

      GOSPA = ( min_assignments sum_assigned |x - y|^p + c^p / 2 (n_missed + n_false) ) ^ (1/p)

  where a pair farther than ``c`` apart counts as one missed target and one false track.
  Not normalised by the set sizes, so it separates localisation error from cardinality
  errors (:class:`Gospa`).
* :func:`position_rmse`: root mean square Euclidean error over matched pairs.

The optimal assignment is ``scipy.optimize.linear_sum_assignment``. Imports numpy and
scipy only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import linear_sum_assignment

__all__ = ["ospa", "gospa", "Gospa", "position_rmse"]


def _points(a: ArrayLike) -> NDArray[np.float64]:
    p = np.asarray(a, dtype=np.float64)
    if p.size == 0:
        return np.zeros((0, 2))
    if p.ndim != 2:
        raise ValueError(f"expected a (K, D) array of points, got shape {p.shape}")
    return p


def _check(cutoff_m: float, p: float) -> None:
    if not (np.isfinite(cutoff_m) and cutoff_m > 0):
        raise ValueError(f"cutoff_m must be a finite number > 0, got {cutoff_m!r}")
    if not (np.isfinite(p) and p >= 1):
        raise ValueError(f"order p must be a finite number >= 1, got {p!r}")


def _distances(X: NDArray[np.float64], Y: NDArray[np.float64]) -> NDArray[np.float64]:
    if X.shape[1] != Y.shape[1]:
        raise ValueError(f"point dimensions differ: {X.shape[1]} and {Y.shape[1]}")
    return np.linalg.norm(X[:, None, :] - Y[None, :, :], axis=-1)


def ospa(estimates: ArrayLike, truths: ArrayLike, cutoff_m: float = 5.0, p: float = 2.0) -> float:
    """OSPA distance between two point sets (m); see the module docstring.

    Args:
        estimates: ``(m, D)`` estimated positions (``(0,)`` or ``[]`` for none).
        truths: ``(n, D)`` true positions.
        cutoff_m: ``c``, the cost of a missed or false target (m).
        p: order.
    """
    _check(cutoff_m, p)
    X, Y = _points(estimates), _points(truths)
    m, n = X.shape[0], Y.shape[0]
    if m == 0 and n == 0:
        return 0.0
    if m == 0 or n == 0:
        return float(cutoff_m)
    if m > n:
        X, Y, m, n = Y, X, n, m
    cost = np.minimum(_distances(X, Y), cutoff_m) ** p
    rows, cols = linear_sum_assignment(cost)
    total = cost[rows, cols].sum() + cutoff_m**p * (n - m)
    return float((total / n) ** (1.0 / p))


@dataclass(frozen=True)
class Gospa:
    """GOSPA (alpha = 2) and its parts (all in m^p except ``distance`` in m).

    Attributes:
        distance: the GOSPA metric (m).
        localisation: sum of ``|x - y|^p`` over assigned pairs closer than ``c``.
        missed: number of true targets without an estimate (within ``c``).
        false: number of estimates without a true target (within ``c``).
    """

    distance: float
    localisation: float
    missed: int
    false: int


def gospa(estimates: ArrayLike, truths: ArrayLike, cutoff_m: float = 5.0, p: float = 2.0) -> Gospa:
    """GOSPA with ``alpha = 2`` between estimates and truths; see the module docstring."""
    _check(cutoff_m, p)
    X, Y = _points(estimates), _points(truths)
    m, n = X.shape[0], Y.shape[0]
    loc = 0.0
    n_pairs = 0
    if m and n:
        d = _distances(X, Y)
        cost = np.minimum(d, cutoff_m) ** p
        rows, cols = linear_sum_assignment(cost)
        close = d[rows, cols] < cutoff_m
        loc = float((d[rows, cols][close] ** p).sum())
        n_pairs = int(close.sum())
    missed, false = n - n_pairs, m - n_pairs
    total = loc + 0.5 * cutoff_m**p * (missed + false)
    return Gospa(float(total ** (1.0 / p)), loc, missed, false)


def position_rmse(estimates: ArrayLike, truths: ArrayLike) -> float:
    """``sqrt(mean_k |est_k - truth_k|^2)`` over matched rows of two ``(K, D)`` arrays (m).

    NaN for ``K = 0``.
    """
    E, T = _points(estimates), _points(truths)
    if E.shape != T.shape:
        raise ValueError(f"estimates {E.shape} and truths {T.shape} must be matched row by row")
    if E.shape[0] == 0:
        return float("nan")
    return float(np.sqrt(np.mean(np.sum((E - T) ** 2, axis=1))))
