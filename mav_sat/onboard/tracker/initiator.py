"""Track initiation and M-of-N confirmation.

A measurement that no track claimed (and that lies outside every track's gate) starts a
*tentative* track at the measured position with zero velocity::

    x0 = [z_x, 0, z_y, 0]
    P0 = [[R_xx, 0,      R_xy, 0     ],
          [0,    sv^2,   0,    0     ],
          [R_xy, 0,      R_yy, 0     ],
          [0,    0,      0,    sv^2  ]]      sv = init_speed_std_m_s

Confirmation (M-of-N): every own scan in which the track was hit or expected visible
appends its outcome to a window of the last N; the track is confirmed once M of the window
are hits, and a tentative track is dropped once more than N - M of them are misses (it can
no longer be confirmed in that window).
"""

from __future__ import annotations

from collections import deque

import numpy as np
from filterpy.kalman import KalmanFilter
from numpy.typing import NDArray

from mav_sat.onboard.tracker.config import TrackerConfig
from mav_sat.onboard.tracker.models import DIM_X, DIM_Z, H
from mav_sat.onboard.tracker.track import TrackSource, TrackState

__all__ = ["inv_2x2", "new_filter", "initiate", "record_scan"]


def inv_2x2(S: NDArray[np.float64]) -> NDArray[np.float64]:
    """Closed-form inverse of a 2x2 matrix: ``[[d, -b], [-c, a]] / (a d - b c)``.

    Installed as the filter's ``inv`` (filterpy's documented hook for the innovation
    inverse); three times faster than ``np.linalg.inv`` on 2x2. A singular ``S`` raises
    ``np.linalg.LinAlgError`` like ``np.linalg.inv``.
    """
    a, b, c, d = S[0, 0], S[0, 1], S[1, 0], S[1, 1]
    det = a * d - b * c
    if not det > 0.0:
        raise np.linalg.LinAlgError(f"innovation covariance not positive definite (det {det})")
    return np.array([[d, -b], [-c, a]]) / det


def new_filter(x0: NDArray[np.float64], P0: NDArray[np.float64]) -> KalmanFilter:
    """A filterpy ``KalmanFilter`` for the constant-velocity model, at ``x0``, ``P0``."""
    kf = KalmanFilter(dim_x=DIM_X, dim_z=DIM_Z)
    kf.x = np.asarray(x0, dtype=np.float64).reshape(DIM_X, 1).copy()
    kf.P = np.asarray(P0, dtype=np.float64).copy()
    kf.H = np.array(H)
    kf.inv = inv_2x2
    return kf


def initiate(
    track_id: int,
    z: NDArray[np.float64],
    R: NDArray[np.float64],
    time_s: float,
    config: TrackerConfig,
    source: TrackSource,
    confirmed: bool,
) -> TrackState:
    """A new track from one area-frame point ``z`` with covariance ``R`` (module docstring).

    Args:
        source: ``"own"`` (its birth counts as the first hit of M-of-N) or ``"peer"``.
        confirmed: start confirmed (a peer's confirmed track).
    """
    sv2 = config.init_speed_std_m_s**2
    x0 = np.array([z[0], 0.0, z[1], 0.0])
    P0 = np.array(
        [
            [R[0, 0], 0.0, R[0, 1], 0.0],
            [0.0, sv2, 0.0, 0.0],
            [R[1, 0], 0.0, R[1, 1], 0.0],
            [0.0, 0.0, 0.0, sv2],
        ]
    )
    st = TrackState(
        id=track_id,
        kf=new_filter(x0, P0),
        born_s=time_s,
        last_update_s=time_s,
        source=source,
        confirmed=confirmed,
        history=deque(maxlen=config.confirm_n),
    )
    if source == "own":
        st.hits = 1
        st.detected = True
        record_scan(st, True, config)
    return st


def record_scan(st: TrackState, hit: bool, config: TrackerConfig) -> None:
    """Append one counted own scan to ``st``; confirm on M of the last N hits."""
    st.history.append(hit)
    if hit:
        st.consecutive_misses = 0
    else:
        st.consecutive_misses += 1
    if not st.confirmed and sum(st.history) >= config.confirm_m:
        st.confirmed = True
