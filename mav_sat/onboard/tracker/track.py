"""Tracks: the public, read-only :class:`Track` snapshot and the tracker's live state.

A :class:`Track` is what the tracker hands out: a frozen copy, safe to keep across steps.
The live :class:`TrackState` holds the filterpy ``KalmanFilter`` (``kf.x``, ``kf.P``) and
the bookkeeping of confirmation and deletion; only the tracker package touches it.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from filterpy.kalman import KalmanFilter
from numpy.typing import NDArray

from mav_sat.onboard.tracker.models import IX_POS, IX_VEL

__all__ = ["Track", "TrackSource", "TrackState"]

#: What created a track: own returns, or a peer's shared point.
TrackSource = Literal["own", "peer"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Track:
    """One target estimate at ``time_s``, area frame (x East, y North).

    Attributes:
        id: stable integer id, never reused within a :class:`~mav_sat.onboard.tracker.Tracker`.
        x: state ``[x_m, vx_m_s, y_m, vy_m_s]``, shape ``(4,)``, read-only.
        P: state covariance, shape ``(4, 4)``, read-only.
        confirmed: passed M-of-N (or was born from a peer's confirmed track).
        time_s: time of the estimate (s, the caller's clock).
        born_s: time the track was created (s).
        last_update_s: last time a return or a peer's point updated it (s).
        hits: number of own-sensor updates.
        consecutive_misses: own scans in a row it was expected visible but not updated.
        detected: updated by an own return at ``time_s`` (in the scan at the tracker's
            current time; cleared as soon as time moves on without one).
        source: what created it: ``"own"`` (own returns) or ``"peer"`` (a peer's point).
    """

    id: int
    x: FloatArray
    P: FloatArray
    confirmed: bool
    time_s: float
    born_s: float
    last_update_s: float
    hits: int
    consecutive_misses: int
    detected: bool
    source: TrackSource

    @property
    def pos_area(self) -> FloatArray:
        """``(x_m, y_m)``."""
        return self.x[list(IX_POS)]

    @property
    def vel_area(self) -> FloatArray:
        """``(vx_m_s, vy_m_s)``."""
        return self.x[list(IX_VEL)]

    @property
    def pos_cov(self) -> FloatArray:
        """2x2 position covariance (m^2)."""
        return self.P[np.ix_(IX_POS, IX_POS)]

    @property
    def vel_cov(self) -> FloatArray:
        """2x2 velocity covariance (m^2/s^2)."""
        return self.P[np.ix_(IX_VEL, IX_VEL)]

    @property
    def pos_std_m(self) -> float:
        """Largest position std (m): square root of the largest eigenvalue of ``pos_cov``."""
        return float(np.sqrt(max_eig_2x2(self.P[0, 0], self.P[0, 2], self.P[2, 2])))


def max_eig_2x2(a: float, b: float, d: float) -> float:
    """Largest eigenvalue of the symmetric matrix ``[[a, b], [b, d]]``."""
    h = 0.5 * (a - d)
    return 0.5 * (a + d) + float(np.sqrt(h * h + b * b))


@dataclass
class TrackState:
    """Live track: the filter plus confirmation/deletion bookkeeping.

    ``history`` holds the last ``confirm_n`` scan outcomes (True = hit) that count for
    M-of-N: scans where the track was hit or expected visible.
    """

    id: int
    kf: KalmanFilter
    born_s: float
    last_update_s: float
    source: TrackSource
    confirmed: bool = False
    hits: int = 0
    consecutive_misses: int = 0
    detected: bool = False
    history: deque[bool] = field(default_factory=deque)

    def snapshot(self, time_s: float) -> Track:
        x = self.kf.x.reshape(-1).copy()
        P = self.kf.P.copy()
        x.setflags(write=False)
        P.setflags(write=False)
        return Track(
            id=self.id,
            x=x,
            P=P,
            confirmed=self.confirmed,
            time_s=time_s,
            born_s=self.born_s,
            last_update_s=self.last_update_s,
            hits=self.hits,
            consecutive_misses=self.consecutive_misses,
            detected=self.detected,
            source=self.source,
        )
