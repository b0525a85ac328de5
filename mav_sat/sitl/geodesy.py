"""Area frame <-> local NED <-> geodetic, written inside sitl on purpose.

Conventions (docs/sitl.md):

* Area frame: metres, origin at a corner of the area, ``x`` = East, ``y`` = North,
  altitude up above the ground (= home altitude).
* Local NED of a vehicle: origin at its home. ``north = y - home_y``, ``east = x - home_x``,
  ``down = -altitude``.
* Geodetic: the area corner (0, 0) is at ``area_origin`` (lat, lon, alt AMSL). A flat earth
  (local tangent plane) on the WGS-84 ellipsoid, with the meridional radius ``R_M`` and the
  prime-vertical radius ``R_N`` at the origin latitude ``phi0``::

      R_N = a / sqrt(1 - e2 sin^2 phi0),   R_M = a (1 - e2) / (1 - e2 sin^2 phi0)^1.5
      lat = lat0 + deg(y / R_M),   lon = lon0 + deg(x / (R_N cos phi0)),   alt = alt0 + altitude

This module must not import ``mav_sat.onboard.frames`` or any controller code: an independent
implementation means a frame bug cannot cancel itself out on both sides.
"""

from __future__ import annotations

import math

#: WGS-84 semi-major axis (m) and first eccentricity squared.
WGS84_A_M = 6378137.0
WGS84_E2 = 6.69437999014e-3


class AreaGeodesy:
    """Flat-earth conversions around the area origin."""

    def __init__(self, lat0_deg: float, lon0_deg: float, alt0_m: float) -> None:
        self.lat0_deg = lat0_deg
        self.lon0_deg = lon0_deg
        self.alt0_m = alt0_m
        phi0 = math.radians(lat0_deg)
        self._cos_lat0 = math.cos(phi0)
        w = 1.0 - WGS84_E2 * math.sin(phi0) ** 2
        self._r_meridian_m = WGS84_A_M * (1.0 - WGS84_E2) / w**1.5
        self._r_prime_vertical_m = WGS84_A_M / math.sqrt(w)

    def to_geodetic(self, x_m: float, y_m: float, alt_m: float) -> tuple[float, float, float]:
        """Area ``(x east, y north, altitude)`` -> ``(lat_deg, lon_deg, alt_amsl_m)``."""
        lat = self.lat0_deg + math.degrees(y_m / self._r_meridian_m)
        lon = self.lon0_deg + math.degrees(x_m / (self._r_prime_vertical_m * self._cos_lat0))
        return lat, lon, self.alt0_m + alt_m

    def to_area(self, lat_deg: float, lon_deg: float, alt_amsl_m: float) -> tuple[float, float, float]:
        """``(lat_deg, lon_deg, alt_amsl_m)`` -> area ``(x east, y north, altitude)``."""
        y = math.radians(lat_deg - self.lat0_deg) * self._r_meridian_m
        x = math.radians(lon_deg - self.lon0_deg) * self._r_prime_vertical_m * self._cos_lat0
        return x, y, alt_amsl_m - self.alt0_m


def area_to_ned(x_m: float, y_m: float, alt_m: float, home_xy: tuple[float, float]) -> tuple[float, float, float]:
    """Area -> local NED around ``home_xy``: ``(y - home_y, x - home_x, -alt)``."""
    return y_m - home_xy[1], x_m - home_xy[0], -alt_m


def ned_to_area(north_m: float, east_m: float, down_m: float,
                home_xy: tuple[float, float]) -> tuple[float, float, float]:
    """Local NED around ``home_xy`` -> area ``(x, y, altitude)``."""
    return home_xy[0] + east_m, home_xy[1] + north_m, -down_m
