"""The lattice of agent positions, its time-expanded reachability, and target coverage masks.

Agents start at ``scenario.agent_start_m`` and every action moves by one of
``scenario.action_deltas_m``, so the positions an agent can ever occupy lie on the lattice
``start + unit * Z^2`` (area frame, m), where ``unit`` is the largest length dividing every
step length. Only the cells inside the area ``[0, area_x_m] x [0, area_y_m]`` exist: a move
that would leave the area is illegal, exactly as in the learning simulator.

Coverage uses the scoring definition of :mod:`mav_sat.learning.rewards` bit for bit: cell ``p``
covers target ``i`` at step ``t`` when ``(x_p - x_i)^2 + (y_p - y_i)^2 <= R0 * R0`` in
float64, the same operations in the same order as :func:`mav_sat.learning.rewards.detection_matrix`.

numpy only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction

import numpy as np

from mav_sat.learning.scenario import Scenario

#: Largest lattice (cells) the optimum planner accepts; a finer one is almost surely a typo.
MAX_CELLS = 1_000_000
_TOL = 1e-9


@dataclass(frozen=True)
class Lattice:
    """Agent positions as a grid of cells.

    Attributes:
        x_m: ``(nx,)`` x coordinate of each column of cells, area frame (m).
        y_m: ``(ny,)`` y coordinate of each row of cells, area frame (m).
        start: ``(ix, iy)`` cell of ``scenario.agent_start_m``.
        moves: ``(n_actions, 2)`` cell offsets of the actions, in ``action_deltas_m`` order
            (row 0 is "stay").
        unit_m: Cell size (m).
    """

    x_m: np.ndarray
    y_m: np.ndarray
    start: tuple[int, int]
    moves: np.ndarray
    unit_m: float

    @property
    def shape(self) -> tuple[int, int]:
        return (len(self.x_m), len(self.y_m))

    def positions_m(self, cells: np.ndarray) -> np.ndarray:
        """Area-frame positions (m) of integer cells ``(..., 2)``."""
        cells = np.asarray(cells)
        return np.stack([self.x_m[cells[..., 0]], self.y_m[cells[..., 1]]], axis=-1)


def grid_unit_m(step_lengths_m: tuple[float, ...]) -> float:
    """The largest length that divides every step length (their rational gcd).

    Raises:
        ValueError: if the step lengths have no common grid (e.g. 1 and sqrt(2)).
    """
    fracs = []
    for s in step_lengths_m:
        fr = Fraction(s).limit_denominator(1000)  # grids down to 1 mm
        if abs(float(fr) - s) > _TOL * max(1.0, abs(s)):
            raise ValueError(
                f"step lengths {tuple(step_lengths_m)} m are not on a common grid (step {s!r} "
                f"is not a multiple of any unit shared with the others); the optimum planner "
                f"needs commensurable step lengths, e.g. (1, 3) or (0.5, 1.5)")
        fracs.append(fr)
    den = math.lcm(*(f.denominator for f in fracs))
    num = math.gcd(*(int(f * den) for f in fracs))
    return float(Fraction(num, den))


def build_lattice(scenario: Scenario) -> Lattice:
    """The lattice ``start + unit * Z^2`` clipped to the area (see module docstring).

    Raises:
        ValueError: if the step lengths have no common grid, or the lattice would have more
            than :data:`MAX_CELLS` cells.
    """
    unit = grid_unit_m(scenario.step_lengths_m)
    sx, sy = (float(v) for v in scenario.agent_start_m)
    left = math.floor(sx / unit + _TOL)
    right = math.floor((scenario.area_x_m - sx) / unit + _TOL)
    down = math.floor(sy / unit + _TOL)
    up = math.floor((scenario.area_y_m - sy) / unit + _TOL)
    nx, ny = left + right + 1, down + up + 1
    if nx * ny > MAX_CELLS:
        raise ValueError(
            f"the agents' lattice would have {nx} x {ny} cells (unit {unit:g} m from step "
            f"lengths {scenario.step_lengths_m}), more than the {MAX_CELLS} the optimum planner "
            f"accepts; use coarser step lengths or a smaller area")
    x_m = np.clip(sx + unit * (np.arange(nx) - left), 0.0, scenario.area_x_m)
    y_m = np.clip(sy + unit * (np.arange(ny) - down), 0.0, scenario.area_y_m)
    x_m[left], y_m[down] = sx, sy
    moves = np.rint(scenario.action_deltas_m / unit).astype(np.int64)
    return Lattice(x_m=x_m, y_m=y_m, start=(left, down), moves=moves, unit_m=unit)


# -- shifted maxima over the moves -----------------------------------------------------------
def _slices(d: int, n: int) -> tuple[slice, slice]:
    """(destination, source) slices along one axis for a move of ``d`` cells."""
    if d >= 0:
        return slice(d, n), slice(0, n - d)
    return slice(0, n + d), slice(-d, n)


def dilate_max(v: np.ndarray, moves: np.ndarray, reverse: bool = False) -> np.ndarray:
    """``out[..., p] = max over moves d of v[..., p - d]`` (``p + d`` if ``reverse``).

    Moves that would leave the grid contribute nothing. ``v`` has the grid in its last two
    axes; works for bool (logical or) and integer (max) arrays alike. The stay move is
    assumed to be among ``moves``.
    """
    out = v.copy()
    nx, ny = v.shape[-2:]
    sign = -1 if reverse else 1
    for dx, dy in moves:
        dx, dy = sign * int(dx), sign * int(dy)
        if dx == 0 and dy == 0:
            continue
        (xd, xs), (yd, ys) = _slices(dx, nx), _slices(dy, ny)
        np.maximum(out[..., xd, yd], v[..., xs, ys], out=out[..., xd, yd])
    return out


def reach_masks(lattice: Lattice, horizon_steps: int) -> np.ndarray:
    """``reach[t, ix, iy]``: the cell can be occupied at step ``t`` (``t = 0..T``)."""
    reach = np.zeros((horizon_steps + 1, *lattice.shape), dtype=bool)
    reach[0][lattice.start] = True
    for t in range(1, horizon_steps + 1):
        reach[t] = dilate_max(reach[t - 1], lattice.moves)
    return reach


def coverage_masks(lattice: Lattice, targets_m: np.ndarray, radius_m: float) -> np.ndarray:
    """``cover[..., t, i, ix, iy]``: the cell is within ``radius_m`` of target ``i`` at ``t``.

    Args:
        targets_m: ``(..., T + 1, M, 2)`` target positions (area frame, m).

    The test is the one of :func:`mav_sat.learning.rewards.detection_matrix`, evaluated with the same
    float64 operations so that re-scoring a returned trajectory gives exactly the same F.
    """
    tg = np.asarray(targets_m, dtype=np.float64)
    dx2 = (lattice.x_m - tg[..., 0, None]) ** 2  # (..., T+1, M, nx)
    dy2 = (lattice.y_m - tg[..., 1, None]) ** 2  # (..., T+1, M, ny)
    return dx2[..., :, None] + dy2[..., None, :] <= radius_m * radius_m


def backtrack_to(lattice: Lattice, reach: np.ndarray, t: int, cell: tuple[int, int]) -> np.ndarray:
    """A legal path of cells ``(t + 1, 2)`` from the start at step 0 to ``cell`` at step ``t``.

    ``reach`` is :func:`reach_masks`; the cell must be reachable at ``t``.
    """
    nx, ny = lattice.shape
    path = np.empty((t + 1, 2), dtype=np.int64)
    px, py = cell
    for s in range(t, 0, -1):
        path[s] = (px, py)
        for dx, dy in lattice.moves:
            qx, qy = px - int(dx), py - int(dy)
            if 0 <= qx < nx and 0 <= qy < ny and reach[s - 1, qx, qy]:
                px, py = qx, qy
                break
        else:  # pragma: no cover - reach masks guarantee a predecessor
            raise RuntimeError(f"cell {cell} is not reachable at step {t}")
    path[0] = (px, py)
    return path
