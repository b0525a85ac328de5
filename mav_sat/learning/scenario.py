"""The frozen description of the search-and-track scenario, shared by everything.

Every number of the paper's scenario (Valianti et al., "Cooperative Search and Track of
Rogue Drones using Multiagent Reinforcement Learning") is a field of :class:`Scenario`; no
other module hard-codes one. Positions are in the *area frame*: metres, origin at one corner
of the area, ``x`` east-ish and ``y`` north-ish exactly as in the paper (see ``mav_sat.onboard.frames``
for the mapping to local NED).

Time is discrete: step ``t = 0`` is the start, steps ``t = 1 .. T`` are the decision steps at
which detections are counted, ``dt_s`` seconds apart.

Target model (paper): target ``i`` enters from a side of the area with a uniform coordinate
along that side, flies straight at ``target_speed_m_s`` towards its own point of interest
(POI, uniform in a ``poi_box_m`` square at the centre) and hovers there once it arrives.
Because a target's motion does not depend on the pursuers, its whole trajectory has a closed
form (:func:`target_positions`), used alike by the learning simulator, the optimum planner and
the software-in-the-loop world.

This module imports numpy (and ``mav_sat._util.validate``, standard library) only: it must stay
usable on a companion computer.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Literal, get_args

import numpy as np

from mav_sat._util.validate import requirement

ENV_NAME = "search_track"
ENV_VERSION = 0
ENV_ID = f"{ENV_NAME}_v{ENV_VERSION}"
"""Versioned environment name; every policy records the version it was trained on."""

#: Sides a target can enter from, in the order used by ``target_entry="all_sides"``.
SIDES = ("west", "east", "south", "north")
#: Where targets enter the area (``Scenario.target_entry``).
TargetEntry = Literal["west_east", "all_sides"]
TARGET_ENTRIES: tuple[TargetEntry, ...] = get_args(TargetEntry)


@dataclass(frozen=True)
class Scenario:
    """The scenario. Defaults are the paper's; every field may be changed for scaling studies.

    Attributes:
        area_x_m: Width of the area along x (m).
        area_y_m: Height of the area along y (m).
        dt_s: Duration of one time step (s).
        horizon_steps: Episode length ``T`` in steps.
        n_agents: Number of pursuers ``N``.
        n_targets: Number of rogue drones ``M``.
        agent_start_m: Start position of every pursuer, area frame (m).
        step_lengths_m: Non-zero move lengths; with "stay" they form the paper's
            ``Delta_R = [0, 1, 3]``.
        n_directions: Number of move directions ``N_theta`` (4: +x, +y, -x, -y).
        detection_radius_m: ``R0``: a target is detected when some pursuer is within it
            (distance <= R0).
        target_speed_m_s: Target ground speed (m/s).
        target_hover: Whether a target hovers at its POI once it arrives (else it stops
            being modelled as moving on; same thing for a straight line model).
        poi_box_m: Side of the square, centred on the area, where POIs are drawn (m).
        target_entry: ``"west_east"``: target ``i`` enters from the west side (x = 0) for
            even ``i`` and the east side (x = area_x_m) for odd ``i`` (the paper, M = 2);
            ``"all_sides"``: target ``i`` enters from ``SIDES[i % 4]``.
        share_detections: Whether a target detected by any pursuer is known to all of them
            (the team shares its detections). The paper's agents cooperate through it.
    """

    area_x_m: float = 50.0
    area_y_m: float = 50.0
    dt_s: float = 1.0
    horizon_steps: int = 30
    n_agents: int = 4
    n_targets: int = 2
    agent_start_m: tuple[float, float] = (25.0, 25.0)
    step_lengths_m: tuple[float, ...] = (1.0, 3.0)
    n_directions: int = 4
    detection_radius_m: float = 5.0
    target_speed_m_s: float = 1.0
    target_hover: bool = True
    poi_box_m: float = 10.0
    target_entry: TargetEntry = "west_east"
    share_detections: bool = True
    env_id: str = field(default=ENV_ID)

    def __post_init__(self) -> None:
        need = requirement("invalid Scenario")

        for name in ("area_x_m", "area_y_m", "dt_s", "detection_radius_m"):
            v = getattr(self, name)
            need(isinstance(v, (int, float)) and math.isfinite(v) and v > 0,
                 f"{name} must be a finite number > 0, got {v!r}")
        need(isinstance(self.horizon_steps, int) and self.horizon_steps >= 1,
             f"horizon_steps must be an integer >= 1, got {self.horizon_steps!r}")
        need(isinstance(self.n_agents, int) and self.n_agents >= 1,
             f"n_agents must be an integer >= 1, got {self.n_agents!r}")
        need(isinstance(self.n_targets, int) and self.n_targets >= 1,
             f"n_targets must be an integer >= 1, got {self.n_targets!r}")
        need(self.n_directions == 4,
             f"n_directions must be 4 (+x, +y, -x, -y), got {self.n_directions!r}")
        need(len(self.step_lengths_m) >= 1
             and all(math.isfinite(s) and s > 0 for s in self.step_lengths_m),
             f"step_lengths_m must be positive lengths, got {self.step_lengths_m!r}")
        sx, sy = self.agent_start_m
        need(0 <= sx <= self.area_x_m and 0 <= sy <= self.area_y_m,
             f"agent_start_m {self.agent_start_m!r} is outside the area")
        need(math.isfinite(self.target_speed_m_s) and self.target_speed_m_s >= 0,
             f"target_speed_m_s must be >= 0, got {self.target_speed_m_s!r}")
        need(0 < self.poi_box_m <= min(self.area_x_m, self.area_y_m),
             f"poi_box_m must be in (0, area side], got {self.poi_box_m!r}")
        need(self.target_entry in TARGET_ENTRIES,
             f"target_entry must be one of {TARGET_ENTRIES}, got {self.target_entry!r}")
        need(self.env_id == ENV_ID,
             f"env_id must be {ENV_ID!r} (this code's environment version), got {self.env_id!r}")

    # -- actions -------------------------------------------------------------------------
    @property
    def n_actions(self) -> int:
        """Stay, plus each direction times each step length (9 for the paper)."""
        return 1 + self.n_directions * len(self.step_lengths_m)

    @property
    def action_deltas_m(self) -> np.ndarray:
        """Displacement of each action in the area frame, shape ``(n_actions, 2)`` (m).

        Order: ``stay``, then for each direction in (+x, +y, -x, -y) each step length in
        ``step_lengths_m`` order: ``stay, +x1, +x3, +y1, +y3, -x1, -x3, -y1, -y3``.
        """
        dirs = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])
        rows = [np.zeros(2)]
        for d in dirs:
            for s in self.step_lengths_m:
                rows.append(d * s)
        return np.array(rows, dtype=np.float64)

    @property
    def action_names(self) -> tuple[str, ...]:
        names = ["stay"]
        for d in ("+x", "+y", "-x", "-y"):
            for s in self.step_lengths_m:
                names.append(f"{d}{s:g}")
        return tuple(names)

    @property
    def max_f(self) -> int:
        """Largest possible objective ``F = sum_t sum_i N_t^i``: every target, every step."""
        return self.n_targets * self.horizon_steps

    # -- (de)serialisation -----------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["agent_start_m"] = list(self.agent_start_m)
        d["step_lengths_m"] = list(self.step_lengths_m)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Scenario:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"unknown Scenario field(s) {unknown}; known fields: {sorted(known)}")
        kw = dict(d)
        if "agent_start_m" in kw:
            kw["agent_start_m"] = tuple(float(v) for v in kw["agent_start_m"])
        if "step_lengths_m" in kw:
            kw["step_lengths_m"] = tuple(float(v) for v in kw["step_lengths_m"])
        return cls(**kw)

    def replace(self, **changes: Any) -> Scenario:
        return dataclasses.replace(self, **changes)

    def mismatch(self, other: Scenario) -> list[str]:
        """Fields that differ from ``other``, as ``"name: mine != theirs"`` lines."""
        a, b = self.to_dict(), other.to_dict()
        return [f"{k}: {a[k]!r} != {b[k]!r}" for k in a if a[k] != b[k]]


def paper_scenario(n_agents: int = 4) -> Scenario:
    """The paper's scenario with ``n_agents`` pursuers (the paper uses 2 and 4)."""
    return Scenario(n_agents=n_agents)


# -- targets -----------------------------------------------------------------------------
def target_positions(
    scenario: Scenario, starts_m: np.ndarray, pois_m: np.ndarray, t_s: float | np.ndarray
) -> np.ndarray:
    """Closed-form target positions at time(s) ``t_s`` (s), area frame (m).

    ``p(t) = p0 + u * speed * min(t, |poi - p0| / speed)`` with ``u`` the unit vector from
    the start ``p0`` to the POI: a straight flight at constant speed, then a hover at the
    POI (``target_hover``). Without hover the target keeps flying along ``u``.

    Args:
        starts_m: ``(..., M, 2)`` start positions.
        pois_m: ``(..., M, 2)`` POI positions.
        t_s: scalar time or array of times, shape ``(K,)``.

    Returns:
        ``(..., M, 2)`` for a scalar time, ``(K, ..., M, 2)`` for an array of times.
    """
    starts = np.asarray(starts_m, dtype=np.float64)
    pois = np.asarray(pois_m, dtype=np.float64)
    delta = pois - starts
    dist = np.linalg.norm(delta, axis=-1, keepdims=True)
    unit = np.divide(delta, dist, out=np.zeros_like(delta), where=dist > 0)
    t = np.asarray(t_s, dtype=np.float64)
    travel = scenario.target_speed_m_s * t.reshape(t.shape + (1,) * starts.ndim)
    if scenario.target_hover:
        travel = np.minimum(travel, dist)
    return starts + unit * travel


def target_trajectories(scenario: Scenario, starts_m: np.ndarray, pois_m: np.ndarray) -> np.ndarray:
    """Target positions at every step ``t = 0..T``: shape ``(E, T + 1, M, 2)`` for
    ``(E, M, 2)`` starts and POIs (area frame, m)."""
    steps = np.arange(scenario.horizon_steps + 1) * scenario.dt_s
    traj = target_positions(scenario, starts_m, pois_m, steps)  # (T+1, E, M, 2)
    return np.ascontiguousarray(np.moveaxis(traj, 0, 1))
