"""Horizontal separation between the team's vehicles: start slots, and a guard on every setpoint.

The altitude layers (``alt_layer_m``) keep the vehicles apart vertically; this keeps them apart
horizontally as well, by ``sep_m`` (``ControllerConfig.horizontal_separation_m``), without
touching the paper's model: in its simulator agents may share a cell, and the policy's state
(the lattice cell, the cell each report carries) stays the paper's. Only the point flown moves.

* **Start slots.** At the start cell, where the paper puts every agent, agent ``K`` of ``N``
  waits at ``start + r (cos(2 pi K / N), sin(2 pi K / N))``, ``N`` points on a circle
  (counter-clockwise from east, x) of radius ``r = (sep + SLOT_CLEARANCE_M) / (2 sin(pi / N))``:
  neighbours are ``SLOT_CLEARANCE_M`` farther apart than ``sep`` (so that a neighbour's hover, a
  few dm off its slot, does not push a vehicle off its own), and none is more than ``r`` from
  the cell the policy starts from (``N = 1``: the start itself). The sitl world's readiness
  rule mirrors it (``sitl/world.py``, from this description).
* **The guard**, on every setpoint inside the fence, at every send (about 10 Hz). Priority is
  the agent index: agent ``K`` yields to agents ``0..K-1``; agent 0 never yields, so no two
  vehicles dodge the same way and no one waits for another in a circle. A higher-priority peer
  ``j`` is a motion from its reported position ``p_j`` to its shared setpoint ``s_j`` (``p_j``
  while no setpoint came). A point ``c`` for this vehicle, now at ``q``, is *clear* of ``j`` when

  - ``|c - s_j| >= sep`` and ``|c - p_j| >= sep`` (apart where ``j`` goes and where it still is), and
  - the closest approach of the motions ``q -> c`` and ``p_j -> s_j`` over one common interval,
    ``min_t |(q + t (c - q)) - (p_j + t (s_j - p_j))|`` for ``t`` in ``[0, 1]``, is at least
    ``min(sep, |q - p_j|)``: the paths never bring the two closer than they are now.

  A lower-priority peer (index above ``K``) counts only where it stands: the path ``q -> c``
  must keep ``min(sep, |q - p_j|)`` from its position ``p_j`` (this vehicle never flies into
  one; where two plans meet, the lower-priority vehicle is the one that moves).

  The planned point is flown when it is clear of every peer in this sense. Else the candidate
  nearest the plan among points inside the fence on rings around the plan and around the
  vehicle (radii ``sep/4, sep/2, ..., RINGS * sep/4``, ``BEARINGS`` bearings each; those around
  the vehicle let it step round a peer that stands between it and the plan) that is clear by
  ``sep + HYSTERESIS_M``; the point flown before is kept instead while it is still clear, no
  more than ``HYSTERESIS_M`` farther from the plan, and not yet reached (within ``ARRIVED_M``):
  a peer's next position report, a few cm off, does not make it jump, and once there the
  vehicle steps on round the peer. If no candidate is clear, the one that keeps the largest
  worst-case distance (counted as unresolved). The lower-priority peers do the same against us.

Distances are horizontal, in the area frame (m); altitude plays no part (a vehicle descending
or climbing through a layer still keeps ``sep``). Pure computation: no I/O, imports only numpy
and ``mav_sat.onboard.geofence``.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from mav_sat.onboard.geofence import Geofence

__all__ = ["PeerPlan", "Resolution", "Separation", "closest_approach_m", "slot_offset_m"]

#: Rings of candidate points around a plan that is not clear (radii sep/4 .. RINGS * sep/4).
RINGS = 16
#: Candidate bearings on each ring.
BEARINGS = 16
#: Distances compare with this tolerance (m): a slot exactly ``sep`` from its neighbour is clear.
TOL_M = 1e-6
#: The start slots are this much farther apart than the separation (m).
SLOT_CLEARANCE_M = 0.5
#: A new deflection is clear by this much more than the separation (m).
HYSTERESIS_M = 0.25
#: Waypoints round each peer for a detour, and how far beyond its widening they lie (m).
DETOUR_POINTS = 12
DETOUR_SPACE_M = 0.3
#: A deflected point is kept only until the vehicle is this close to it (m): there a new one
#: is chosen, so a vehicle steps round a peer instead of stopping beside it.
ARRIVED_M = 0.3

Point = tuple[float, float]


def slot_offset_m(agent: int, n_agents: int, sep_m: float) -> Point:
    """Agent ``agent``'s start slot relative to the start cell (area frame, m): bearing
    ``2 pi agent / n_agents`` from x on a circle of radius ``(sep_m + SLOT_CLEARANCE_M) /
    (2 sin(pi / n_agents))`` (``(0, 0)`` for a team of one, or ``sep_m`` 0)."""
    if n_agents <= 1 or sep_m <= 0.0:
        return (0.0, 0.0)
    r = (sep_m + SLOT_CLEARANCE_M) / (2.0 * math.sin(math.pi / n_agents))
    a = 2.0 * math.pi * agent / n_agents
    return (r * math.cos(a), r * math.sin(a))


def closest_approach_m(a0: Point, a1: Point, b0: Point, b1: Point) -> float:
    """``min_t |(a0 + t (a1 - a0)) - (b0 + t (b1 - b0))|`` for ``t`` in ``[0, 1]`` (m): the
    closest two points come when each moves straight from its ``0`` to its ``1`` over the same
    interval. With ``d(t) = d0 + t w`` (``d0 = a0 - b0``, ``w`` the relative motion) the minimum
    is at ``t* = clip(-d0.w / |w|^2, 0, 1)``."""
    d0x, d0y = a0[0] - b0[0], a0[1] - b0[1]
    wx, wy = (a1[0] - a0[0]) - (b1[0] - b0[0]), (a1[1] - a0[1]) - (b1[1] - b0[1])
    ww = wx * wx + wy * wy
    t = 0.0 if ww <= 0.0 else min(1.0, max(0.0, -(d0x * wx + d0y * wy) / ww))
    return math.hypot(d0x + t * wx, d0y + t * wy)


@dataclass(frozen=True)
class PeerPlan:
    """A peer as the guard sees it (area frame, m): ``position`` its last reported one,
    ``setpoint`` its last shared setpoint (None: none came; then it counts as staying)."""

    position: Point
    setpoint: Point | None = None


@dataclass(frozen=True)
class Resolution:
    """Attributes:
        point: the point to fly (area frame, m).
        deflected: it is not the plan.
        resolved: it is clear of every higher-priority peer (False: the best there was).
        nearest_m: the smallest horizontal distance from this vehicle's position to any peer's
            reported position (all peers, not only those it yields to), or inf.
    """

    point: Point
    deflected: bool
    resolved: bool
    nearest_m: float


class Separation:
    """The guard of agent ``agent`` (see the module docstring).

    Args:
        agent: this vehicle's index (its priority: lower goes first).
        sep_m: the horizontal minimum separation (m); 0 turns the guard off.
        fence: candidates must lie inside it (at ``altitude_m``).
        altitude_m: this agent's flight altitude (m), for the fence test.
    """

    def __init__(self, agent: int, sep_m: float, fence: Geofence, altitude_m: float) -> None:
        if not (math.isfinite(sep_m) and sep_m >= 0.0):
            raise ValueError(f"horizontal separation must be a finite number >= 0 m, got {sep_m!r}")
        self.agent = int(agent)
        self.sep_m = float(sep_m)
        self.fence = fence
        self.altitude_m = float(altitude_m)
        self._last: Point | None = None  # the point flown at the previous call

    def clear_of(self, c: Point, here: Point, peer: PeerPlan, extra_m: float = 0.0) -> bool:
        """Whether ``c`` (from ``here``) is clear of ``peer`` (module docstring) by the
        separation plus ``extra_m``."""
        p = peer.position
        s = peer.setpoint if peer.setpoint is not None else p
        sep = self.sep_m + extra_m - TOL_M
        if math.dist(c, s) < sep or math.dist(c, p) < sep:
            return False
        now = math.dist(here, p)
        return closest_approach_m(here, c, p, s) >= min(sep, now - TOL_M)

    def _margin(self, c: Point, here: Point, peers: list[PeerPlan]) -> float:
        """The worst-case distance of ``c`` to the peers (the smallest of the three distances
        of :meth:`clear_of`, the closest approach measured against ``min(sep, now)``)."""
        worst = math.inf
        for peer in peers:
            p = peer.position
            s = peer.setpoint if peer.setpoint is not None else p
            gap = closest_approach_m(here, c, p, s) - min(self.sep_m, math.dist(here, p))
            worst = min(worst, math.dist(c, s) - self.sep_m, math.dist(c, p) - self.sep_m, gap)
        return worst

    def resolve(self, plan: Point, here: Point | None, peers: Mapping[int, PeerPlan]) -> Resolution:
        """The point to fly for ``plan`` (area frame, m), this vehicle at ``here`` (None: not
        known yet, then it counts as at the plan), given ``peers`` (agent index -> plan)."""
        plan = (float(plan[0]), float(plan[1]))
        q = plan if here is None else (float(here[0]), float(here[1]))
        nearest = min((math.dist(q, p.position) for p in peers.values()), default=math.inf)
        if self.sep_m <= 0.0 or not peers:
            self._last = plan
            return Resolution(plan, False, True, nearest)
        first = [p for a, p in peers.items() if a < self.agent]
        later = [PeerPlan(p.position, None) for a, p in peers.items() if a > self.agent]

        def ok(c: Point, extra_m: float = 0.0) -> bool:
            return (all(self.clear_of(c, q, p, extra_m) for p in first)
                    and all(self.passes_clear_of(c, q, p.position) for p in later))

        if ok(plan):
            self._last = plan
            return Resolution(plan, False, True, nearest)
        last = self._last
        if (last is not None and last != plan and self._inside(last) and math.dist(q, last) > ARRIVED_M
                and ok(last)):
            return Resolution(last, True, True, nearest)  # on its way to the waypoint chosen before
        best = self._detour(plan, q, first, later)
        cands: list[Point] = []
        if best is None or not ok(best):
            cands = [c for centre in (plan, q) for c in _rings(centre, self.sep_m) if self._inside(c)]
            best = min((c for c in cands if ok(c, HYSTERESIS_M)), key=lambda c: math.dist(c, plan), default=None)
        if best is not None:
            self._last = best
            return Resolution(best, True, True, nearest)
        fallback = max([plan, *cands], key=lambda c: self._margin(c, q, first + later))
        self._last = fallback
        return Resolution(fallback, fallback != plan, False, nearest)

    def _detour(self, plan: Point, q: Point, first: list[PeerPlan], later: list[PeerPlan]) -> Point | None:
        """The first waypoint of the shortest way from ``q`` towards ``plan`` round the peers:
        each higher-priority peer is the segment from its position to its setpoint, each
        lower-priority one its position, both widened to ``sep + HYSTERESIS_M``; the way runs
        through ``DETOUR_POINTS`` points on a ring round each (``DETOUR_SPACE_M`` beyond the
        widening),
        inside the fence, on straight legs that keep the widening (Dijkstra). It ends at the
        plan when the plan is clear of every peer, else at the point of the way nearest it.
        A first leg from ``q`` inside a widening may only keep or grow its distance to that
        peer. None when no leg leaves ``q``."""
        keep = self.sep_m + HYSTERESIS_M
        obstacles = [(p.position, p.setpoint if p.setpoint is not None else p.position) for p in first]
        obstacles += [(p.position, p.position) for p in later]

        obs = np.asarray(obstacles, dtype=np.float64).reshape(-1, 2, 2)
        qa = np.asarray([q], dtype=np.float64)
        # a leg from q may not bring it closer to a peer it is already nearer than the widening to
        from_q = np.minimum(keep, _points_distance_m(qa, obs)[0]) - TOL_M
        centres = np.unique(obs.reshape(-1, 2), axis=0)
        ang = 2.0 * np.pi * np.arange(DETOUR_POINTS) / DETOUR_POINTS
        ring = np.stack([np.cos(ang), np.sin(ang)], axis=1)
        pts = np.concatenate([c + (keep + DETOUR_SPACE_M) * ring for c in centres])
        (xlo, xhi), (ylo, yhi) = self.fence.x_bounds_m, self.fence.y_bounds_m
        inside = (pts[:, 0] >= xlo) & (pts[:, 0] <= xhi) & (pts[:, 1] >= ylo) & (pts[:, 1] <= yhi)
        pts = pts[inside]
        pts = pts[np.all(_points_distance_m(pts, obs) >= keep, axis=1)]
        plan_free = bool(np.all(_points_distance_m(np.asarray([plan]), obs) >= keep))
        nodes = np.vstack([qa, pts, [plan]] if plan_free else [qa, pts])
        n = nodes.shape[0]
        # the visibility graph: every leg checked at once, then Dijkstra over it
        i, j = np.triu_indices(n, 1)
        gaps = _legs_distance_m(nodes[i], nodes[j], obs)
        limit = np.where((i == 0)[:, None], from_q[None, :], keep - TOL_M)
        usable = np.all(gaps >= limit, axis=1)
        length = np.hypot(*(nodes[j] - nodes[i]).T)
        adj: list[list[tuple[int, float]]] = [[] for _ in range(n)]
        for a, b, w in zip(i[usable].tolist(), j[usable].tolist(), length[usable].tolist(), strict=True):
            adj[a].append((b, w))
            if a != 0:  # legs into q are never needed
                adj[b].append((a, w))
        dist = [math.inf] * n
        prev = [-1] * n
        dist[0] = 0.0
        heap = [(0.0, 0)]
        while heap:
            d, u = heapq.heappop(heap)
            if d > dist[u]:
                continue
            if plan_free and u == n - 1:
                break
            for v, w in adj[u]:
                if d + w < dist[v]:
                    dist[v], prev[v] = d + w, u
                    heapq.heappush(heap, (d + w, v))
        reached = [k for k in range(1, n) if dist[k] < math.inf]
        if not reached:
            return None
        if plan_free and dist[n - 1] < math.inf:
            goal = n - 1
        else:
            goal = min(reached, key=lambda k: (math.dist(tuple(nodes[k]), plan), dist[k]))
        while prev[goal] != 0:
            goal = prev[goal]
        return (float(nodes[goal][0]), float(nodes[goal][1]))

    def passes_clear_of(self, c: Point, here: Point, position: Point) -> bool:
        """Whether the path ``here -> c`` keeps ``min(sep, |here - position|)`` from a peer
        standing at ``position``: how this vehicle treats a lower-priority peer (it never flies
        into one; where the two plans meet, the lower-priority peer yields)."""
        now = math.dist(here, position)
        return closest_approach_m(here, c, position, position) >= min(self.sep_m - TOL_M, now - TOL_M)

    def _inside(self, c: Point) -> bool:
        return self.fence.contains(c[0], c[1], self.altitude_m)


def _points_distance_m(p: np.ndarray, obs: np.ndarray) -> np.ndarray:
    """Distance of each point ``p`` ``(n, 2)`` to each segment ``obs`` ``(m, 2, 2)``: ``(n, m)``."""
    s0, s1 = obs[None, :, 0, :], obs[None, :, 1, :]
    d = s1 - s0
    ll = np.sum(d * d, axis=-1)
    t = np.where(ll > 0, np.sum((p[:, None, :] - s0) * d, axis=-1) / np.where(ll > 0, ll, 1.0), 0.0)
    t = np.clip(t, 0.0, 1.0)
    return np.hypot(*np.moveaxis(p[:, None, :] - s0 - t[..., None] * d, -1, 0))


def _legs_distance_m(a0: np.ndarray, a1: np.ndarray, obs: np.ndarray) -> np.ndarray:
    """Distance of each leg ``a0[k] -> a1[k]`` (``(n, 2)`` each) to each segment ``obs``
    ``(m, 2, 2)``: ``(n, m)``, 0 where they cross (the smallest of the four end-to-segment
    distances otherwise)."""
    n = a1.shape[0]
    legs = np.stack([a0, a1], axis=1)  # (n, 2, 2)
    d = np.minimum(_points_distance_m(a0, obs), _points_distance_m(a1, obs))
    d = np.minimum(d, _points_distance_m(obs[:, 0, :], legs).T)
    d = np.minimum(d, _points_distance_m(obs[:, 1, :], legs).T)

    def cross(o: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return (a[..., 0] - o[..., 0]) * (b[..., 1] - o[..., 1]) - (a[..., 1] - o[..., 1]) * (b[..., 0] - o[..., 0])
    A0, A1 = a0[:, None, :], a1[:, None, :]
    B0, B1 = obs[None, :, 0, :], obs[None, :, 1, :]
    crossing = (cross(B0, B1, A0) * cross(B0, B1, A1) < 0) & (cross(A0, A1, B0) * cross(A0, A1, B1) < 0)
    return np.where(crossing, 0.0, d).reshape(n, -1)


def _rings(centre: Point, sep_m: float) -> list[Point]:
    """Candidate points around ``centre``: ``RINGS`` rings every ``sep_m / 4``, ``BEARINGS`` each."""
    out = []
    for ring in range(1, RINGS + 1):
        r = ring * sep_m / 4.0
        for b in range(BEARINGS):
            a = 2.0 * math.pi * b / BEARINGS
            out.append((centre[0] + r * math.cos(a), centre[1] + r * math.sin(a)))
    return out
