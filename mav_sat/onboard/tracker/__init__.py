"""Multi-target tracker for the onboard controller: filterpy Kalman filters on ranging returns.

Pipeline (one module each, Stone Soup style)::

    returns (range_m, bearing_rad) ─▶ mav_sat.onboard.ranging.returns_to_points ─▶ points z, R (area frame)
    tracks ─ predict (models: CV F, Q; filterpy KalmanFilter.predict) ─▶ priors
    priors, z, R ─ associator: chi-square gate + GNN (linear_sum_assignment) ─▶ pairs
    pairs ─ updater: points per track fused, filterpy KalmanFilter.update (H = position) ─▶ posteriors
    unclaimed z ─ initiator: tentative track, M-of-N confirmation
    all tracks ─ deleter: K misses while visible, covariance too large, coasting too long

State ``x = [x_m, vx_m_s, y_m, vy_m_s]`` in the area frame (x East, y North), 2-D constant
velocity with continuous white-noise acceleration (``models``).

Why a converted-measurement KF and not an EKF on (range, bearing):

* the peers' target estimates the controller also fuses are area-frame points with a
  covariance; with converted measurements own returns and peers' points go through one
  linear filter, one gate and one association step (an EKF would need two measurement
  models and two gates with incomparable distances);
* the nonlinearity is negligible here: ranges are at most R0 = 5 m and the bearing error
  is the 5 deg sector quantisation (std 1.44 deg, 0.025 rad), so the conversion bias factor
  ``exp(-sigma_b^2 / 2)`` is 0.9997 and the unbiased converted covariance (Mo et al. 1998,
  in ``mav_sat.onboard.ranging``) is accurate, where the usual CMKF failure cases need
  ``r sigma_b^2 / sigma_r > 0.4`` (here 0.006);
* the update is the exact textbook linear KF, which the closed-form tests check directly,
  and it is cheaper than an EKF's per-return Jacobians.

Public API::

    cfg = TrackerConfig.from_scenario(scenario, scan_period_s=1.0)   # or TrackerConfig(...)
    tracker = Tracker(cfg)
    tracker.step(time_s, own_pos_area, returns) -> list[Track]        # one own scan
    tracker.update_points(time_s, points_area, covs_area, source_ids=None,
                          initiate=True, confirmed=True) -> list[int]  # peers' estimates
    tracker.predict(time_s) -> list[Track]                            # no scan (sensor lost)
    tracker.tracks / tracker.confirmed_tracks -> list[Track]
    Track: id, x [x, vx, y, vy], P (4x4), confirmed, detected, time_s, born_s,
           last_update_s, hits, consecutive_misses, source; .pos_area, .vel_area,
           .pos_cov, .vel_cov, .pos_std_m

``returns`` is a ``(K, 2)`` array of ``(range_m, bearing_rad)`` or the
``mav_sat.onboard.ranging.DecodedScan`` of an OBSTACLE_DISTANCE message. Times are the caller's
clock in seconds (non-decreasing). ``mav_sat.experiments.studies.tracker_eval`` is the simulation
harness of the tests and benchmark (not for flight).

Imports numpy, scipy and filterpy only.
"""

from mav_sat.onboard.tracker.associator import Association, gnn_associate, mahalanobis_d2
from mav_sat.onboard.tracker.config import TrackerConfig
from mav_sat.onboard.tracker.models import H, cv_process_noise, cv_transition
from mav_sat.onboard.tracker.track import Track
from mav_sat.onboard.tracker.tracker import Tracker
from mav_sat.onboard.tracker.updater import fuse_measurements

__all__ = [
    "Association",
    "H",
    "Track",
    "Tracker",
    "TrackerConfig",
    "cv_process_noise",
    "cv_transition",
    "fuse_measurements",
    "gnn_associate",
    "mahalanobis_d2",
]
