"""The separation guard wired into the controller: every setpoint inside the fence passes
:class:`mav_sat.onboard.controller.separation.Separation` on its way out, and the point flown is
shared with the peers (their guards need it).

:class:`Deconflict` is the hook :class:`~mav_sat.onboard.controller.setpoints.SetpointStream`
calls at each send (``guard``): plan in, point to fly out. Peers come from the
:class:`~mav_sat.onboard.swarm.PeerTable` (their shared positions and setpoints, fresh within
``peer_stale_s``); the point flown goes out on the swarm link when it changes and at least every
``SHARE_PERIOD_S`` of autopilot time.

Counts (the controller's summary): ``separation_deflections`` (times the point flown left the
plan, or moved to another deflected point), ``separation_unresolved`` (sends at which no clear
point was found), ``min_peer_horizontal_m`` (the smallest horizontal distance, from this
vehicle's reported position to a peer's, seen at a send while the guard ran; None: no peer).
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable
from typing import Any

from mav_sat.onboard.controller.separation import PeerPlan, Separation
from mav_sat.onboard.link.base import VehicleLink
from mav_sat.onboard.swarm import PeerTable, SwarmLink

__all__ = ["Deconflict", "SHARE_PERIOD_S"]

#: The point flown goes to the peers at least this often (autopilot s).
SHARE_PERIOD_S = 0.2
#: Points closer than this (m) are the same point (no new share, no new deflection counted).
SAME_M = 1e-3


class Deconflict:
    """Args:
        separation: the guard's logic.
        peers: the peer table.
        own_xy: this vehicle's position ``(x_m, y_m, altitude_m)`` in the area frame, or None.
        swarm: the swarm link, or None (no peers to share with).
        link: the autopilot link (its clock and velocity go with the share).
        stats: counters to add to.
    """

    def __init__(self, separation: Separation, peers: PeerTable,
                 own_xy: Callable[[], tuple[float, float, float] | None],
                 swarm: Callable[[], SwarmLink | None], link: VehicleLink, stats: Counter[str]) -> None:
        self.separation = separation
        self.peers = peers
        self.own_xy = own_xy
        self.swarm = swarm
        self.link = link
        self.stats = stats
        self.min_peer_horizontal_m = math.inf
        self._flown: tuple[float, float] | None = None
        self._deflected_to: tuple[float, float] | None = None
        self._shared: tuple[float, float] | None = None
        self._shared_at_s = -math.inf
        #: autopilot time (s) of the last send whose point was not the plan (-inf: none yet)
        self.deflected_at_s = -math.inf

    def __call__(self, x_m: float, y_m: float, altitude_m: float) -> tuple[float, float]:
        """The point to fly for the plan ``(x_m, y_m)`` (area frame, m); shares it."""
        now = self.link.state.time_s
        now_s = -math.inf if now is None else now
        here = self.own_xy()
        plans = {a: PeerPlan(pos, sp) for a, (pos, sp) in self.peers.fresh_plans(now_s).items()}
        r = self.separation.resolve((x_m, y_m), None if here is None else (here[0], here[1]), plans)
        if here is not None:
            self.min_peer_horizontal_m = min(self.min_peer_horizontal_m, r.nearest_m)
        if r.deflected and (self._deflected_to is None or math.dist(r.point, self._deflected_to) > SAME_M):
            self.stats["separation_deflections"] += 1
        self._deflected_to = r.point if r.deflected else None
        if r.deflected:
            self.deflected_at_s = now_s
        if not r.resolved:
            self.stats["separation_unresolved"] += 1
        self._flown = r.point
        self._share(r.point, altitude_m, now_s)
        return r.point

    def _share(self, point: tuple[float, float], altitude_m: float, now_s: float) -> None:
        swarm = self.swarm()
        if swarm is None or not math.isfinite(now_s):
            return
        changed = self._shared is None or math.dist(point, self._shared) > SAME_M
        if not changed and 0.0 <= now_s - self._shared_at_s < SHARE_PERIOD_S:
            return
        swarm.send_setpoint(point[0], point[1], altitude_m, self.link.state.vel_ned, int(round(now_s * 1000)))
        self._shared, self._shared_at_s = point, now_s

    def summary(self) -> dict[str, Any]:
        m = self.min_peer_horizontal_m
        return {"separation_deflections": self.stats["separation_deflections"],
                "separation_unresolved": self.stats["separation_unresolved"],
                "min_peer_horizontal_m": round(m, 3) if math.isfinite(m) else None}
