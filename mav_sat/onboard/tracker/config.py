"""``TrackerConfig``: every number the tracker uses, documented once.

Defaults are tuned for the paper's scenario: R0 = 5 m omnidirectional ranging, range noise
0.5 m, 72 sectors of 5 deg, about 10 % dropouts, a few false returns, targets flying
straight at 1 m/s and stopping at their POI, one scan per 1 s step.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from mav_sat._util.validate import requirement
from mav_sat.onboard.ranging import sector_sigma_bearing_rad

if TYPE_CHECKING:
    from mav_sat.learning.scenario import Scenario

__all__ = ["TrackerConfig"]


@dataclass(frozen=True)
class TrackerConfig:
    """Tracker parameters (units in the names; area frame, x East, y North).

    Attributes:
        sensor_range_m: ``R0``: the sensor reports nothing farther. A track predicted
            within ``sensor_range_m - visibility_margin_m`` of the own position is
            expected to be seen; a scan that does not update it counts as a miss.
        sigma_range_m: range noise std of one return (m).
        sigma_bearing_rad: bearing noise std of one return (rad). Default: the 5 deg sector
            quantisation as an equivalent Gaussian, ``5 deg / sqrt(12)`` (1.44 deg).
        accel_psd_m2_s3: ``q``, spectral density of the continuous white-noise acceleration
            of the constant-velocity model, per axis (m^2/s^3):
            ``Q = q [[dt^3/3, dt^2/2], [dt^2/2, dt]]`` per axis. The targets' only
            manoeuvre is the stop at their POI (1 m/s lost within a step). The default is
            the value of lowest position RMSE on the paper's lines (docs/deploy.md, section 5).
        init_speed_std_m_s: std of each velocity component of a new track (m/s); the
            velocity starts at 0. ``0.7`` covers a 1 m/s target in any direction (one
            axis of a 1 m/s speed has std ``1/sqrt(2)``).
        gate_probability: probability that a true return falls in a track's gate,
            ``P_G``; the gate is ``d^2 = y^T S^-1 y <= chi2_2^-1(P_G)``.
        confirm_m, confirm_n: M-of-N confirmation (counted in scans: see
            :meth:`from_scenario` for scan rates above 2 Hz): a tentative track is confirmed when
            ``confirm_m`` of its last ``confirm_n`` scans (its birth included, only scans
            where it was expected visible or was hit) updated it; it is deleted as soon
            as more than ``confirm_n - confirm_m`` of those are misses.
        max_misses: ``K``: a confirmed track is deleted after this many consecutive scans
            in which it was expected visible but not updated. With 10 % dropouts three
            misses in a row happen by chance once in 1000 scans.
        visibility_margin_m: a track predicted this close to R0 is not expected to be
            seen (its true position may be just outside), so a scan cannot count a miss
            against it (m).
        max_position_std_m: a track whose position covariance's largest std exceeds
            this is deleted (m): it no longer says where the target is.
        max_coast_s: a track not updated (by own returns or by peers' points) for this
            long is deleted (s).
        peer_covariance_scale: factor applied to peers' point covariances before fusion:
            peers report filtered estimates that are correlated over time, which the KF
            would otherwise treat as independent measurements (> 1 deflates their weight).
        max_tracks: at most this many tracks live at once; births beyond it are dropped
            (bounds the decision latency).
        max_returns: at most this many returns per scan are used (72 sectors on the wire).
        time_tolerance_s: a step may be at most this much earlier than the previous one
            (clock jitter); earlier raises ``ValueError``.
    """

    sensor_range_m: float = 5.0
    sigma_range_m: float = 0.5
    sigma_bearing_rad: float = sector_sigma_bearing_rad(5.0)
    accel_psd_m2_s3: float = 0.05
    init_speed_std_m_s: float = 0.7
    gate_probability: float = 0.99
    confirm_m: int = 3
    confirm_n: int = 4
    max_misses: int = 3
    visibility_margin_m: float = 0.5
    max_position_std_m: float = 3.0
    max_coast_s: float = 10.0
    peer_covariance_scale: float = 2.0
    max_tracks: int = 32
    max_returns: int = 72
    time_tolerance_s: float = 1e-6

    def __post_init__(self) -> None:
        need = requirement("invalid TrackerConfig")

        for name in ("sensor_range_m", "sigma_range_m", "sigma_bearing_rad", "accel_psd_m2_s3",
                     "init_speed_std_m_s", "max_position_std_m", "max_coast_s",
                     "peer_covariance_scale"):
            v = getattr(self, name)
            need(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v > 0,
                 f"{name} must be a finite number > 0, got {v!r}")
        for name in ("visibility_margin_m", "time_tolerance_s"):
            v = getattr(self, name)
            need(isinstance(v, (int, float)) and math.isfinite(v) and v >= 0,
                 f"{name} must be a finite number >= 0, got {v!r}")
        need(self.visibility_margin_m < self.sensor_range_m,
             f"visibility_margin_m {self.visibility_margin_m!r} must be < sensor_range_m "
             f"{self.sensor_range_m!r}")
        need(isinstance(self.gate_probability, float) and 0.0 < self.gate_probability < 1.0,
             f"gate_probability must be a float in (0, 1), got {self.gate_probability!r}")
        for name in ("confirm_m", "confirm_n", "max_misses", "max_tracks", "max_returns"):
            v = getattr(self, name)
            need(isinstance(v, int) and not isinstance(v, bool) and v >= 1,
                 f"{name} must be an integer >= 1, got {v!r}")
        need(self.confirm_m <= self.confirm_n,
             f"confirm_m ({self.confirm_m}) must be <= confirm_n ({self.confirm_n})")

    @property
    def gate_d2(self) -> float:
        """Gate threshold on the squared Mahalanobis distance, 2 degrees of freedom.

        ``chi2_2^-1(P_G) = -2 ln(1 - P_G)`` (exact for 2 dof; 9.21 for P_G = 0.99).
        """
        return -2.0 * math.log1p(-self.gate_probability)

    @classmethod
    def from_scenario(cls, scenario: Scenario, scan_period_s: float = 1.0, **overrides: Any) -> TrackerConfig:
        """Defaults for a scenario (duck-typed: ``detection_radius_m``) and a scan rate.

        ``sensor_range_m = scenario.detection_radius_m`` (R0). M, N and K count scans, so
        they depend on how often :meth:`Tracker.step` is called:

        * ``scan_period_s >= 0.5`` (one scan per 1 s decision step): M = 3 of N = 4, K = 3;
        * faster (e.g. every OBSTACLE_DISTANCE of a 10 Hz sensor): M = 6 of N = 8 and
          ``K = max(3, round(1 s / scan_period_s))`` (misses for about one second). At 10 Hz
          the 1 Hz numbers confirm ~1 false track per 100 scans at 0.2 false returns per
          scan; these do not (``mav_sat.experiments.studies.tracker_eval``, tests/test_tracker.py).

        ``overrides`` replace any field.
        """
        if not (isinstance(scan_period_s, (int, float)) and math.isfinite(scan_period_s) and scan_period_s > 0):
            raise ValueError(f"scan_period_s must be a finite number > 0, got {scan_period_s!r}")
        kw: dict[str, Any] = {"sensor_range_m": float(scenario.detection_radius_m)}
        if scan_period_s < 0.5:
            kw.update(confirm_m=6, confirm_n=8, max_misses=max(3, round(1.0 / scan_period_s)))
        kw.update(overrides)
        return cls(**kw)

    def replace(self, **changes: Any) -> TrackerConfig:
        return dataclasses.replace(self, **changes)
