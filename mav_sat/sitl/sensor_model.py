"""A simple ranging sensor model for tests and benchmarks (the sitl's own vehicles use
``mav_sat.sitl.ranging.RangingSensor``): noisy, dropped-out, cluttered, sector-quantised, R0-limited
returns, optionally encoded as OBSTACLE_DISTANCE fields in the wire convention of
``docs/sitl.md`` (72 sectors of 5 deg, frame MAV_FRAME_LOCAL_NED, cm).

Written apart from the onboard decoder (``mav_sat.onboard.ranging``) on purpose: the encoder
and the decoder share no code, so a convention error cannot cancel itself out. Numpy only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]
N_SECTORS = 72
UINT16_MAX = 65535
MAV_FRAME_LOCAL_NED = 1
_TWO_PI = 2.0 * math.pi


def sector_sigma_bearing_rad(sector_deg: float) -> float:
    """Gaussian std of a bearing quantised to a ``sector_deg`` sector: ``w / sqrt(12)`` (rad)."""
    return math.radians(sector_deg) / math.sqrt(12.0)


@dataclass(frozen=True)
class RangingSensorModel:
    """A simple omnidirectional ranging sensor, for tests and benchmarks (not the sitl's).

    Each scan: every true target within ``max_range_m`` is returned with probability
    ``1 - dropout_prob``, range ``r + N(0, sigma_range_m^2)`` (clipped at ``min_range_m``;
    dropped if the noisy range exceeds ``max_range_m``, the sensor cannot report it),
    bearing quantised to the centre of its ``sector_deg`` sector. Then a Poisson number
    (mean ``false_return_rate``) of false returns uniform over the disc of radius
    ``max_range_m``. At most one return per sector: the nearest wins.

    Attributes:
        max_range_m: R0 (m).
        sigma_range_m: range noise std (m).
        sector_deg: sector width (deg); ``360 / sector_deg`` sectors, sector 0 centred on
            north (``angle_offset = 0``).
        dropout_prob: probability a visible target gives no return.
        false_return_rate: expected false returns per scan.
        min_range_m: smallest reported range (m).
    """

    max_range_m: float = 5.0
    sigma_range_m: float = 0.5
    sector_deg: float = 5.0
    dropout_prob: float = 0.1
    false_return_rate: float = 0.2
    min_range_m: float = 0.0
    n_sectors: int = field(init=False)

    def __post_init__(self) -> None:
        for name in ("max_range_m", "sigma_range_m", "sector_deg", "dropout_prob",
                     "false_return_rate", "min_range_m"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ValueError(f"RangingSensorModel.{name} must be a finite number >= 0, got {v!r}")
        if not 0 <= self.dropout_prob <= 1:
            raise ValueError(f"dropout_prob must be in [0, 1], got {self.dropout_prob!r}")
        if self.max_range_m <= self.min_range_m:
            raise ValueError("max_range_m must be > min_range_m")
        n = 360.0 / self.sector_deg if self.sector_deg > 0 else math.nan
        if not (math.isfinite(n) and abs(n - round(n)) < 1e-9 and 1 <= round(n) <= N_SECTORS):
            raise ValueError(
                f"sector_deg must divide 360 into 1..{N_SECTORS} sectors, got {self.sector_deg!r}"
            )
        object.__setattr__(self, "n_sectors", int(round(n)))

    @property
    def sigma_bearing_rad(self) -> float:
        """Equivalent Gaussian bearing std of the sector quantisation (rad)."""
        return sector_sigma_bearing_rad(self.sector_deg)

    def sense_sectors(
        self, own_pos_area: ArrayLike, targets_area: ArrayLike, rng: np.random.Generator
    ) -> tuple[NDArray[np.int64], FloatArray, NDArray[np.bool_]]:
        """One scan as sectors: ``(sector_index (K,), range_m (K,), is_false (K,))``,
        at most one per sector, sorted by sector."""
        p = np.asarray(own_pos_area, dtype=np.float64).reshape(2)
        t = np.asarray(targets_area, dtype=np.float64).reshape(-1, 2)
        rel = t - p
        true_r = np.hypot(rel[:, 0], rel[:, 1])
        true_b = np.arctan2(rel[:, 0], rel[:, 1])  # clockwise from north
        # A target on top of the sensor has no bearing: report a random one, not north.
        on_top = true_r < 1e-6
        if on_top.any():
            true_b[on_top] = rng.random(int(on_top.sum())) * _TWO_PI
        seen = (true_r <= self.max_range_m) & (rng.random(true_r.size) >= self.dropout_prob)
        r = true_r[seen] + rng.normal(0.0, self.sigma_range_m, int(seen.sum()))
        b = true_b[seen]
        is_false = np.zeros(r.size, dtype=bool)
        n_false = int(rng.poisson(self.false_return_rate)) if self.false_return_rate > 0 else 0
        if n_false:
            fr = self.max_range_m * np.sqrt(rng.random(n_false))
            fb = rng.random(n_false) * _TWO_PI
            r = np.concatenate([r, fr])
            b = np.concatenate([b, fb])
            is_false = np.concatenate([is_false, np.ones(n_false, dtype=bool)])
        r = np.maximum(r, self.min_range_m)
        keep = r <= self.max_range_m
        r, b, is_false = r[keep], b[keep], is_false[keep]
        w = math.radians(self.sector_deg)
        sector = np.mod(np.round(b / w).astype(np.int64), self.n_sectors)
        # One return per sector: the nearest wins.
        order = np.lexsort((r, sector))
        sector, r, is_false = sector[order], r[order], is_false[order]
        first = np.ones(sector.size, dtype=bool)
        first[1:] = sector[1:] != sector[:-1]
        return sector[first], r[first], is_false[first]

    def sense(
        self, own_pos_area: ArrayLike, targets_area: ArrayLike, rng: np.random.Generator
    ) -> FloatArray:
        """One scan as returns ``(K, 2)`` of ``(range_m, bearing_rad)``, bearing at sector
        centres. Ranges are quantised to 1 cm as on the wire."""
        sector, r, _ = self.sense_sectors(own_pos_area, targets_area, rng)
        r = np.round(r * 100.0) / 100.0
        b = np.mod(sector * math.radians(self.sector_deg), _TWO_PI)
        return np.column_stack([r, b]) if r.size else np.zeros((0, 2))

    def obstacle_distance_fields(
        self, own_pos_area: ArrayLike, targets_area: ArrayLike, rng: np.random.Generator
    ) -> dict[str, Any]:
        """One scan encoded as OBSTACLE_DISTANCE fields (the lead's convention).

        Returns:
            keyword arguments for pymavlink's ``obstacle_distance_send`` / for
            :func:`decode_obstacle_distance` (``time_usec`` and ``sensor_type`` set to 0).
        """
        sector, r, _ = self.sense_sectors(own_pos_area, targets_area, rng)
        max_cm = int(round(self.max_range_m * 100))
        distances = np.full(N_SECTORS, UINT16_MAX, dtype=np.int64)
        distances[: self.n_sectors] = max_cm + 1
        distances[sector] = np.clip(np.round(r * 100.0), round(self.min_range_m * 100), max_cm)
        inc = float(self.sector_deg)
        return {
            "time_usec": 0,
            "sensor_type": 0,
            "distances": [int(v) for v in distances],
            "increment": int(inc) if inc == int(inc) and inc <= 255 else 0,
            "min_distance": int(round(self.min_range_m * 100)),
            "max_distance": max_cm,
            "increment_f": inc,
            "angle_offset": 0.0,
            "frame": MAV_FRAME_LOCAL_NED,
        }
