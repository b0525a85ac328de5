"""Ranging returns: OBSTACLE_DISTANCE decoding and conversion to area-frame points (onboard).

Wire convention (fixed by the lead; the sitl produces it independently):

* A vehicle's ranging sensor publishes MAVLink ``OBSTACLE_DISTANCE`` (id 330) from the
  vehicle's sysid, component :data:`RANGING_COMPONENT_ID` (158). ``frame`` is
  ``MAV_FRAME_LOCAL_NED`` (1): bearings are earth-fixed, north aligned. ``MAV_FRAME_GLOBAL``
  (0, the field's default, also north aligned) is accepted; ``MAV_FRAME_BODY_FRD`` (12) only
  when the caller gives the vehicle's yaw.
* Sector ``i`` (0..71) has its centre at bearing ``angle_offset + i * inc`` degrees clockwise
  from north, ``inc = increment_f`` when it is non-zero, else ``increment`` (uint8 deg).
  72 sectors of 5 deg cover the circle.
* ``distances[i]`` in cm (uint16): ``65535`` unknown / no data; ``max_distance + 1`` nothing
  in range; values below ``min_distance`` (or above ``max_distance + 1``) are invalid;
  ``max_distance`` is R0 in cm. At most one return per sector.

A *return* is ``(range_m, bearing_rad)``: range in metres from the vehicle, bearing in
radians clockwise from north in [0, 2 pi). At a known own position ``(x, y)`` (area frame,
x East, y North) the return is the point ``(x + r sin b, y + r cos b)``.

Measurement covariance of that point: the *unbiased converted measurement* (Mo, Song,
Zhou, Sun, Bar-Shalom, "Unbiased converted measurements for tracking", IEEE TAES 34(3),
1998), for range noise ``sigma_r`` and bearing noise ``sigma_b``. With the math angle
``theta = pi/2 - b`` (from East, counter-clockwise), ``lam = exp(-sigma_b^2 / 2)`` and
``lam2 = lam^4 = exp(-2 sigma_b^2)``::

    x_u = x + r cos(theta) / lam,   y_u = y + r sin(theta) / lam
    R_xx = (lam^-2 - 2) r^2 cos^2(theta) + (r^2 + sigma_r^2) (1 + lam2 cos 2theta) / 2
    R_yy = (lam^-2 - 2) r^2 sin^2(theta) + (r^2 + sigma_r^2) (1 - lam2 cos 2theta) / 2
    R_xy = (lam^-2 - 2) r^2 cos(theta) sin(theta) + (r^2 + sigma_r^2) lam2 sin 2theta / 2

For small ``sigma_b`` this is the linearised ``J diag(sigma_r^2, sigma_b^2) J^T`` plus
second-order terms. A 5 deg sector quantises the bearing with a uniform error of width
5 deg: the equivalent Gaussian ``sigma_b = 5 deg / sqrt(12)`` (about 1.44 deg) is used.

The sensor model that makes such returns for tests and benchmarks lives in
``mav_sat/sitl/sensor_model.py``, apart from this decoder, so a convention error cannot cancel out.

Imports numpy only. Decoding never raises: bad fields drop the return (or the whole
message) and are counted in the :class:`DecodedScan`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "RANGING_COMPONENT_ID",
    "UINT16_MAX",
    "N_SECTORS",
    "MAV_FRAME_GLOBAL",
    "MAV_FRAME_LOCAL_NED",
    "MAV_FRAME_BODY_FRD",
    "DecodedScan",
    "decode_obstacle_distance",
    "sector_sigma_bearing_rad",
    "return_to_area",
    "returns_to_points",
]

RANGING_COMPONENT_ID = 158
"""MAVLink component id the ranging sensor's OBSTACLE_DISTANCE comes from."""
UINT16_MAX = 65535
"""``distances`` value meaning unknown / no data."""
N_SECTORS = 72
"""Length of ``OBSTACLE_DISTANCE.distances``."""
MAV_FRAME_GLOBAL = 0
MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_BODY_FRD = 12
_NORTH_ALIGNED_FRAMES = (MAV_FRAME_GLOBAL, MAV_FRAME_LOCAL_NED)
_TWO_PI = 2.0 * math.pi

FloatArray = NDArray[np.float64]


# -- decoding ------------------------------------------------------------------------------
@dataclass(frozen=True)
class DecodedScan:
    """One OBSTACLE_DISTANCE message, decoded.

    Attributes:
        returns: ``(K, 2)`` float array of ``(range_m, bearing_rad)``, bearing clockwise
            from north in [0, 2 pi), in sector order. Read-only.
        n_unknown: sectors with ``UINT16_MAX`` (no data).
        n_no_return: sectors with ``max_distance + 1`` (looked, nothing in range).
        n_invalid: sectors dropped as garbage (below ``min_distance``, above
            ``max_distance + 1``, not an integer in [0, 65535], or sector index beyond 72).
        rejected: empty when the message header was usable; otherwise why the whole
            message was dropped (then ``returns`` is empty and every sector is invalid).
        max_range_m: the sensor's ``max_distance`` in m (NaN if rejected).
        observed_bearings_rad: centre bearings (clockwise from north, [0, 2 pi)) of the
            sectors the sensor actually looked into: a valid return or ``max_distance + 1``
            (unknown and garbage sectors are not observed). Read-only.
        sector_width_rad: angular width of a sector (rad; NaN if rejected).
    """

    returns: FloatArray
    n_unknown: int = 0
    n_no_return: int = 0
    n_invalid: int = 0
    rejected: str = ""
    max_range_m: float = math.nan
    observed_bearings_rad: FloatArray = field(default_factory=lambda: _empty_returns()[:, 0])
    sector_width_rad: float = math.nan

    @property
    def ok(self) -> bool:
        return not self.rejected

    def observed_at(self, bearings_rad: ArrayLike) -> NDArray[np.bool_]:
        """Whether each bearing (rad, clockwise from north) fell in an observed sector.

        A target there, within range, should have produced a return; a target in an
        unknown or garbled sector says nothing (the tracker counts no miss for it).
        """
        b = np.asarray(bearings_rad, dtype=np.float64).reshape(-1)
        c = self.observed_bearings_rad
        if c.size == 0 or b.size == 0:
            return np.zeros(b.size, dtype=bool)
        # angular distance to every observed centre, wrapped into [0, pi]
        diff = np.abs((b[:, None] - c[None, :] + math.pi) % _TWO_PI - math.pi)
        return np.asarray((diff <= 0.5 * self.sector_width_rad + 1e-9).any(axis=1), dtype=bool)

    def as_list(self) -> list[tuple[float, float]]:
        """The returns as a list of ``(range_m, bearing_rad)`` tuples."""
        return [(float(r), float(b)) for r, b in self.returns]

    def __len__(self) -> int:
        return int(self.returns.shape[0])


def _empty_returns() -> FloatArray:
    out = np.zeros((0, 2), dtype=np.float64)
    out.setflags(write=False)
    return out


def _field(msg: Any, fields: Mapping[str, Any], name: str, default: Any) -> Any:
    if name in fields:
        return fields[name]
    if msg is not None:
        return getattr(msg, name, default)
    return default


def _finite_float(v: Any) -> float:
    try:
        f = float(v)
    except (TypeError, ValueError, OverflowError):
        return math.nan
    return f if math.isfinite(f) else math.nan


def decode_obstacle_distance(msg: Any = None, *, yaw_rad: float | None = None, **fields: Any) -> DecodedScan:
    """Decode an OBSTACLE_DISTANCE message (or its fields) into ``(range_m, bearing_rad)``.

    Call with a pymavlink message (anything with the attributes ``distances``,
    ``min_distance``, ``max_distance``, ``increment``, ``increment_f``, ``angle_offset``,
    ``frame``), or with those names as keyword arguments (which override the message's).
    Missing ``increment_f``/``angle_offset``/``frame`` (MAVLink 1 extensions) default to 0.

    Args:
        yaw_rad: vehicle heading (rad, clockwise from north); needed only for
            ``MAV_FRAME_BODY_FRD`` messages, whose bearings are relative to the nose.

    Returns:
        A :class:`DecodedScan`. Never raises: a message whose header (min/max distance,
        increment, offset, frame) is unusable is rejected as a whole with a reason; each
        bad sector is dropped and counted.
    """
    try:
        return _decode(msg, fields, yaw_rad)
    except Exception as exc:  # noqa: BLE001 - the boundary must not kill the controller
        return DecodedScan(_empty_returns(), rejected=f"undecodable message: {exc!r}")


def _decode(msg: Any, fields: Mapping[str, Any], yaw_rad: float | None) -> DecodedScan:
    raw = _field(msg, fields, "distances", None)
    try:
        if raw is None or isinstance(raw, (str, bytes)):
            raise TypeError("not a sequence")
        d = np.array(raw, dtype=np.float64)
        if d.ndim != 1:
            raise TypeError("not a 1-D sequence")
    except (TypeError, ValueError, OverflowError):
        return DecodedScan(_empty_returns(), rejected=f"distances is not a numeric array: {raw!r:.80}")
    n = int(d.shape[0])

    def reject(why: str) -> DecodedScan:
        return DecodedScan(_empty_returns(), n_invalid=n, rejected=why)

    min_cm = _finite_float(_field(msg, fields, "min_distance", math.nan))
    max_cm = _finite_float(_field(msg, fields, "max_distance", math.nan))
    inc_f = _finite_float(_field(msg, fields, "increment_f", 0.0))
    inc_u8 = _finite_float(_field(msg, fields, "increment", 0))
    offset = _finite_float(_field(msg, fields, "angle_offset", 0.0))
    frame = _finite_float(_field(msg, fields, "frame", MAV_FRAME_GLOBAL))

    if math.isnan(min_cm) or math.isnan(max_cm) or not (0 <= min_cm <= max_cm < UINT16_MAX):
        return reject(f"need 0 <= min_distance <= max_distance < 65535 cm, got {min_cm!r}, {max_cm!r}")
    if math.isnan(inc_f) or math.isnan(inc_u8) or math.isnan(offset):
        return reject("increment, increment_f and angle_offset must be finite")
    inc = inc_f if inc_f != 0.0 else inc_u8
    if inc == 0.0 or abs(inc) > 360.0:
        return reject(f"sector increment must be non-zero and within 360 deg, got {inc!r}")
    if abs(offset) > 360.0:
        return reject(f"angle_offset must be within +-360 deg, got {offset!r}")
    if frame in _NORTH_ALIGNED_FRAMES:
        yaw = 0.0
    elif frame == MAV_FRAME_BODY_FRD:
        yaw = _finite_float(yaw_rad) if yaw_rad is not None else math.nan
        if math.isnan(yaw):
            return reject("frame MAV_FRAME_BODY_FRD (12) needs a finite yaw_rad")
    else:
        return reject(
            f"frame must be MAV_FRAME_LOCAL_NED (1) or MAV_FRAME_GLOBAL (0) (north aligned), got {frame!r}"
        )

    idx = np.arange(n)
    in_table = idx < N_SECTORS
    integral = np.isfinite(d) & (d == np.round(d)) & (d >= 0) & (d <= UINT16_MAX)
    unknown = integral & (d == UINT16_MAX) & in_table
    no_return = integral & (d == max_cm + 1) & in_table & ~unknown
    valid = integral & (d >= min_cm) & (d <= max_cm) & in_table
    n_invalid = n - int(unknown.sum()) - int(no_return.sum()) - int(valid.sum())

    ranges = d[valid] / 100.0
    bearing_deg = offset + idx[valid] * inc
    bearings = np.mod(np.radians(bearing_deg) + yaw, _TWO_PI)
    # mod of a value just below 0 can round to exactly 2 pi.
    bearings[bearings >= _TWO_PI] = 0.0
    out = np.column_stack([ranges, bearings]) if ranges.size else np.zeros((0, 2))
    out.setflags(write=False)
    looked = valid | no_return
    observed = np.mod(np.radians(offset + idx[looked] * inc) + yaw, _TWO_PI)
    observed.setflags(write=False)
    return DecodedScan(
        out,
        n_unknown=int(unknown.sum()),
        n_no_return=int(no_return.sum()),
        n_invalid=n_invalid,
        max_range_m=max_cm / 100.0,
        observed_bearings_rad=observed,
        sector_width_rad=math.radians(abs(inc)),
    )


# -- conversion to the area frame ------------------------------------------------------------
def sector_sigma_bearing_rad(sector_deg: float = 5.0, extra_sigma_rad: float = 0.0) -> float:
    """Equivalent Gaussian bearing std of a sector-quantised bearing (rad).

    ``sigma_b = sqrt((w / sqrt(12))^2 + extra^2)`` for a sector of width ``w``: the uniform
    quantisation error plus any sensor bearing noise.
    """
    w = math.radians(sector_deg)
    return math.sqrt(w * w / 12.0 + extra_sigma_rad * extra_sigma_rad)


def return_to_area(own_pos_area: ArrayLike, range_m: ArrayLike, bearing_rad: ArrayLike) -> FloatArray:
    """The point a return hits, area frame: ``(x + r sin b, y + r cos b)``.

    Args:
        own_pos_area: own ``(x_m, y_m)``.
        range_m, bearing_rad: scalars or arrays (bearing clockwise from north).

    Returns:
        ``(..., 2)`` points (m). No debiasing (see :func:`returns_to_points`).
    """
    p = np.asarray(own_pos_area, dtype=np.float64)
    r = np.asarray(range_m, dtype=np.float64)
    b = np.asarray(bearing_rad, dtype=np.float64)
    return np.stack([p[0] + r * np.sin(b), p[1] + r * np.cos(b)], axis=-1)


def returns_to_points(
    own_pos_area: ArrayLike,
    returns: ArrayLike,
    sigma_range_m: float,
    sigma_bearing_rad: float,
) -> tuple[FloatArray, FloatArray]:
    """Unbiased converted measurements: returns -> area-frame points and covariances.

    Implements the module docstring's equations (Mo et al. 1998).

    Args:
        own_pos_area: own ``(x_m, y_m)`` when the returns were taken.
        returns: ``(K, 2)`` of ``(range_m, bearing_rad)``; rows with non-finite values or
            a negative range are dropped (the caller validates; see :class:`DecodedScan`).
        sigma_range_m: range noise std (m).
        sigma_bearing_rad: bearing noise std (rad), e.g. :func:`sector_sigma_bearing_rad`.

    Returns:
        ``(points (K', 2), covs (K', 2, 2))`` in the area frame (m, m^2).

    Near the sensor the bearing says little about where the target is (a return at
    ``r < sigma_r`` may come from any side), so the covariance gets an isotropic floor
    blended in below one range sigma: ``R += w sigma_r^2 I`` with
    ``w = max(0, 1 - (r / sigma_r)^2)``. It leaves ``r >= sigma_r`` untouched.
    """
    p = np.asarray(own_pos_area, dtype=np.float64).reshape(2)
    rb = np.asarray(returns, dtype=np.float64).reshape(-1, 2)
    keep = (rb[:, 0] >= 0) & (rb[:, 0] < np.inf) & np.isfinite(rb[:, 1])
    if not keep.all():
        rb = rb[keep]
    r = rb[:, 0]
    # with theta = pi/2 - b: cos(theta) = sin(b), sin(theta) = cos(b)
    cos_t = np.sin(rb[:, 1])
    sin_t = np.cos(rb[:, 1])
    lam = math.exp(-0.5 * sigma_bearing_rad**2)
    lam2 = lam**4
    sr2 = sigma_range_m**2
    n = r.size
    # x_u = x + r cos(theta) / lam ; y_u = y + r sin(theta) / lam
    pts = np.empty((n, 2))
    pts[:, 0] = r * cos_t
    pts[:, 1] = r * sin_t
    pts *= 1.0 / lam
    pts += p
    r2 = r * r
    a = (lam**-2 - 2.0) * r2
    b = 0.5 * (r2 + sr2)
    c2 = cos_t * cos_t - sin_t * sin_t  # cos 2 theta
    covs = np.empty((n, 2, 2))
    # R_xx = (lam^-2 - 2) r^2 cos^2 + (r^2 + sr^2)(1 + lam2 cos 2t)/2
    covs[:, 0, 0] = a * cos_t * cos_t + b * (1.0 + lam2 * c2)
    # R_yy = (lam^-2 - 2) r^2 sin^2 + (r^2 + sr^2)(1 - lam2 cos 2t)/2
    covs[:, 1, 1] = a * sin_t * sin_t + b * (1.0 - lam2 * c2)
    # R_xy = (lam^-2 - 2) r^2 cos sin + (r^2 + sr^2) lam2 sin 2t / 2,  sin 2t = 2 sin cos
    covs[:, 0, 1] = covs[:, 1, 0] = (a + 2.0 * lam2 * b) * cos_t * sin_t
    # isotropic floor near the sensor: R += w sr^2 I, w = max(0, 1 - (r / sr)^2)
    if sr2 > 0:
        w = np.maximum(0.0, 1.0 - r2 / sr2) * sr2
        covs[:, 0, 0] += w
        covs[:, 1, 1] += w
    return pts, covs
