"""Frames: area frame <-> local NED <-> geodetic. The one place these conversions live.

Three frames, all right-handed about their own axes, all in metres unless named ``_deg``:

* **Area frame** (``pos_area``, ``x_m``, ``y_m``): origin at one corner of the search area,
  ``x`` = East, ``y`` = North (the paper's axes), plus ``altitude_m``, the height above the
  area's ground plane (positive up). The area is taken to be flat and level: the home of
  every vehicle is on that plane.
* **Local NED of a vehicle** (``north_m``, ``east_m``, ``down_m``): what MAVLink's
  ``LOCAL_POSITION_NED`` and ``SET_POSITION_TARGET_LOCAL_NED`` (``MAV_FRAME_LOCAL_NED``) use.
  Origin at the vehicle's home ``(home_x_m, home_y_m)`` in the area frame, on the ground::

      north_m = y_m - home_y_m
      east_m  = x_m - home_x_m
      down_m  = -altitude_m

* **Geodetic** (``lat_deg``, ``lon_deg``, ``alt_m``; WGS-84, ``alt_m`` above the same datum
  as the origin's altitude, e.g. AMSL as in ``GLOBAL_POSITION_INT.alt``): the area point
  ``(0, 0)`` on the ground is at the configured origin ``(lat0, lon0, alt0)``.

Geodetic mapping: flat-earth local tangent plane at the origin (the ``flat2lla`` /
``lla2flat`` model). With WGS-84 ``a = 6378137 m``, ``f = 1 / 298.257223563``,
``e^2 = f (2 - f)`` and ``phi0 = lat0``::

    R_N = a / sqrt(1 - e^2 sin^2 phi0)                       prime-vertical radius
    R_M = a (1 - e^2) / (1 - e^2 sin^2 phi0) ** 1.5          meridional radius
    lat = lat0 + north / R_M                   (radians)
    lon = lon0 + east / (R_N cos phi0)         (radians)
    alt = alt0 + altitude_m

with ``north = y_m`` and ``east = x_m`` measured from the area origin. The radii are those
at the origin latitude and do not include the height above the ellipsoid (a relative scale
error below 2e-5 at 100 m, i.e. under 1 mm across a 50 m area); over a few hundred metres
the flat-earth error itself stays at the millimetre level. The mapping is affine, so the
round trip area -> geodetic -> area is exact up to floating point. Longitude differences
are wrapped into [-180, 180) so an area straddling the antimeridian works.

Every function broadcasts over numpy arrays (scalars give numpy scalars). This module
imports numpy only: it runs on the companion computer and must not import MAVLink code.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "WGS84_A_M",
    "WGS84_F",
    "WGS84_E2",
    "GeodeticOrigin",
    "AreaPlacement",
    "earth_radii_m",
    "area_to_ned",
    "ned_to_area",
    "area_to_geodetic",
    "geodetic_to_area",
]

WGS84_A_M = 6378137.0
"""WGS-84 semi-major axis (m)."""
WGS84_F = 1.0 / 298.257223563
"""WGS-84 flattening."""
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)
"""WGS-84 first eccentricity squared."""

#: Latitudes closer to a pole than this are refused: the flat-earth east scale diverges.
MAX_ABS_LAT_DEG = 89.0

FloatArray = NDArray[np.float64]


def earth_radii_m(lat_deg: float) -> tuple[float, float]:
    """WGS-84 meridional and prime-vertical radii of curvature at ``lat_deg``.

    ``R_M = a (1 - e^2) / (1 - e^2 sin^2 phi) ** 1.5`` and
    ``R_N = a / sqrt(1 - e^2 sin^2 phi)``.

    Returns:
        ``(R_M, R_N)`` in metres.
    """
    s = math.sin(math.radians(lat_deg))
    w = 1.0 - WGS84_E2 * s * s
    r_n = WGS84_A_M / math.sqrt(w)
    r_m = WGS84_A_M * (1.0 - WGS84_E2) / (w * math.sqrt(w))
    return r_m, r_n


def _f64(v: ArrayLike) -> FloatArray:
    return np.asarray(v, dtype=np.float64)


def _wrap_deg(lon: FloatArray) -> FloatArray:
    """Wrap into [-180, 180) only where needed (so in-range values stay bit-exact)."""
    out = np.where((lon < -180.0) | (lon >= 180.0), (lon + 180.0) % 360.0 - 180.0, lon)
    return out[()] if out.ndim == 0 else out


def _bcast(a: FloatArray, b: FloatArray, c: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The three outputs broadcast to one shape (numpy scalars for scalar inputs)."""
    if a.ndim == b.ndim == c.ndim == 0:
        return a[()], b[()], c[()]
    a, b, c = np.broadcast_arrays(a, b, c)
    if a.ndim == 0:
        return a[()], b[()], c[()]
    return a.copy(), b.copy(), c.copy()


def area_to_ned(
    x_m: ArrayLike, y_m: ArrayLike, altitude_m: ArrayLike, home_area_m: tuple[float, float]
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Area frame point(s) to a vehicle's local NED (home at ``home_area_m``).

    ``north = y - home_y``, ``east = x - home_x``, ``down = -altitude``.

    Returns:
        ``(north_m, east_m, down_m)``, broadcast shapes.
    """
    hx, hy = home_area_m
    return _bcast(_f64(y_m) - hy, _f64(x_m) - hx, -_f64(altitude_m))


def ned_to_area(
    north_m: ArrayLike, east_m: ArrayLike, down_m: ArrayLike, home_area_m: tuple[float, float]
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """A vehicle's local NED (home at ``home_area_m``) to area frame point(s).

    ``x = home_x + east``, ``y = home_y + north``, ``altitude = -down``.

    Returns:
        ``(x_m, y_m, altitude_m)``, broadcast shapes.
    """
    hx, hy = home_area_m
    return _bcast(_f64(east_m) + hx, _f64(north_m) + hy, -_f64(down_m))


def area_to_geodetic(
    x_m: ArrayLike, y_m: ArrayLike, altitude_m: ArrayLike, origin: GeodeticOrigin
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Area frame point(s) to WGS-84 geodetic, flat-earth at ``origin`` (module docstring).

    Returns:
        ``(lat_deg, lon_deg, alt_m)``; longitude wrapped into [-180, 180).
    """
    r_m, r_n = earth_radii_m(origin.lat_deg)
    cos_lat0 = math.cos(math.radians(origin.lat_deg))
    # lat = lat0 + north / R_M
    lat = origin.lat_deg + np.degrees(_f64(y_m) / r_m)
    # lon = lon0 + east / (R_N cos lat0)
    lon = origin.lon_deg + np.degrees(_f64(x_m) / (r_n * cos_lat0))
    lon = _wrap_deg(lon)
    # alt = alt0 + altitude
    alt = origin.alt_m + _f64(altitude_m)
    return _bcast(lat, lon, alt)


def geodetic_to_area(
    lat_deg: ArrayLike, lon_deg: ArrayLike, alt_m: ArrayLike, origin: GeodeticOrigin
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """WGS-84 geodetic point(s) to the area frame, flat-earth at ``origin``.

    Inverse of :func:`area_to_geodetic`: ``y = R_M dlat``, ``x = R_N cos(lat0) dlon`` with
    ``dlon`` wrapped into [-180, 180) degrees, ``altitude = alt - alt0``.

    Returns:
        ``(x_m, y_m, altitude_m)``.
    """
    r_m, r_n = earth_radii_m(origin.lat_deg)
    cos_lat0 = math.cos(math.radians(origin.lat_deg))
    dlat = _f64(lat_deg) - origin.lat_deg
    dlon = _wrap_deg(_f64(lon_deg) - origin.lon_deg)
    y = np.radians(dlat) * r_m
    x = np.radians(dlon) * (r_n * cos_lat0)
    return _bcast(x, y, _f64(alt_m) - origin.alt_m)


@dataclass(frozen=True)
class GeodeticOrigin:
    """WGS-84 position of the area frame's origin (area point ``(0, 0)`` on the ground).

    Attributes:
        lat_deg: Latitude (deg), ``|lat| <= 89``.
        lon_deg: Longitude (deg), in [-180, 180].
        alt_m: Altitude of the area's ground plane (m), in the datum the autopilot uses for
            global altitudes (AMSL for ``GLOBAL_POSITION_INT.alt``).
    """

    lat_deg: float
    lon_deg: float
    alt_m: float = 0.0

    def __post_init__(self) -> None:
        for name in ("lat_deg", "lon_deg", "alt_m"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"GeodeticOrigin.{name} must be a finite number, got {v!r}")
        if abs(self.lat_deg) > MAX_ABS_LAT_DEG:
            raise ValueError(
                f"GeodeticOrigin.lat_deg must be within +-{MAX_ABS_LAT_DEG} deg (flat-earth model "
                f"breaks down at the poles), got {self.lat_deg!r}"
            )
        if abs(self.lon_deg) > 180.0:
            raise ValueError(f"GeodeticOrigin.lon_deg must be in [-180, 180], got {self.lon_deg!r}")


@dataclass(frozen=True)
class AreaPlacement:
    """Where one vehicle's area sits on the earth and where its home is in the area.

    Attributes:
        origin: geodetic position of the area frame origin.
        home_area_m: the vehicle's home (origin of its local NED) in the area frame, (x, y) m.

    Example::

        place = AreaPlacement(GeodeticOrigin(47.397742, 8.545594, 488.0), home_area_m=(25, 25))
        n, e, d = place.area_to_ned(30.0, 25.0, 10.0)     # (0, 5, -10)
        lat, lon, alt = place.area_to_geodetic(30.0, 25.0, 10.0)
    """

    origin: GeodeticOrigin
    home_area_m: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        if not isinstance(self.origin, GeodeticOrigin):
            raise ValueError(f"AreaPlacement.origin must be a GeodeticOrigin, got {self.origin!r}")
        try:
            hx, hy = (float(v) for v in self.home_area_m)
        except (TypeError, ValueError):
            raise ValueError(
                f"AreaPlacement.home_area_m must be two numbers (x_m, y_m), got {self.home_area_m!r}"
            ) from None
        if not (math.isfinite(hx) and math.isfinite(hy)):
            raise ValueError(f"AreaPlacement.home_area_m must be finite, got {self.home_area_m!r}")
        object.__setattr__(self, "home_area_m", (hx, hy))

    # -- area <-> NED ---------------------------------------------------------------------
    def area_to_ned(
        self, x_m: ArrayLike, y_m: ArrayLike, altitude_m: ArrayLike
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Area frame -> this vehicle's local NED: ``(north_m, east_m, down_m)``."""
        return area_to_ned(x_m, y_m, altitude_m, self.home_area_m)

    def ned_to_area(
        self, north_m: ArrayLike, east_m: ArrayLike, down_m: ArrayLike
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """This vehicle's local NED -> area frame: ``(x_m, y_m, altitude_m)``."""
        return ned_to_area(north_m, east_m, down_m, self.home_area_m)

    # -- area <-> geodetic ----------------------------------------------------------------
    def area_to_geodetic(
        self, x_m: ArrayLike, y_m: ArrayLike, altitude_m: ArrayLike
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Area frame -> WGS-84: ``(lat_deg, lon_deg, alt_m)``."""
        return area_to_geodetic(x_m, y_m, altitude_m, self.origin)

    def geodetic_to_area(
        self, lat_deg: ArrayLike, lon_deg: ArrayLike, alt_m: ArrayLike
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """WGS-84 -> area frame: ``(x_m, y_m, altitude_m)``."""
        return geodetic_to_area(lat_deg, lon_deg, alt_m, self.origin)

    # -- NED <-> geodetic (through the area frame) ----------------------------------------
    def ned_to_geodetic(
        self, north_m: ArrayLike, east_m: ArrayLike, down_m: ArrayLike
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """This vehicle's local NED -> WGS-84: ``(lat_deg, lon_deg, alt_m)``."""
        return self.area_to_geodetic(*self.ned_to_area(north_m, east_m, down_m))

    def geodetic_to_ned(
        self, lat_deg: ArrayLike, lon_deg: ArrayLike, alt_m: ArrayLike
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """WGS-84 -> this vehicle's local NED: ``(north_m, east_m, down_m)``."""
        return self.area_to_ned(*self.geodetic_to_area(lat_deg, lon_deg, alt_m))

    @property
    def home_geodetic(self) -> tuple[float, float, float]:
        """The home's geodetic position ``(lat_deg, lon_deg, alt_m)`` (on the ground)."""
        lat, lon, alt = self.area_to_geodetic(self.home_area_m[0], self.home_area_m[1], 0.0)
        return float(lat), float(lon), float(alt)

    def with_home(self, home_area_m: tuple[float, float]) -> AreaPlacement:
        """The same area placement for another vehicle with its home at ``home_area_m``."""
        return AreaPlacement(self.origin, home_area_m)
