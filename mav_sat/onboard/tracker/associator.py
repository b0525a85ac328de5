"""Data association: Mahalanobis chi-square gating + global nearest neighbour (GNN).

For track ``i`` (predicted ``x_i``, ``P_i``) and point measurement ``j`` (``z_j``, ``R_j``)::

    y_ij  = z_j - H x_i                    innovation
    S_ij  = H P_i H^T + R_j                innovation covariance
    d2_ij = y_ij^T S_ij^-1 y_ij            squared Mahalanobis distance
    gated: d2_ij <= chi2_2^-1(P_G)
    cost_ij = d2_ij + ln det S_ij          (negative log-likelihood up to a constant)

GNN picks the one-to-one assignment of measurements to tracks that first maximises the
number of gated pairs and then minimises the summed cost (``scipy.optimize.
linear_sum_assignment`` on the cost matrix with a large finite cost outside the gate;
pairs at that cost are then discarded). With ``groups`` (one group per source, e.g. per
peer) the assignment is solved per group: a track takes at most one measurement from each
group, all gated against the same prior. Vectorised with closed-form 2x2 inverses, so a
handful of tracks and returns costs tens of microseconds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment

__all__ = ["Association", "mahalanobis_d2", "gnn_associate"]

FloatArray = NDArray[np.float64]
_OUTSIDE = 1e9


@dataclass(frozen=True)
class Association:
    """Result of :func:`gnn_associate`.

    Attributes:
        pairs: ``(n, 2)`` int array of ``(track_index, measurement_index)``.
        unassigned_tracks: track indices with no measurement.
        unassigned_measurements: measurement indices with no track.
        in_gate: ``(T, M)`` bool, measurement ``j`` inside track ``i``'s gate.
        d2: ``(T, M)`` squared Mahalanobis distances.
    """

    pairs: NDArray[np.int64]
    unassigned_tracks: NDArray[np.int64]
    unassigned_measurements: NDArray[np.int64]
    in_gate: NDArray[np.bool_]
    d2: FloatArray


def mahalanobis_d2(
    z_pred: FloatArray, S_pred: FloatArray, z: FloatArray, R: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Squared Mahalanobis distances and ``ln det S`` for every track/measurement pair.

    Args:
        z_pred: ``(T, 2)`` predicted measurements ``H x_i``.
        S_pred: ``(T, 2, 2)`` ``H P_i H^T``.
        z: ``(M, 2)`` measurements; R: ``(M, 2, 2)`` their covariances.

    Returns:
        ``(d2 (T, M), logdet (T, M))``; a pair whose ``S`` is not positive definite gets
        ``d2 = inf``.
    """
    # y = z - H x
    y0 = z[None, :, 0] - z_pred[:, None, 0]
    y1 = z[None, :, 1] - z_pred[:, None, 1]
    # S = H P H^T + R
    a = S_pred[:, None, 0, 0] + R[None, :, 0, 0]
    b = S_pred[:, None, 0, 1] + R[None, :, 0, 1]
    c = S_pred[:, None, 1, 0] + R[None, :, 1, 0]
    d = S_pred[:, None, 1, 1] + R[None, :, 1, 1]
    det = a * d - b * c
    if (det > 0).all():
        # d2 = y^T S^-1 y with S^-1 = [[d, -b], [-c, a]] / det
        d2 = (d * y0 * y0 - (b + c) * y0 * y1 + a * y1 * y1) / det
        return d2, np.log(det)
    ok = det > 0
    safe = np.where(ok, det, 1.0)
    d2 = np.where(ok, (d * y0 * y0 - (b + c) * y0 * y1 + a * y1 * y1) / safe, np.inf)
    return d2, np.where(ok, np.log(safe), 0.0)


def gnn_associate(
    z_pred: FloatArray,
    S_pred: FloatArray,
    z: FloatArray,
    R: FloatArray,
    gate_d2: float,
    groups: NDArray[np.int64] | None = None,
) -> Association:
    """Gate every pair, then solve the GNN assignment (module docstring).

    Args:
        groups: optional ``(M,)`` group label per measurement; one assignment per group.
    """
    n_t, n_m = z_pred.shape[0], z.shape[0]
    if n_t == 0 or n_m == 0:
        return Association(
            pairs=np.zeros((0, 2), dtype=np.int64),
            unassigned_tracks=np.arange(n_t, dtype=np.int64),
            unassigned_measurements=np.arange(n_m, dtype=np.int64),
            in_gate=np.zeros((n_t, n_m), dtype=bool),
            d2=np.full((n_t, n_m), np.inf),
        )
    d2, logdet = mahalanobis_d2(z_pred, S_pred, z, R)
    in_gate = d2 <= gate_d2
    g_rows, g_cols = np.nonzero(in_gate)
    r_list, c_list = g_rows.tolist(), g_cols.tolist()
    g_list = None if groups is None else groups.tolist()
    # a track may take one measurement per group: it is "used" per (track, group)
    keys = r_list if g_list is None else [(r, g_list[c]) for r, c in zip(r_list, c_list, strict=True)]
    if not (len(set(keys)) == len(keys) and len(set(c_list)) == len(c_list)):
        # Ambiguous gating: solve the assignment (per group). Otherwise every gated track
        # has one gated measurement (per group) and vice versa, and the GNN solution is
        # every gated pair.
        if g_list is None:
            rows, cols = _assign(in_gate, d2, logdet)
        else:
            by_group: dict[int, list[int]] = {}
            for j, g in enumerate(g_list):
                by_group.setdefault(g, []).append(j)
            rr, cc = [], []
            for members in by_group.values():
                r, c = _assign(in_gate[:, members], d2[:, members], logdet[:, members])
                rr.append(r)
                cc.append(np.asarray(members, dtype=np.int64)[c])
            rows, cols = np.concatenate(rr), np.concatenate(cc)
        r_list, c_list = rows.tolist(), cols.tolist()
    taken_t, taken_m = set(r_list), set(c_list)
    return Association(
        pairs=np.array(list(zip(r_list, c_list, strict=True)), dtype=np.int64).reshape(-1, 2),
        unassigned_tracks=np.array([i for i in range(n_t) if i not in taken_t], dtype=np.int64),
        unassigned_measurements=np.array([j for j in range(n_m) if j not in taken_m], dtype=np.int64),
        in_gate=in_gate,
        d2=d2,
    )


def _assign(
    in_gate: NDArray[np.bool_], d2: FloatArray, logdet: FloatArray
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """GNN on one gate matrix: (track indices, measurement indices) of the chosen pairs."""
    cost = np.where(in_gate, d2 + logdet, _OUTSIDE)
    rows, cols = linear_sum_assignment(cost)
    ok = in_gate[rows, cols]
    return rows[ok], cols[ok]
