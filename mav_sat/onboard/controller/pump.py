"""The I/O pump: wait (bounded) for traffic on every link, then read all that came.

One controller has up to three links: the autopilot (:class:`~mav_sat.onboard.link.base.VehicleLink`:
telemetry into its ``state``, and events), a separate ranging link (only its
:class:`~mav_sat.onboard.link.base.Scan` events count) and the swarm
(:class:`~mav_sat.onboard.swarm.SwarmLink`: peers into the peer table, and the world's
announcements). :meth:`IoPump.pump` hands the events to the controller's handlers in
arrival order per link: autopilot, ranging, then swarm.

Times: ``ap_now()`` is the autopilot's clock (s; ``-inf`` before its first message);
``last_rx_wall_s`` is ``time.monotonic()`` of the last poll in which anything came from the
autopilot (the failsafe judges silence by it). Every pump is a loop iteration of whichever
loop calls it: ``pauses`` (:class:`~mav_sat.onboard.controller.timing.LoopPauses`) splits each
long pause between two pumps into CPU, run-queue wait (a starved host) and the rest.
"""

from __future__ import annotations

import logging
import math
import select
import time
from collections import Counter
from collections.abc import Callable

from mav_sat.onboard.controller.timing import LoopPauses
from mav_sat.onboard.link.base import Announcement, Scan, VehicleLink
from mav_sat.onboard.swarm import SwarmLink

log = logging.getLogger(__name__)

__all__ = ["IoPump", "TELEMETRY_STALE_S"]

#: Autopilot time without GLOBAL_POSITION_INT (while other messages come) before asking again (s).
TELEMETRY_STALE_S = 1.0
#: Wall time between two requests for telemetry (s).
TELEMETRY_REREQUEST_WALL_S = 2.0


class IoPump:
    """Args:
        link: the autopilot link.
        ranging_link: a separate link of the ranging sensor, or None.
        stats: counters to add to (``telemetry_rerequests``).

    Attributes:
        swarm: the swarm link, once open (None: no swarm).
        last_rx_wall_s: wall time of the last autopilot traffic (s, ``time.monotonic()``).
        pauses: the pauses between two pumps.
        where: ``() -> str``, what the controller does, named with a long pause.
    """

    def __init__(self, link: VehicleLink, ranging_link: VehicleLink | None, stats: Counter[str]) -> None:
        self.link = link
        self.ranging_link = ranging_link
        #: the ranging link is opened once the vehicle is healthy (connect.on_connecting); the
        #: machine pumps every tick from the first, so until then only the autopilot link is read
        self.ranging_open = False
        self.stats = stats
        self.swarm: SwarmLink | None = None
        self.last_rx_wall_s = time.monotonic()
        self._telemetry_req_wall_s = -math.inf
        self.pauses = LoopPauses()
        self.where: Callable[[], str] = lambda: ""

    def ap_now(self) -> float:
        """The autopilot's clock (s), ``-inf`` before its first timed message."""
        t = self.link.state.time_s
        return -math.inf if t is None else t

    def fds(self) -> list[int]:
        fds = []
        for obj in (self.link, self.ranging_link):
            if obj is not None and hasattr(obj, "fileno"):
                try:
                    fds.append(obj.fileno())
                except (AttributeError, OSError, TypeError):
                    pass
        if self.swarm is not None:
            fds.append(self.swarm.conn.fd)
        return fds

    def pump(self, timeout_s: float, on_scan: Callable[[Scan], None],
             on_announcement: Callable[[str, int, float], None]) -> None:
        """Wait at most ``timeout_s`` (wall s) for traffic, then read everything that came:
        the autopilot's and the ranging link's events go to ``on_scan`` / ``on_announcement``
        first, then the swarm is read (stamped with the autopilot time before those events)
        and its announcements ``(name, value, time_s)`` go to ``on_announcement``."""
        pause = self.pauses.tick(self.where())
        if pause is not None:
            log.warning("the loop paused %.2f s (%s): CPU %s s, waiting for a core %s s, other %s s",
                        pause["wall_s"], pause["where"], pause["cpu_s"], pause["runqueue_s"], pause["other_s"])
        fds = self.fds()
        if timeout_s > 0 and fds:
            try:
                select.select(fds, [], [], timeout_s)
            except (OSError, ValueError):
                time.sleep(timeout_s)
        before = sum(self.link.state.received.values())
        events: list[Scan | Announcement] = list(self.link.poll(0.0))
        if self.ranging_link is not None and self.ranging_open:
            events.extend(e for e in self.ranging_link.poll(0.0) if isinstance(e, Scan))
        if sum(self.link.state.received.values()) != before:
            self.last_rx_wall_s = time.monotonic()
        now = self.ap_now()
        for ev in events:
            if isinstance(ev, Scan):
                on_scan(ev)
            else:
                on_announcement(ev.name, ev.value, ev.time_s)
        if self.swarm is not None:
            for name, value, t in self.swarm.poll(now):
                on_announcement(name, value, t)

    def check_telemetry(self, sysid: int) -> None:
        """Position telemetry must keep coming while the heartbeat does: ask again if not."""
        s = self.link.state
        if s.time_s is None or s.geodetic_time_s is None:
            return
        wall = time.monotonic()
        if (s.time_s - s.geodetic_time_s > TELEMETRY_STALE_S
                and wall - self._telemetry_req_wall_s > TELEMETRY_REREQUEST_WALL_S):
            self._telemetry_req_wall_s = wall
            self.stats["telemetry_rerequests"] += 1
            log.warning("vehicle %d: no GLOBAL_POSITION_INT for %.1f s: asking for telemetry again",
                        sysid, s.time_s - s.geodetic_time_s)
            self.link.request_telemetry()
