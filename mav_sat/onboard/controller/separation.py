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
DETOUR_POINTS = 16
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
        cands = [c for centre in (plan, q) for c in _rings(centre, self.sep_m) if self._inside(c)]
        best = None
        detour = self._detour(plan, q, first, later)
        if detour is not None and ok(detour):
            best = detour
        else:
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
        through ``DETOUR_POINTS`` points on each of two rings round each (``DETOUR_SPACE_M`` and
        three times it beyond the widening),
        inside the fence, on straight legs that keep the widening (Dijkstra). It ends at the
        plan when the plan is clear of every peer, else at the point of the way nearest it.
        A first leg from ``q`` inside a widening may only keep or grow its distance to that
        peer. None when no leg leaves ``q``."""
        keep = self.sep_m + HYSTERESIS_M
        obstacles = [(p.position, p.setpoint if p.setpoint is not None else p.position) for p in first]
        obstacles += [(p.position, p.position) for p in later]

        obs = np.asarray(obstacles, dtype=np.float64).reshape(-1, 2, 2)
        # a leg from q may not bring it closer to a peer it is already nearer than the widening to
        from_q = np.minimum(keep, _segments_distance_m(q, np.asarray([q]), obs)[0]) - TOL_M
        centres = np.unique(obs.reshape(-1, 2), axis=0)
        ang = 2.0 * np.pi * np.arange(DETOUR_POINTS) / DETOUR_POINTS
        ring = np.stack([np.cos(ang), np.sin(ang)], axis=1)
        pts = np.concatenate([c + r * ring for c in centres
                              for r in (keep + DETOUR_SPACE_M, keep + 3.0 * DETOUR_SPACE_M)])
        (xlo, xhi), (ylo, yhi) = self.fence.x_bounds_m, self.fence.y_bounds_m
        inside = (pts[:, 0] >= xlo) & (pts[:, 0] <= xhi) & (pts[:, 1] >= ylo) & (pts[:, 1] <= yhi)
        pts = pts[inside]
        pts = pts[np.all(_points_distance_m(pts, obs) >= keep, axis=1)]
        plan_free = bool(np.all(_points_distance_m(np.asarray([plan]), obs) >= keep))
        nodes = np.vstack([[q], pts, [plan]] if plan_free else [[q], pts])
        n = nodes.shape[0]
        # Dijkstra over the visibility graph, the legs from each node checked at once
        dist = np.full(n, np.inf)
        prev = np.full(n, -1)
        dist[0] = 0.0
        done = np.zeros(n, dtype=bool)
        while True:
            open_ = np.where(~done & np.isfinite(dist))[0]
            if open_.size == 0:
                break
            u = int(open_[np.argmin(dist[open_])])
            done[u] = True
            if plan_free and u == n - 1:
                break
            todo = np.where(~done)[0]
            if todo.size == 0:
                break
            d = dist[u] + np.hypot(*(nodes[todo] - nodes[u]).T)
            better = d < dist[todo]
            if not better.any():
                continue
            todo, d = todo[better], d[better]
            gaps = _segments_distance_m(tuple(nodes[u]), nodes[todo], obs)
            ok = np.all(gaps >= (from_q if u == 0 else keep - TOL_M), axis=1)
            dist[todo[ok]], prev[todo[ok]] = d[ok], u
        reached = np.where(np.isfinite(dist[1:]))[0] + 1
        if reached.size == 0:
            return None
        if plan_free and np.isfinite(dist[n - 1]):
            goal = n - 1
        else:
            to_plan = np.hypot(*(nodes[reached] - np.asarray(plan)).T)
            goal = int(reached[np.lexsort((dist[reached], to_plan))[0]])
        while prev[goal] != 0:
            goal = int(prev[goal])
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


def _segments_distance_m(a0: Point, a1: np.ndarray, obs: np.ndarray) -> np.ndarray:
    """Distance of each segment ``a0 -> a1[k]`` (``a1`` ``(n, 2)``) to each segment ``obs``
    ``(m, 2, 2)``: ``(n, m)``, 0 where they cross."""
    n, m = a1.shape[0], obs.shape[0]
    a0v = np.broadcast_to(np.asarray(a0, dtype=np.float64), (n, 2))
    d = np.minimum(_points_distance_m(a0v[:1], obs).repeat(n, axis=0), _points_distance_m(a1, obs))
    for end in (0, 1):  # the obstacles' ends to the legs
        e = obs[:, end, :]
        seg = np.stack([a0v, a1], axis=1)  # (n, 2, 2)
        d = np.minimum(d, _points_distance_m(e, seg).T)
    def cross(o: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return (a[..., 0] - o[..., 0]) * (b[..., 1] - o[..., 1]) - (a[..., 1] - o[..., 1]) * (b[..., 0] - o[..., 0])
    A0, A1 = a0v[:, None, :], a1[:, None, :]
    B0, B1 = obs[None, :, 0, :], obs[None, :, 1, :]
    d1, d2, d3, d4 = cross(B0, B1, A0), cross(B0, B1, A1), cross(A0, A1, B0), cross(A0, A1, B1)
    crossing = (d1 * d2 < 0) & (d3 * d4 < 0)
    return np.where(crossing, 0.0, d).reshape(n, m)


def _segment_distance_m(a0: Point, a1: Point, b0: Point, b1: Point) -> float:
    """Smallest distance between the segments ``a0 a1`` and ``b0 b1`` (points when the ends
    coincide), m."""
    def point_seg(p: Point, s0: Point, s1: Point) -> float:
        dx, dy = s1[0] - s0[0], s1[1] - s0[1]
        ll = dx * dx + dy * dy
        t = 0.0 if ll <= 0.0 else min(1.0, max(0.0, ((p[0] - s0[0]) * dx + (p[1] - s0[1]) * dy) / ll))
        return math.hypot(p[0] - s0[0] - t * dx, p[1] - s0[1] - t * dy)

    def cross(o: Point, a: Point, b: Point) -> float:
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    d1, d2 = cross(b0, b1, a0), cross(b0, b1, a1)
    d3, d4 = cross(a0, a1, b0), cross(a0, a1, b1)
    if ((d1 > 0) != (d2 > 0)) and ((d3 > 0) != (d4 > 0)) and d1 and d2 and d3 and d4:
        return 0.0  # they cross
    return min(point_seg(a0, b0, b1), point_seg(a1, b0, b1), point_seg(b0, a0, a1), point_seg(b1, a0, a1))


def _rings(centre: Point, sep_m: float) -> list[Point]:
    """Candidate points around ``centre``: ``RINGS`` rings every ``sep_m / 4``, ``BEARINGS`` each."""
    out = []
    for ring in range(1, RINGS + 1):
        r = ring * sep_m / 4.0
        for b in range(BEARINGS):
            a = 2.0 * math.pi * b / BEARINGS
            out.append((centre[0] + r * math.cos(a), centre[1] + r * math.sin(a)))
    return out
