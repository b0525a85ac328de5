"""Track deletion rules.

A track is deleted when any of these holds (checked after every tracker call):

* tentative and more than ``confirm_n - confirm_m`` misses in its M-of-N window
  (it can no longer be confirmed);
* confirmed and ``max_misses`` consecutive own scans expected it visible (predicted within
  ``sensor_range_m - visibility_margin_m``) but did not update it;
* its position covariance's largest std exceeds ``max_position_std_m``;
* nothing updated it for more than ``max_coast_s`` seconds.
"""

from __future__ import annotations

import math

from mav_sat.onboard.tracker.config import TrackerConfig
from mav_sat.onboard.tracker.track import TrackState, max_eig_2x2

__all__ = ["deletion_reason"]


def deletion_reason(st: TrackState, time_s: float, config: TrackerConfig) -> str:
    """Why ``st`` should be deleted at ``time_s``, or ``""`` to keep it."""
    if not st.confirmed:
        misses = len(st.history) - sum(st.history)
        if misses > config.confirm_n - config.confirm_m:
            return "tentative: cannot reach M of N"
    elif st.consecutive_misses >= config.max_misses:
        return f"{st.consecutive_misses} consecutive misses while expected visible"
    P = st.kf.P
    var = max_eig_2x2(float(P[0, 0]), float(P[0, 2]), float(P[2, 2]))
    if not math.isfinite(var) or var > config.max_position_std_m**2:
        return f"position std {math.sqrt(var) if var >= 0 else var:.2f} m > {config.max_position_std_m} m"
    if time_s - st.last_update_s > config.max_coast_s:
        return f"not updated for {time_s - st.last_update_s:.1f} s > {config.max_coast_s} s"
    return ""
