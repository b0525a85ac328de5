"""Measurement update: filterpy's linear Kalman update, and fusing several point
measurements of one track into one.

The update is ``filterpy.kalman.KalmanFilter.update`` with ``H`` the position measurement::

    y = z - H x
    S = H P H^T + R
    K = P H^T S^-1
    x = x + K y
    P = (I - K H) P (I - K H)^T + K R K^T          (Joseph form, as filterpy computes it)

Several independent measurements ``(z_i, R_i)`` of the same track (e.g. one from each
peer in one call) are first fused in information form and applied as one update::

    R_f = (sum_i R_i^-1)^-1
    z_f = R_f sum_i R_i^-1 z_i

which, for a common ``H``, gives exactly the posterior of the sequential updates at the
cost of one.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from mav_sat.onboard.tracker.models import H
from mav_sat.onboard.tracker.track import TrackState

__all__ = ["fuse_measurements", "update_track"]

FloatArray = NDArray[np.float64]


def fuse_measurements(z: FloatArray, R: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Information-form fusion of ``(k, 2)`` points ``z`` with ``(k, 2, 2)`` covariances.

    Plain float arithmetic on the 2x2 blocks: a handful of points is ten times faster than
    batched ``np.linalg.inv``.
    """
    if z.shape[0] == 1:
        return z[0], R[0]
    # Y = sum R_i^-1 ; y = sum R_i^-1 z_i   (information matrix and vector)
    Y00 = Y01 = Y11 = y0 = y1 = 0.0
    for (zx, zy), ((a, b), (c, d)) in zip(z.tolist(), R.tolist(), strict=True):
        s = 0.5 * (b + c)  # R is symmetric up to rounding
        det = a * d - s * s
        i00, i01, i11 = d / det, -s / det, a / det
        Y00 += i00
        Y01 += i01
        Y11 += i11
        y0 += i00 * zx + i01 * zy
        y1 += i01 * zx + i11 * zy
    # R_f = Y^-1 ; z_f = R_f y
    det = Y00 * Y11 - Y01 * Y01
    f00, f01, f11 = Y11 / det, -Y01 / det, Y00 / det
    z_f = np.array([f00 * y0 + f01 * y1, f01 * y0 + f11 * y1])
    R_f = np.array([[f00, f01], [f01, f11]])
    return z_f, R_f


def update_track(st: TrackState, z: FloatArray, R: FloatArray, time_s: float) -> None:
    """Kalman update of ``st`` with one area-frame point ``z`` (covariance ``R``)."""
    # y = z - H x ; S = H P H^T + R ; K = P H^T S^-1 ; x = x + K y ;
    # P = (I - K H) P (I - K H)^T + K R K^T
    st.kf.update(z, R=R, H=H)
    st.last_update_s = time_s
