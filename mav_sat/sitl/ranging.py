"""Each vehicle's ranging sensor, reported as MAVLink OBSTACLE_DISTANCE.

From component 158 (MAV_COMP_ID_PERIPHERAL) of the vehicle's sysid, on the vehicle's own
link, at ``ranging_rate_hz`` simulated:

* frame MAV_FRAME_LOCAL_NED (earth-fixed): sector ``i`` is centred on bearing
  ``angle_offset + i * increment_f`` degrees clockwise from north, with ``angle_offset = 0``,
  ``increment = 0``, ``increment_f = 5.0``, 72 sectors (360 degrees); a target at bearing
  ``b`` falls in sector ``round(b / 5) mod 72``;
* distances in cm: the nearest target of each sector whose horizontal distance is within R0
  (``scenario.detection_radius_m``); ``max_distance + 1`` means nothing in range;
  ``min_distance`` 10 cm, ``max_distance`` R0 in cm; ``time_usec`` simulated time;
* imperfections, from the seeded sensor generator: Gaussian range noise (sigma m), each
  true return missed with a dropout probability, each empty sector reporting a false return
  (uniform in range) with a false-return probability; blackout windows send nothing.

Only the rogue drones are sensed (not the other pursuers). Imports: numpy, ``mav_sat.sitl``.
"""

from __future__ import annotations

import math

import numpy as np

from mav_sat.sitl.link import Sender

N_SECTORS = 72
INCREMENT_DEG = 5.0
MIN_DISTANCE_CM = 10
SENSOR_TYPE_LASER = 0
FRAME_LOCAL_NED = 1


class RangingSensor:
    """One vehicle's sensor.

    Args:
        sender: Encoder with the vehicle's sysid and component 158, routed to its link.
        range_m: R0 (m).
        noise_m, dropout, false_rate: Imperfections (see module docstring).
        blackouts: ``(start_s, end_s)`` windows with no messages.
        rng: Sensor generator.
    """

    def __init__(self, sender: Sender, range_m: float, noise_m: float, dropout: float, false_rate: float,
                 blackouts: list[tuple[float, float]], rng: np.random.Generator) -> None:
        self.sender = sender
        self.range_m = range_m
        self.max_cm = int(round(range_m * 100))
        self.noise_m = noise_m
        self.dropout = dropout
        self.false_rate = false_rate
        self.blackouts = blackouts
        self.rng = rng
        self.sent = 0

    def distances_cm(self, own_xy: tuple[float, float], targets_xy: np.ndarray) -> list[int]:
        """The 72 sector distances (cm) seen from ``own_xy`` (area frame, m)."""
        none = self.max_cm + 1
        out = [none] * N_SECTORS
        rng = self.rng
        for tx, ty in targets_xy:
            dx, dy = float(tx) - own_xy[0], float(ty) - own_xy[1]  # east, north
            d = math.hypot(dx, dy)
            if d > self.range_m:
                continue
            if self.dropout > 0 and rng.random() < self.dropout:
                continue
            bearing = math.degrees(math.atan2(dx, dy)) % 360.0
            sector = int(round(bearing / INCREMENT_DEG)) % N_SECTORS
            if self.noise_m > 0:
                d += rng.normal(0.0, self.noise_m)
            cm = min(self.max_cm, max(MIN_DISTANCE_CM, int(round(d * 100))))
            out[sector] = min(out[sector], cm)
        if self.false_rate > 0:
            hits = np.flatnonzero(rng.random(N_SECTORS) < self.false_rate)
            for s in hits:
                if out[s] == none:
                    out[s] = int(rng.integers(MIN_DISTANCE_CM, self.max_cm + 1))
        return out

    def blacked_out(self, now_s: float) -> bool:
        return any(a <= now_s <= b for a, b in self.blackouts)

    def send(self, now_s: float, usec: int, own_xy: tuple[float, float], targets_xy: np.ndarray) -> None:
        if self.blacked_out(now_s):
            return
        d = self.distances_cm(own_xy, targets_xy)
        self.sender.mav.obstacle_distance_send(usec, SENSOR_TYPE_LASER, d, 0, MIN_DISTANCE_CM, self.max_cm,
                                               INCREMENT_DEG, 0.0, FRAME_LOCAL_NED)
        self.sent += 1
