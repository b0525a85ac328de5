"""One decision: state features, the policy's greedy legal action, the lattice setpoint, the
geofence. Pure computation, no I/O: the loop (``controller.loop``) feeds it, the latency
benchmark (``tools/bench_latency.py``) times it, the property test attacks it.

State, exactly as in training (``mav_sat.learning.features``: ``agent_features``, the row of
``team_features`` for this agent), float64:

* own position = the controller's own lattice cell (exact lattice);
* other agents = peers' reported positions snapped to the nearest lattice point;
* known targets = own confirmed tracks detected in the latest scan plus the peers' reports
  for this decision, merged when closer than ``merge_radius_m``; positions = estimates.
* with a policy of the ``paper+step`` feature set, the 19th number: the step index of the
  state, ``k - 1`` for decision ``k`` of the episode (the caller's episode clock gives it).

The setpoint is ``cell + delta(action)`` and then passes :meth:`mav_sat.onboard.geofence.Geofence.clamp`
(area box shrunk by the fence margin, and the altitude band) whatever came in: a non-finite
cell, an out-of-range action or a policy error gives "stay" at the last safe setpoint, never
a point outside the fence. The new *cell* stays the policy's (``Decision.cell``, on the paper's
lattice, boundary cells included): a cell within the margin of a side is flown at
:meth:`DecisionMaker.target_of` it, ``fence_margin_m`` inside, so the vehicle's overshoot
stays inside the area while the policy's state is what it was trained on.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from mav_sat.learning.features import N_FEATURES, agent_features
from mav_sat.onboard.controller.lattice import snap
from mav_sat.onboard.geofence import ClampResult, Geofence
from mav_sat.onboard.swarm import merge_points
from mav_sat.policy import Policy

log = logging.getLogger(__name__)

__all__ = ["Decision", "DecisionMaker"]

#: Points farther than this from the area origin are garbage, not positions (m).
MAX_ABS_COORD_M = 1.0e6


@dataclass(frozen=True)
class Decision:
    """Attributes:
        action: index into the scenario's actions (0 = stay).
        cell: the new lattice cell (area frame, m) before the fence.
        setpoint: the fenced setpoint (area frame, m), always finite and inside.
        features: the state features used (18, or 19 with the step feature).
        n_known: known targets in the state.
        n_peers: peers in the state.
    """

    action: int
    cell: tuple[float, float]
    setpoint: ClampResult
    features: np.ndarray
    n_known: int
    n_peers: int


def _finite_points(points: object) -> np.ndarray:
    try:
        a = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    except (TypeError, ValueError):
        return np.zeros((0, 2))
    with np.errstate(invalid="ignore"):
        ok = np.all(np.isfinite(a) & (np.abs(a) <= MAX_ABS_COORD_M), axis=1)
    return a[ok]


class DecisionMaker:
    """Features -> policy -> lattice setpoint -> geofence, for agent ``agent`` of ``policy``.

    Args:
        policy: the team policy (agent ``agent``'s weights are used).
        agent: index of this agent in the team.
        fence: the geofence every setpoint passes.
        altitude_m: flight altitude (area frame, above home ground).
        merge_radius_m: known targets closer than this are merged.
    """

    def __init__(self, policy: Policy, agent: int, fence: Geofence, altitude_m: float,
                 merge_radius_m: float = 2.0) -> None:
        if not 0 <= agent < policy.n_agents:
            raise ValueError(f"agent {agent} is not in the policy's team 0..{policy.n_agents - 1}")
        self.policy = policy
        self.agent = agent
        self.fence = fence
        self.altitude_m = float(altitude_m)
        self.merge_radius_m = merge_radius_m
        sc = policy.scenario
        self.anchor = (float(sc.agent_start_m[0]), float(sc.agent_start_m[1]))
        self.deltas = sc.action_deltas_m
        self.n_actions = sc.n_actions
        c = fence.clamp(self.anchor[0], self.anchor[1], self.altitude_m)
        self.last_safe: tuple[float, float, float] = (c.x_m, c.y_m, c.altitude_m)
        self.errors = 0
        # 18 numbers (the paper's) or 19 (paper+step); a stand-in without the attribute is the paper's
        self.n_features = int(getattr(policy, "n_features", N_FEATURES))
        self.uses_step = self.n_features > N_FEATURES
        # warm-up: with numba installed the first call compiles; never during a flight
        self._own_features(np.array([self.anchor, self.anchor]), np.array([self.anchor]), 0)

    def _own_features(self, agents: np.ndarray, targets: np.ndarray, step: int | None) -> np.ndarray:
        """Row 0 of ``team_features(agents, targets, all known, step=...)``: only our own row is
        needed, so only it is computed (``agent_features`` is the one definition both use)."""
        out = np.empty(self.n_features)
        agent_features(0, np.ascontiguousarray(agents, dtype=np.float64),
                       np.ascontiguousarray(targets, dtype=np.float64).reshape(-1, 2),
                       np.ones(targets.shape[0], dtype=np.bool_), float(self.policy.empty_distance_m), out)
        if self.uses_step:
            if step is None:
                raise ValueError("this policy's state has the step feature: the decision needs its step index")
            out[N_FEATURES] = float(step)
        return out

    def known_targets(self, own_points: object, peer_points: object) -> np.ndarray:
        """Merge own detected track positions with the peers' reported ones, ``(K, 2)``."""
        pts = [tuple(p) for p in _finite_points(own_points)] + [tuple(p) for p in _finite_points(peer_points)]
        return merge_points(pts, self.merge_radius_m)

    def fence_point(self, x_m: float, y_m: float) -> ClampResult:
        """The fenced setpoint at the flight altitude; remembers it as the last safe one."""
        c = self.fence.clamp(x_m, y_m, self.altitude_m, fallback=self.last_safe)
        self.last_safe = (c.x_m, c.y_m, c.altitude_m)
        return c

    def target_of(self, cell: Sequence[float]) -> tuple[float, float]:
        """Where the vehicle is sent for the lattice cell ``cell``: the cell itself, or, for a
        cell within the fence margin of a side, the nearest point ``margin_m`` inside it (the
        cell stays the policy's: a cell on the area's edge is a legal cell of the paper's
        lattice; only the vehicle keeps clear of the edge, by the margin that absorbs its
        overshoot). Pure: does not touch ``last_safe``."""
        c = self.fence.clamp(float(cell[0]), float(cell[1]), self.altitude_m, fallback=self.last_safe)
        return c.x_m, c.y_m

    def in_area(self, cell: Sequence[float]) -> bool:
        """Whether ``cell`` lies in the policy's area (the paper's lattice: boundary included)."""
        x, y = float(cell[0]), float(cell[1])
        return 0.0 <= x <= self.fence.area_x_m and 0.0 <= y <= self.fence.area_y_m

    def decide(self, own_cell: Sequence[float], peers_xy: object, targets_xy: object,
               step: int | None = None) -> Decision:
        """The decision at the current state (see module docstring); ``step``, the step index of
        the state, is needed (and used) only by a policy with the step feature."""
        try:
            cx, cy = (float(own_cell[0]), float(own_cell[1]))
        except (TypeError, ValueError, IndexError):
            cx = cy = math.nan
        if not (abs(cx) <= MAX_ABS_COORD_M and abs(cy) <= MAX_ABS_COORD_M):
            cx = cy = math.nan
        peers = _finite_points(peers_xy)
        peers = np.array([snap(px, py, self.anchor) for px, py in peers], dtype=np.float64).reshape(-1, 2)
        targets = _finite_points(targets_xy)
        action = 0
        feats = np.zeros(self.n_features)
        if math.isfinite(cx) and math.isfinite(cy):
            agents = np.vstack([[cx, cy], peers])
            try:
                feats = self._own_features(agents, targets, step)
                legal = self.policy.legal_mask(np.array([cx, cy]))
                action = int(self.policy.greedy_action(self.agent, feats, legal))
            except (ValueError, FloatingPointError, IndexError) as exc:
                self.errors += 1
                log.warning("decision failed (%s): staying", exc)
                action = 0
        if not 0 <= action < self.n_actions:
            self.errors += 1
            action = 0
        if math.isfinite(cx) and math.isfinite(cy):
            new = (cx + float(self.deltas[action, 0]), cy + float(self.deltas[action, 1]))
        else:
            new = (self.last_safe[0], self.last_safe[1])
        sp = self.fence_point(new[0], new[1])
        return Decision(action, new, sp, feats, int(targets.shape[0]), int(peers.shape[0]))
