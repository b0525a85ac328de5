"""The controller's own lattice cell: what the policy thinks the vehicle's position is.

In training an agent's position is always a lattice point: the start plus whole 1 m / 3 m
moves. Onboard the vehicle only approximates it, so the controller keeps the cell itself:

* a decision takes the *commanded* cell as the state (exact lattice, as in training) and
  commands ``cell + delta(action)``, never ``actual + delta``, so small errors never
  accumulate and the vehicle never drifts off the lattice;
* an arrival that is late or short (farther than ``arrival_tol_m`` from the cell at the
  decision) is counted, and the cell is kept: the vehicle is on its way there;
* a vehicle farther than ``resnap_dist_m`` (after a hold, a failsafe, a restart) re-takes the
  nearest lattice point of where it actually is (counted as a resnap), unless the separation
  guard has just flown it off its plan (``resnap=False``: counted in ``kept_deflected``): that
  vehicle is on a detour round a peer, not lost, and the paper's state stays its commanded cell.

Area frame (m). numpy-free: plain floats. Imports only ``mav_sat.onboard.geofence``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from mav_sat.onboard.geofence import nearest_lattice_point

__all__ = ["LatticeCell", "snap"]


def snap(x_m: float, y_m: float, anchor_m: tuple[float, float], spacing_m: float = 1.0) -> tuple[float, float]:
    """Nearest lattice point ``anchor + spacing * (i, j)`` to ``(x_m, y_m)``, unbounded (the
    fence-bounded one is :meth:`mav_sat.onboard.geofence.Geofence.snap_to_lattice`; both are
    :func:`mav_sat.onboard.geofence.nearest_lattice_point` per axis).

    Raises:
        ValueError: for a non-finite point or anchor (the callers pass finite ones).
    """
    sx = nearest_lattice_point(x_m, spacing_m, anchor_m[0])
    sy = nearest_lattice_point(y_m, spacing_m, anchor_m[1])
    if sx is None or sy is None:
        raise ValueError(f"cannot snap ({x_m}, {y_m}) to the {spacing_m} m lattice through {anchor_m}: "
                         f"a finite point and anchor are expected")
    return sx, sy


@dataclass
class LatticeCell:
    """Bookkeeping of the commanded lattice cell.

    Attributes:
        anchor_m: a lattice point (the agents' start).
        spacing_m: lattice spacing (1 m for the paper's 1 m and 3 m moves).
        arrival_tol_m: arrived when within this distance of the cell.
        resnap_dist_m: farther than this, re-take the nearest lattice point.
        cell: current cell (x_m, y_m), or None before :meth:`reset`.
        late: decisions at which the vehicle had not yet arrived (kept the cell).
        resnaps: decisions at which the cell was re-taken from the actual position.
        kept_deflected: decisions farther than ``resnap_dist_m`` at which the cell was kept,
            since the vehicle was on the separation guard's detour.
    """

    anchor_m: tuple[float, float]
    spacing_m: float = 1.0
    arrival_tol_m: float = 0.5
    resnap_dist_m: float = 2.0
    cell: tuple[float, float] | None = None
    late: int = 0
    resnaps: int = 0
    kept_deflected: int = 0

    def reset(self, cell_m: tuple[float, float]) -> None:
        """Start from ``cell_m`` (snapped to the lattice)."""
        self.cell = snap(cell_m[0], cell_m[1], self.anchor_m, self.spacing_m)

    def at_decision(self, actual_m: tuple[float, float] | None, resnap: bool = True) -> tuple[float, float]:
        """The cell to use as the state now, given the vehicle's actual position; ``resnap``
        False keeps the cell however far the vehicle is (it is on a detour)."""
        if self.cell is None:
            if actual_m is None or not all(math.isfinite(v) for v in actual_m):
                self.cell = snap(*self.anchor_m, self.anchor_m, self.spacing_m)
            else:
                self.reset(actual_m)
            assert self.cell is not None
            return self.cell
        if actual_m is not None and all(math.isfinite(v) for v in actual_m):
            d = math.hypot(actual_m[0] - self.cell[0], actual_m[1] - self.cell[1])
            if d > self.resnap_dist_m and resnap:
                self.resnaps += 1
                self.reset(actual_m)
            elif d > self.resnap_dist_m:
                self.kept_deflected += 1
                self.late += 1
            elif d > self.arrival_tol_m:
                self.late += 1
        return self.cell

    def command(self, new_cell_m: tuple[float, float]) -> tuple[float, float]:
        """Record the cell the vehicle was just sent to (snapped: stays on the lattice)."""
        self.cell = snap(new_cell_m[0], new_cell_m[1], self.anchor_m, self.spacing_m)
        return self.cell

    def arrived(self, actual_m: tuple[float, float] | None) -> bool:
        if self.cell is None or actual_m is None:
            return False
        return math.hypot(actual_m[0] - self.cell[0], actual_m[1] - self.cell[1]) <= self.arrival_tol_m
