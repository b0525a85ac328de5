"""The sitl process: builds vehicles, links, world, sensors and swarm, and runs the loop.

One thread, non-blocking sockets and ``select``: the loop steps the fixed-step physics until
simulated time has caught up with ``wall time * speedup``, then waits for datagrams until the
next tick is due. Per tick: vehicles move, personas run their timers, the world scores and
announces, telemetry, ranging and swarm traffic are sent, delayed (faulty) datagrams flushed.

Ports (defaults, all on ``host``): vehicle ``i``'s autopilot socket binds
``autopilot_port_base + i`` (14580 + i) and sends to ``offboard_port_base + i`` (14540 + i)
and to any address that sent it valid MAVLink; one shared ground-station socket binds
``gcs_local_port`` (18570) and sends every vehicle's telemetry to ``gcs_port`` (14550); the
swarm hub binds ``swarm_hub_port`` (14699) and sends companion ``i`` on
``swarm_port_base + i`` (14700 + i).

Imports: numpy, ``mav_sat.learning.scenario`` / ``mav_sat.learning.episodes``, ``mav_sat.sitl``; never the controller.
"""

from __future__ import annotations

import logging
import math
import select
import time
from collections.abc import Callable
from typing import IO, Any

import numpy as np

from mav_sat._util.signing import load_signing_key
from mav_sat.errors import ConfigError
from mav_sat.learning.episodes import Episodes
from mav_sat.learning.scenario import Scenario
from mav_sat.sitl.autopilot import Autopilot, make_persona
from mav_sat.sitl.clock import SimClock
from mav_sat.sitl.config import (
    RANGING_COMPID,
    TEAM_GCS_COMPID,
    TEAM_GCS_SYSID,
    WORLD_COMPID,
    SitlConfig,
    parse_area_origin,
)
from mav_sat.sitl.dynamics import Vehicle
from mav_sat.sitl.geodesy import AreaGeodesy
from mav_sat.sitl.link import Link, Sender
from mav_sat.sitl.personas.base import SEV_NOTICE, Now
from mav_sat.sitl.ranging import RangingSensor
from mav_sat.sitl.swarm import SwarmHub
from mav_sat.sitl.vehicle_source import FakeVehicle
from mav_sat.sitl.world import DONE, World

log = logging.getLogger(__name__)

#: Most physics ticks stepped before sockets are polled again.
MAX_TICKS_PER_POLL = 20
#: Messages without a target that the ground-station link delivers to every vehicle.
_TYPES_FOR_ALL = ("PARAM_REQUEST_LIST", "REQUEST_DATA_STREAM", "MISSION_REQUEST_LIST")


def vehicle_homes(cfg: SitlConfig, scenario: Scenario) -> list[tuple[float, float]]:
    """Homes in the area frame: all at the agent start, or spread along x by home_spread_m."""
    sx, sy = scenario.agent_start_m
    n = cfg.vehicles
    return [(min(max(sx + (i - (n - 1) / 2.0) * cfg.home_spread_m, 0.0), scenario.area_x_m), sy)
            for i in range(n)]


class Sitl:
    """All of the simulation. ``run()`` until ``stop()`` or the configured end.

    Args:
        cfg: Configuration.
        scenario: Scenario (n_agents = cfg.vehicles).
        episodes: Episodes to fly.
        truth: Open text file for ground truth JSON lines, or None.
    """

    def __init__(self, cfg: SitlConfig, scenario: Scenario, episodes: Episodes,
                 truth: IO[str] | None = None) -> None:
        self.cfg = cfg
        self.scenario = scenario
        self.clock = SimClock(cfg.physics_dt_s, cfg.speedup)
        ratio = scenario.dt_s / cfg.physics_dt_s
        if abs(ratio - round(ratio)) > 1e-9:
            raise ConfigError(f"--physics-dt-s {cfg.physics_dt_s} must divide the scenario's dt_s {scenario.dt_s}")
        self.key = load_signing_key(cfg.signing_key) if cfg.signing_key else None
        self.geo = AreaGeodesy(*parse_area_origin(cfg.area_origin))
        n = cfg.vehicles
        streams = np.random.SeedSequence(cfg.fault_seed).spawn(2 * n + 2)
        rngs = [np.random.default_rng(s) for s in streams]
        self.links: list[Link] = []
        try:
            self.gcs = self._link("gcs", cfg.gcs_local_port, [(cfg.host, cfg.gcs_port)],
                                  cfg.fault_for("gcs", None), rngs[0])
            self.hub_link = self._link("swarm", cfg.swarm_hub_port, [], cfg.fault_for("swarm", None), rngs[1])
            self.offboard = [self._link(f"offboard[{i}]", cfg.autopilot_port_base + i,
                                        [(cfg.host, cfg.offboard_port_base + i)],
                                        cfg.fault_for("offboard", i), rngs[2 + i]) for i in range(n)]
        except OSError:
            self.close()
            raise
        self.aps: list[Autopilot] = []
        for i, home in enumerate(vehicle_homes(cfg, scenario)):
            v = Vehicle(i, home, cfg.limits,
                        origin_xy=(home[0] + cfg.ekf_origin_east_m, home[1] + cfg.ekf_origin_north_m))
            persona = make_persona(cfg.persona, v, cfg.setpoint_timeout_s, cfg.apm_throttle_low)
            self.aps.append(Autopilot(i, cfg, persona, self.geo, {"offboard": self.offboard[i], "gcs": self.gcs},
                                      self.clock, self.key))
        self.swarm = SwarmHub(cfg, self.hub_link, self.aps, self.clock, self.key)
        announcers = [Sender(ap.sysid, WORLD_COMPID,
                             [(self.offboard[i], None, None), (self.gcs, None, None), self.swarm.announcer_route(i)],
                             lambda: self.clock.now_s, self.key, link_id=200 + ap.sysid)
                      for i, ap in enumerate(self.aps)]
        team = Sender(TEAM_GCS_SYSID, TEAM_GCS_COMPID, [self.swarm.announcer_route(i) for i in range(n)],
                      lambda: self.clock.now_s, self.key, link_id=250)
        self.world = World(cfg, scenario, episodes, [FakeVehicle(ap) for ap in self.aps], announcers, self.clock,
                           truth, team=team)
        self.sensors = []
        for i, ap in enumerate(self.aps):
            # OBSTACLE_DISTANCE travels on the vehicle's link: the link's faults, then the sensor's
            ranging_faults = cfg.fault_for("offboard", i).then(cfg.fault_for("ranging", i))
            snd = Sender(ap.sysid, RANGING_COMPID, [(self.offboard[i], ranging_faults, None)],
                         lambda: self.clock.now_s, self.key, link_id=150 + ap.sysid)
            blackouts = [(a, b) for j, a, b in cfg.sensor_blackouts if j == i]
            self.sensors.append(RangingSensor(snd, scenario.detection_radius_m, cfg.range_noise_m,
                                              cfg.range_dropout, cfg.range_false_rate, blackouts, rngs[2 + n + i]))
        self.ranging_ticks = self.clock.ticks_for(1.0 / cfg.ranging_rate_hz)
        self.stopping = False
        self.end_reason = ""
        self.gcs_no_such_target = 0
        self.handler_exceptions = 0
        self.signing_reported = 0

    def _link(self, name: str, port: int, dests: list[tuple[str, int]], faults: Any,
              rng: np.random.Generator) -> Link:
        link = Link(name, self.cfg.host, port, dests, faults, rng, self.key)
        self.links.append(link)
        return link

    def stop(self, reason: str = "stopped") -> None:
        self.stopping = True
        self.end_reason = self.end_reason or reason

    def close(self) -> None:
        for link in self.links:
            link.close()
        self.links = []

    # -- the loop -----------------------------------------------------------------------
    def run(self) -> None:
        """Run until stopped, ``duration_s`` passed, or (``exit_when_done``) episodes ended."""
        self.world.write_header()
        self.clock.start_wall_s = time.monotonic()
        socks = [link.sock for link in self.links]
        by_fd = {link.sock.fileno(): link for link in self.links}
        while not self.stopping:
            due = self.clock.due_tick()
            steps = 0
            while self.clock.tick < due and steps < MAX_TICKS_PER_POLL and not self.stopping:
                self.step()
                steps += 1
            if math.isinf(self.clock.speedup):
                timeout = 0.0
            else:
                timeout = max(0.0, min(0.05, self.clock.wall_time_of_tick(self.clock.tick + 1) - time.monotonic()))
            try:
                ready, _, _ = select.select(socks, [], [], timeout)
            except InterruptedError:
                continue
            for s in ready:
                self.poll(by_fd[s.fileno()])
        self.world.write_end(self.handler_exceptions)

    def poll(self, link: Link) -> None:
        """Receive and handle everything pending on ``link``.

        Each message is handled on its own: one whose handling raises is counted
        (``handler_exceptions``) and logged with its traceback, and the next message is
        handled as usual (nothing a client sends may stop the simulation). Every count is a
        bug of the sitl to fix: tools/mission_check.py fails on any.
        """
        try:
            self._poll(link)
        except Exception:  # noqa: BLE001 - a trust boundary; every such case is a bug to fix
            self.handler_exceptions += 1
            log.exception("error while receiving on %s", link.name)

    def _handle(self, fn: Callable[..., None], m: Any, *args: Any) -> None:
        try:
            fn(m, *args)
        except Exception:  # noqa: BLE001 - counted and logged; the next message is handled
            self.handler_exceptions += 1
            log.exception("error while handling %s from %d/%d", m.get_type(), m.get_srcSystem(),
                          m.get_srcComponent())

    def _poll(self, link: Link) -> None:
        now = Now(self.clock.now_s, time.monotonic())
        msgs = link.receive(now.sim_s)
        if link is self.hub_link:
            for m, addr in msgs:
                self._handle(self.swarm.relay, m, addr, now.sim_s)
            return
        if link is self.gcs:
            for m, addr in msgs:
                ts = getattr(m, "target_system", None)
                if ts is None:
                    continue
                if ts == 0 and m.get_type() in _TYPES_FOR_ALL:
                    for ap in self.aps:
                        self._handle(ap.handle, m, "gcs", addr, now)
                elif 1 <= ts <= len(self.aps):
                    self._handle(self.aps[ts - 1].handle, m, "gcs", addr, now)
                else:
                    self.gcs_no_such_target += 1
            return
        ap = self.aps[self.offboard.index(link)]
        for m, addr in msgs:
            self._handle(ap.handle, m, "offboard", addr, now)

    def step(self) -> None:
        clock = self.clock
        clock.tick += 1
        tick = clock.tick
        now = Now(clock.now_s, time.monotonic())
        dt = clock.dt_s
        for ap in self.aps:
            events = ap.v.step(dt)
            ap.persona.step(now, events)
        self.world.step()
        for ap in self.aps:
            ap.tick(tick)
        if tick % self.ranging_ticks == 0:
            targets = self.world.target_xy()
            for ap, sensor in zip(self.aps, self.sensors, strict=True):
                sensor.send(now.sim_s, clock.usec, (ap.v.x, ap.v.y), targets)
        self.swarm.tick(tick)
        for link in self.links:
            link.flush_delayed(now.sim_s)
        if tick % (10 * self.world.ticks_per_s) == 0:
            self._report_signing()
        cfg = self.cfg
        if cfg.duration_s > 0 and clock.now_s >= cfg.duration_s:
            self.stop("duration reached")
        if (cfg.exit_when_done and self.world.state == DONE and self.world.done_tick is not None
                and tick - self.world.done_tick >= 3 * self.world.ticks_per_s):
            self.stop("all episodes done")

    def signature_rejected(self) -> int:
        return sum(link.signature_rejected() for link in self.links)

    def _report_signing(self) -> None:
        """Every 10 simulated s: a STATUSTEXT when new unsigned/badly signed messages came."""
        if self.key is None:
            return
        n = self.signature_rejected()
        if n > self.signing_reported:
            self.signing_reported = n
            log.warning("signing: %d message(s) rejected so far (unsigned or wrongly signed)", n)
            for ap in self.aps:
                ap.out.mav.statustext_send(SEV_NOTICE, f"Signing: {n} msgs rejected".encode("ascii"))

    # -- results ------------------------------------------------------------------------
    def summary(self) -> dict[str, Any]:
        wall = self.clock.wall_elapsed_s()
        rtf = self.clock.achieved_rtf()
        return {
            "end_reason": self.end_reason,
            "sim_time_s": round(self.clock.now_s, 3),
            "wall_time_s": round(wall, 3),
            "speedup_requested": self.cfg.speedup,
            "speedup_achieved": round(rtf, 3),
            "episodes_done": len(self.world.results),
            "episodes": self.world.results,
            "signature_rejected": self.signature_rejected(),
            "gcs_no_such_target": self.gcs_no_such_target,
            "handler_exceptions": self.handler_exceptions,
            "outside_area_samples": list(self.world.outside_area_samples),
            "outside_area_max_m": [round(d, 4) for d in self.world.outside_area_max_m],
            "min_horizontal_m": self.world.min_horizontal_summary(),
            "min_horizontal_at": self.world.min_horizontal_at,
            "min_horizontal_by_state_m": self.world.min_horizontal_by_state_m,
            "swarm_relayed": self.swarm.relayed,
            "vehicles": [{**ap.summary(), "ranging_sent": sensor.sent}
                         for ap, sensor in zip(self.aps, self.sensors, strict=True)],
            "links": {link.name: {**link.counts, "rx_signature_rejected": link.signature_rejected()}
                      for link in self.links},
        }
