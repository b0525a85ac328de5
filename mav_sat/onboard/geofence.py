"""Geofence: the last gate before a setpoint leaves the controller.

Whatever the policy, the tracker or a message says, the controller never commands a point
outside the area or the altitude band. :class:`Geofence` enforces that in the area frame
(``x`` East, ``y`` North, ``altitude_m`` up; metres; see ``mav_sat.onboard.frames``)::

    x_min = margin <= x <= area_x - margin = x_max
    y_min = margin <= y <= area_y - margin = y_max
    alt_min        <= alt <= alt_max

:meth:`Geofence.clamp` never raises on any float input and always returns a finite point
inside the fence: a finite point outside is projected onto the box (per coordinate), a point
with any NaN or infinite coordinate is replaced as a whole by the caller's fallback (e.g. the
last safe setpoint), itself clamped, or by the fence centre if the fallback is unusable.

:meth:`Geofence.snap_to_lattice` gives the nearest legal cell of the agents' move lattice
(the paper's agents move in 1 m and 3 m steps from a common start, so they live on a 1 m
lattice anchored at the start). Its per-axis rule, :func:`nearest_lattice_point`, is the one
lattice snap of the onboard code (the controller's ``lattice.snap`` is it, unbounded).

Validation is in ``__init__`` (``ValueError`` naming what was expected); the methods trust
the fence and distrust their inputs. Pure Python ``math`` on the scalar path for latency;
numpy only for :meth:`Geofence.clamp_many`.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["Geofence", "ClampResult", "nearest_lattice_point"]


@dataclass(frozen=True)
class ClampResult:
    """A setpoint after the geofence.

    Attributes:
        x_m, y_m, altitude_m: the safe point, area frame (m); always finite and inside.
        clamped: True when the input was changed (outside, or not finite).
        used_fallback: True when the input was not finite and the fallback (or the fence
            centre) was used instead.
    """

    x_m: float
    y_m: float
    altitude_m: float
    clamped: bool
    used_fallback: bool = False

    def __iter__(self) -> Iterator[float | bool]:
        """Unpacks as ``(x_m, y_m, altitude_m, clamped)``."""
        return iter((self.x_m, self.y_m, self.altitude_m, self.clamped))


def _as_float(v: object) -> float:
    """``float(v)``, or NaN for anything that is not a real number (never raises)."""
    try:
        f = float(v)  # type: ignore[arg-type]
    except (TypeError, ValueError, OverflowError):
        return math.nan
    return f


def _clip(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else hi if v > hi else v


def nearest_lattice_point(v_m: float, spacing_m: float, anchor_m: float,
                          lo_m: float = -math.inf, hi_m: float = math.inf) -> float | None:
    """The one lattice snap, along one axis: the nearest ``anchor_m + spacing_m * k``
    (integer ``k``) to ``v_m`` inside ``[lo_m, hi_m]`` (m; unbounded by default).

    ``k = round((v_m - anchor_m) / spacing_m)``, then clamped to the indices of the points
    inside the bounds (1e-9 index tolerance), so the result stays on the lattice. Returns None
    when no lattice point lies inside the bounds, or for a non-finite input or overflow.
    ``spacing_m`` must be positive (callers check it). Used by
    :meth:`Geofence.snap_to_lattice` (the fence's box) and, unbounded, by
    ``mav_sat.onboard.controller.lattice.snap``.
    """
    try:
        k_lo = -math.inf if lo_m == -math.inf else math.ceil((lo_m - anchor_m) / spacing_m - 1e-9)
        k_hi = math.inf if hi_m == math.inf else math.floor((hi_m - anchor_m) / spacing_m + 1e-9)
        if k_lo > k_hi:
            return None
        k = round((v_m - anchor_m) / spacing_m)
    except (OverflowError, ValueError):
        return None
    if k < k_lo:  # (k_lo, k_hi are whole numbers when they bind: finite bounds)
        k = int(k_lo)
    elif k > k_hi:
        k = int(k_hi)
    # Guard the 1e-9 index tolerance against floating point landing just outside.
    out = _clip(anchor_m + spacing_m * k, lo_m, hi_m)
    return out if math.isfinite(out) else None


@dataclass(frozen=True)
class Geofence:
    """Box fence in the area frame with an altitude band.

    Attributes:
        area_x_m: Area width along x (East), m (> 0).
        area_y_m: Area height along y (North), m (> 0).
        alt_min_m: Lowest allowed altitude above the area ground plane, m.
        alt_max_m: Highest allowed altitude, m (>= alt_min_m).
        margin_m: Keep-out distance from each side of the area, m (>= 0; the remaining
            box must not be empty).
    """

    area_x_m: float
    area_y_m: float
    alt_min_m: float
    alt_max_m: float
    margin_m: float = 0.0

    def __post_init__(self) -> None:
        for name in ("area_x_m", "area_y_m", "alt_min_m", "alt_max_m", "margin_m"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"Geofence.{name} must be a finite number, got {v!r}")
        if self.area_x_m <= 0 or self.area_y_m <= 0:
            raise ValueError(
                f"Geofence area must be > 0 on both axes, got {self.area_x_m!r} x {self.area_y_m!r} m"
            )
        if self.margin_m < 0:
            raise ValueError(f"Geofence.margin_m must be >= 0, got {self.margin_m!r}")
        if 2 * self.margin_m > min(self.area_x_m, self.area_y_m):
            raise ValueError(
                f"Geofence.margin_m {self.margin_m!r} leaves no room in a "
                f"{self.area_x_m!r} x {self.area_y_m!r} m area; use margin_m <= "
                f"{min(self.area_x_m, self.area_y_m) / 2!r}"
            )
        if self.alt_min_m > self.alt_max_m:
            raise ValueError(
                f"Geofence.alt_min_m {self.alt_min_m!r} must be <= alt_max_m {self.alt_max_m!r}"
            )

    # -- bounds ----------------------------------------------------------------------------
    @property
    def x_bounds_m(self) -> tuple[float, float]:
        return float(self.margin_m), float(self.area_x_m - self.margin_m)

    @property
    def y_bounds_m(self) -> tuple[float, float]:
        return float(self.margin_m), float(self.area_y_m - self.margin_m)

    @property
    def centre(self) -> tuple[float, float, float]:
        """The fence centre ``(x, y, alt)``: the fallback of last resort."""
        return (
            0.5 * self.area_x_m,
            0.5 * self.area_y_m,
            0.5 * (self.alt_min_m + self.alt_max_m),
        )

    @classmethod
    def from_scenario(
        cls, scenario: object, alt_min_m: float, alt_max_m: float, margin_m: float = 0.0
    ) -> Geofence:
        """The fence of a ``mav_sat.learning.scenario.Scenario`` area (duck-typed: ``area_x_m``,
        ``area_y_m``)."""
        return cls(
            float(scenario.area_x_m),  # type: ignore[attr-defined]
            float(scenario.area_y_m),  # type: ignore[attr-defined]
            alt_min_m,
            alt_max_m,
            margin_m,
        )

    def contains(self, x_m: float, y_m: float, altitude_m: float) -> bool:
        """True when the point is finite and inside the fence (boundary included)."""
        x, y, a = _as_float(x_m), _as_float(y_m), _as_float(altitude_m)
        x0, x1 = self.x_bounds_m
        y0, y1 = self.y_bounds_m
        # NaN compares False, so a NaN coordinate is never inside.
        return x0 <= x <= x1 and y0 <= y <= y1 and self.alt_min_m <= a <= self.alt_max_m

    # -- clamping --------------------------------------------------------------------------
    def clamp(
        self,
        x_m: float,
        y_m: float,
        altitude_m: float,
        fallback: tuple[float, float, float] | None = None,
    ) -> ClampResult:
        """The nearest point inside the fence (per-coordinate projection onto the box).

        Args:
            x_m, y_m, altitude_m: the requested setpoint, area frame (m). Anything.
            fallback: point to use when the request has a NaN or infinite coordinate, e.g.
                the last safe setpoint. It is clamped in turn; if it is missing or not
                finite the fence centre is used.

        Returns:
            A :class:`ClampResult`, unpackable as ``(x, y, alt, clamped)``. Never raises.
        """
        x, y, a = _as_float(x_m), _as_float(y_m), _as_float(altitude_m)
        x0, x1 = self.x_bounds_m
        y0, y1 = self.y_bounds_m
        if math.isfinite(x) and math.isfinite(y) and math.isfinite(a):
            cx = _clip(x, x0, x1)
            cy = _clip(y, y0, y1)
            ca = _clip(a, self.alt_min_m, self.alt_max_m)
            return ClampResult(cx, cy, ca, clamped=(cx != x or cy != y or ca != a))
        fx, fy, fa = self._fallback_point(fallback)
        return ClampResult(fx, fy, fa, clamped=True, used_fallback=True)

    def _fallback_point(self, fallback: object) -> tuple[float, float, float]:
        if fallback is not None:
            try:
                fx, fy, fa = (_as_float(v) for v in fallback)  # type: ignore[attr-defined]
            except (TypeError, ValueError):
                fx = fy = fa = math.nan
            if math.isfinite(fx) and math.isfinite(fy) and math.isfinite(fa):
                x0, x1 = self.x_bounds_m
                y0, y1 = self.y_bounds_m
                return (
                    _clip(fx, x0, x1),
                    _clip(fy, y0, y1),
                    _clip(fa, self.alt_min_m, self.alt_max_m),
                )
        return self.centre

    def clamp_many(
        self, points: ArrayLike, fallback: tuple[float, float, float] | None = None
    ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """Vectorised :meth:`clamp` over ``(K, 3)`` points ``(x, y, alt)``.

        Returns:
            ``(safe (K, 3), clamped (K,))``. Rows with a non-finite coordinate get the
            (clamped) fallback.
        """
        p = np.array(points, dtype=np.float64, ndmin=2).reshape(-1, 3)
        lo = np.array([self.x_bounds_m[0], self.y_bounds_m[0], self.alt_min_m])
        hi = np.array([self.x_bounds_m[1], self.y_bounds_m[1], self.alt_max_m])
        finite = np.all(np.isfinite(p), axis=1)
        with np.errstate(invalid="ignore"):
            safe = np.clip(p, lo, hi)
        safe[~finite] = self._fallback_point(fallback)
        clamped = ~finite | np.any(safe != p, axis=1)
        return safe, clamped

    # -- lattice ---------------------------------------------------------------------------
    def snap_to_lattice(
        self,
        x_m: float,
        y_m: float,
        spacing_m: float = 1.0,
        anchor_m: tuple[float, float] = (0.0, 0.0),
        fallback: tuple[float, float] | None = None,
    ) -> tuple[float, float, bool]:
        """Nearest lattice cell inside the fence's horizontal box.

        Lattice cells are ``anchor + spacing * (i, j)`` for integers ``i, j`` (e.g. anchor
        = the agents' start (25, 25), spacing 1 m for the paper's 1 m / 3 m moves). The
        request is rounded to the nearest cell, then the cell index is clamped to the
        cells inside ``[x_min, x_max] x [y_min, y_max]``.

        Args:
            spacing_m: lattice spacing (m); a non-finite or non-positive spacing, or an
                unusable anchor, disables snapping (plain clamp).
            fallback: horizontal point used for a non-finite request (then clamped and
                snapped); the fence centre when missing.

        Returns:
            ``(x_m, y_m, changed)``: a finite point inside the fence; ``changed`` is True
            when it differs from the request. Never raises. If no lattice cell lies inside
            the fence along an axis (spacing wider than the box), that coordinate is only
            clamped.
        """
        x, y = _as_float(x_m), _as_float(y_m)
        if not (math.isfinite(x) and math.isfinite(y)):
            fb = None if fallback is None else (*tuple(fallback)[:2], self.alt_min_m)
            fx, fy, _ = self._fallback_point(fb)
            sx, sy, _ = self.snap_to_lattice(fx, fy, spacing_m, anchor_m)
            return sx, sy, True
        s = _as_float(spacing_m)
        try:
            ax, ay = (_as_float(v) for v in anchor_m)
        except (TypeError, ValueError):
            ax = ay = math.nan
        ok = math.isfinite(s) and s > 0 and math.isfinite(ax) and math.isfinite(ay)
        snap_x = nearest_lattice_point(x, s, ax, *self.x_bounds_m) if ok else None
        snap_y = nearest_lattice_point(y, s, ay, *self.y_bounds_m) if ok else None
        sx = _clip(x, *self.x_bounds_m) if snap_x is None else snap_x
        sy = _clip(y, *self.y_bounds_m) if snap_y is None else snap_y
        return sx, sy, (sx != x or sy != y)

