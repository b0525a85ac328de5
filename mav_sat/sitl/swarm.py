"""The swarm radio: what a mesh radio or mavlink-router gives each vehicle's companion.

One hub socket (``host:swarm_hub_port``) serves every companion; companion ``i`` listens on
``host:swarm_port_base + i``. The hub sends companion ``i``:

* with ``hub_positions`` only, every OTHER vehicle's GLOBAL_POSITION_INT, under that vehicle's
  own sysid and component 1, at ``swarm_rate_hz`` simulated (off by default: on a real mesh
  the companions send their own positions, relayed below);
* the world's EP_START / EP_END announcements (sent by ``mav_sat.sitl.world`` through senders routed
  here);
* anything another companion sent to the hub (e.g. ADSB_VEHICLE reports of the targets it
  tracks), relayed byte for byte unchanged, to every companion except the sender's
  (the sender is known by its sysid, or by its source port ``swarm_port_base + i``).

Only valid MAVLink (and, with signing, only correctly signed) frames are relayed. The swarm
faults of companion ``i`` apply to everything sent to it.

Imports: ``mav_sat.sitl`` only.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from mav_sat.sitl.clock import SimClock
from mav_sat.sitl.config import FaultSpec, SitlConfig
from mav_sat.sitl.link import Addr, Link, Sender


class SwarmHub:
    """The hub.

    Args:
        cfg: Configuration (ports, rate, faults).
        link: The hub socket.
        autopilots: Vehicles in index order, each with a ``sysid``: the fake's
            :class:`~mav_sat.sitl.autopilot.Autopilot` (``hub_positions`` needs their physics), or the
            real autopilots' telemetry vehicles of ``mav_sat.sitl.realworld`` (no hub positions).
        clock: Simulated clock.
        signing_key: Key for outgoing messages, or None.
    """

    def __init__(self, cfg: SitlConfig, link: Link, autopilots: Sequence[Any], clock: SimClock,
                 signing_key: bytes | None) -> None:
        self.link = link
        self.aps = autopilots
        self.clock = clock
        n = len(autopilots)
        self.addrs: list[Addr] = [(cfg.host, cfg.swarm_port_base + i) for i in range(n)]
        self.faults = [cfg.fault_for("swarm", i) for i in range(n)]
        self.senders = [
            Sender(ap.sysid, 1, [(link, self.faults[i], self.addrs[i]) for i in range(n) if i != j],
                   lambda: clock.now_s, signing_key, link_id=100 + ap.sysid)
            for j, ap in enumerate(autopilots)
        ]
        self.interval_ticks = clock.ticks_for(1.0 / cfg.swarm_rate_hz)
        self.send_positions = cfg.hub_positions
        self.relayed = 0

    def announcer_route(self, i: int) -> tuple[Link, FaultSpec | None, Addr | None]:
        """Route that sends world announcements to companion ``i``."""
        return (self.link, self.faults[i], self.addrs[i])

    def tick(self, tick: int) -> None:
        if not self.send_positions or tick % self.interval_ticks:
            return
        for j, ap in enumerate(self.aps):
            v = ap.v
            lat, lon, amsl = ap.geodetic()
            self.senders[j].mav.global_position_int_send(
                self.clock.boot_ms, int(round(lat * 1e7)), int(round(lon * 1e7)),
                int(round(amsl * 1000)), int(round(v.alt * 1000)),
                int(round(v.vy * 100)), int(round(v.vx * 100)), int(round(-v.vz * 100)), 0)

    def relay(self, msg: Any, src: Addr, now_s: float) -> None:
        """Forward one valid companion message to every other companion, unchanged."""
        buf = bytes(msg.get_msgbuf())
        src_sys = msg.get_srcSystem()
        for i, addr in enumerate(self.addrs):
            if addr == src or i + 1 == src_sys:
                continue
            self.link.send(buf, now_s, addr=addr, faults=self.faults[i])
            self.relayed += 1
