"""Checks shared by every boundary: config dataclasses, command-line values, messages.

:func:`requirement` is the one check behind every config's ``__post_init__``: it raises a
one-line ``ValueError``::

    need = requirement("invalid TrainConfig")
    need(0 < self.alpha0 <= 1, f"alpha0 must be in (0, 1], got {self.alpha0!r}")
    # ValueError: invalid TrainConfig: alpha0 must be in (0, 1], got 2.0

:func:`parse_lat_lon_alt` reads an origin's ``LAT,LON,ALT`` text, :func:`lat_lon_in_range` is the one
latitude/longitude bound check, for origins given by a
user and for positions that come in MAVLink messages (degE7 values divided by 1e7).

Standard library only: the learning core, the onboard controller and the sitl all import it.
"""

from __future__ import annotations

from collections.abc import Callable

__all__ = ["requirement", "lat_lon_in_range", "parse_lat_lon_alt"]


def requirement(context: str = "") -> Callable[[bool, str], None]:
    """``need(cond, what)``, which raises ``ValueError(f"{context}: {what}")`` (just ``what``
    when ``context`` is empty) unless ``cond`` holds.

    ``what`` should say what was expected, what came and, where it helps, how to fix it.
    """
    prefix = f"{context}: " if context else ""

    def need(cond: bool, what: str) -> None:
        if not cond:
            raise ValueError(prefix + what)

    return need


def lat_lon_in_range(lat_deg: float, lon_deg: float, max_abs_lat_deg: float = 90.0) -> bool:
    """Whether ``|lat_deg| <= max_abs_lat_deg`` and ``|lon_deg| <= 180`` (degrees).

    False for NaN or infinite values. ``max_abs_lat_deg`` below 90 keeps a flat-earth area away
    from the poles, where its east scale ``cos(lat)`` vanishes.
    """
    return abs(lat_deg) <= max_abs_lat_deg and abs(lon_deg) <= 180.0


def parse_lat_lon_alt(text: str, name: str = "--area-origin") -> tuple[float, float, float]:
    """``"LAT,LON,ALT"`` (deg, deg, m) -> three floats, the one reader of a geodetic origin's text
    (the controller's ``area_origin``, the sitl's ``--area-origin``; each checks the ranges
    its own way); ``ValueError`` naming ``name`` for anything but three numbers."""
    try:
        lat, lon, alt = (float(p) for p in str(text).split(","))
    except ValueError:
        raise ValueError(f"{name} must be LAT,LON,ALT (deg, deg, m), got {text!r}") from None
    return lat, lon, alt
