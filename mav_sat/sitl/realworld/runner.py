"""The world around real autopilots: rogue drones, LiDAR returns, truth and episode starts.

``python -m mav_sat.sitl.realworld`` (:mod:`mav_sat.sitl.realworld.cli`) runs the same
:class:`mav_sat.sitl.world.World` as the fake (targets, scoring with ``mav_sat.learning.rewards``,
the episode protocol and the team start command), but its vehicles are real autopilots read
from their own ground-station links (``mav_sat.sitl.realworld.telemetry``): nothing here
simulates a vehicle. Around them it

* reads each autopilot's reports (PX4 SIH: UDP 14550, requests to 18570 + i; ArduCopter: TCP
  5762 + 10 i), converting lat/lon into the area frame from the team's ``--area-origin``;
* moves the rogue drones on its own clock (wall time x ``--speedup``, the autopilots'
  simulation speed-up) and sends each companion its LiDAR returns (OBSTACLE_DISTANCE from
  sysid i + 1, component 158, earth-fixed 72 x 5 degree sectors, ``mav_sat.sitl.ranging``; with the
  fake's noise, dropout and false returns) to UDP ``--ranging-port-base + i``, the companion's
  ranging link (``mav-sat fly --ranging udpin:127.0.0.1:PORT``). Each scan is stamped with that
  autopilot's own clock (``time_boot``) and taken on a 10 Hz grid aligned with the episode start
  as mapped onto that clock (the companion's decision times);
* relays the swarm link (``mav_sat.sitl.swarm.SwarmHub``, a dumb datagram relay on ``--swarm-hub-port``
  to companion i on ``--swarm-port-base + i``: the stand-in for a mesh radio, which gives every
  companion what the others send) and sends the team command there as a ground station would;
  the companions send their own positions and tracks, the hub adds nothing;
* writes the truth record (``--truth``) and F from the autopilots' reported positions;
  counts each reported position outside the area (``outside_area_samples``) and the smallest
  3-D distance between two airborne vehicles (``min_separation_m``).

Episodes are scheduled only once every vehicle is ready (armed, airborne, in OFFBOARD/GUIDED,
within ``--ready-tol-m`` of the start cell at its altitude layer), as the fake's world does.

Imports: numpy, pymavlink (through ``mav_sat.sitl.link``), ``mav_sat.learning``, ``mav_sat.sitl``; never the controller.
"""

from __future__ import annotations

import logging
import math
import select
import time
from dataclasses import dataclass
from typing import IO, Any

import numpy as np

from mav_sat.learning.episodes import Episodes
from mav_sat.learning.scenario import Scenario, target_positions
from mav_sat.sitl.clock import SimClock
from mav_sat.sitl.config import (
    RANGING_COMPID,
    STACKS,
    TEAM_GCS_COMPID,
    TEAM_GCS_SYSID,
    SitlConfig,
    Stack,
    parse_area_origin,
)
from mav_sat.sitl.geodesy import AreaGeodesy
from mav_sat.sitl.link import Link, Sender
from mav_sat.sitl.ranging import RangingSensor
from mav_sat.sitl.realworld.telemetry import TcpTelemetry, TelemetryVehicle, UdpTelemetry
from mav_sat.sitl.sim import MAX_TICKS_PER_POLL, vehicle_homes
from mav_sat.sitl.swarm import SwarmHub
from mav_sat.sitl.world import DONE, RUNNING, SCHEDULED, TEAM_START, World

log = logging.getLogger(__name__)

#: Below this altitude above home (m) a vehicle does not count for the separation (on the ground).
SEPARATION_MIN_ALT_M = 1.0


class WallClock(SimClock):
    """The world's clock around real autopilots: wall time x speed factor.

    The team start goes out in the autopilots' UNIX time, which SITL takes from the host's clock
    (only ``time_boot`` runs sped up): a start ``d`` world-seconds ahead is sent as host time +
    ``d``, which each companion maps onto its autopilot's clock as ``d`` autopilot seconds ahead."""

    def unix_at(self, sim_s: float) -> float:
        return time.time() + (sim_s - self.now_s)


class ReportedWorld(World):
    """The fake's :class:`~mav_sat.sitl.world.World` on real autopilots' clocks.

    Each autopilot keeps its own clock (``time_boot``; SITL instances boot at different times,
    and a loaded host may run one slower than another). When an episode is scheduled ``d`` world
    seconds ahead, vehicle i's start is ``d`` seconds ahead on its own clock (``start_boot[i]``);
    step ``k`` is scored with each vehicle's reported position at ``start_boot[i] + k dt`` on its
    clock (interpolated between reports), once every vehicle has reported past it (a vehicle
    silent for 3 s of world time counts with its latest report: ``late_steps``). The team start
    goes to companion i in its autopilot's UNIX time, ``start_boot[i]`` + that autopilot's
    SYSTEM_TIME offset: in the field every vehicle has the same GPS time and one value would do,
    but each SITL instance starts its GPS clock from the host's at its own boot and runs it with
    its simulated time (ArduCopter), so their UNIX clocks differ by seconds.
    """

    def __init__(self, *args: Any, team_senders: list[Sender], **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.team_senders = team_senders
        self.start_boot: list[float | None] = [None] * len(self.vehicles)
        self.late_steps = 0

    def on_scheduled(self) -> None:
        ahead = (self.start_tick - self.clock.tick) * self.clock.dt_s
        for i, v in enumerate(self.vehicles):
            t = v.time_s()
            self.start_boot[i] = t + ahead if math.isfinite(t) else None

    def episode_time_of(self, i: int) -> float:
        """Episode time on vehicle i's clock (s; 0 before the start and between episodes)."""
        start = self.start_boot[i]
        if self.state != RUNNING or start is None:
            return 0.0
        return min(max(0.0, self.vehicles[i].time_s() - start), self.scenario.horizon_steps * self.scenario.dt_s)

    def step_positions(self, tick: int) -> tuple[np.ndarray, list[float]] | None:
        k = self.step_k + 1
        world_due = self.start_tick + k * self.ticks_per_step
        if tick < world_due:
            return None
        xy, alts = [], []
        for i, v in enumerate(self.vehicles):
            start = self.start_boot[i]
            got = v.sample_at(start + k * self.scenario.dt_s) if start is not None else None  # type: ignore[attr-defined]
            if got is None:
                if tick < world_due + 3 * self.ticks_per_s:
                    return None
                got = (v.x, v.y, v.alt)
                self.late_steps += 1
            xy.append(got[:2])
            alts.append(got[2])
        return np.asarray(xy, dtype=np.float64), alts

    def _send_team(self, kind: int, episode: int, start_unix_s: float = 0.0) -> None:
        for i, (v, snd) in enumerate(zip(self.vehicles, self.team_senders, strict=True)):
            unix = start_unix_s
            off, start = getattr(v, "unix_minus_boot_s", None), self.start_boot[i]
            if kind == TEAM_START and off is not None and start is not None:
                unix = start + off
            self.team_command(snd, kind, episode, unix)


@dataclass(frozen=True)
class Autopilots:
    """Where the real autopilots are.

    Attributes:
        stack: px4-sih or arducopter.
        instances: each vehicle's instance number i (PX4: UDP 18570 + i; ArduCopter: TCP 5762 + 10 i).
        speed_factor: their simulation speed-up (PX4_SIM_SPEED_FACTOR / ArduCopter --speedup).
        gcs_port: the UDP port every PX4 sends its ground-station stream to.
        telemetry_host: the address the autopilots are reached at.
    """

    stack: Stack
    instances: tuple[int, ...]
    speed_factor: float = 1.0
    gcs_port: int = 14550
    telemetry_host: str = "127.0.0.1"

    def __post_init__(self) -> None:
        if self.stack not in STACKS:
            raise ValueError(f"--firmware must be one of {STACKS}, got {self.stack!r}")
        if not (math.isfinite(self.speed_factor) and self.speed_factor > 0):
            raise ValueError(f"--speedup must be > 0, got {self.speed_factor}")
        if len(set(self.instances)) != len(self.instances) or any(i < 0 for i in self.instances):
            raise ValueError(f"--instances must be distinct numbers >= 0, got {self.instances}")
        if self.stack == "px4-sih" and any(i == 10 or i - 40 in self.instances for i in self.instances):
            raise ValueError(f"PX4 instances {self.instances}: instance i sends its companion link to UDP 14540 + i, "
                             "which is the ground station's 14550 for 10 and instance i - 40's own 14580 + (i - 40): "
                             "use a team without 10 and without two instances 40 apart, e.g. 0..9, 11..39 or 51..58")


class RealWorld:
    """The world process around ``aps.instances`` real autopilots (one per vehicle).

    Args:
        cfg: the world's settings (a SitlConfig: readiness, ports of the swarm link, ranging
            imperfections, faults of the ``ranging`` and ``swarm`` links, area origin, homes).
        aps: where the autopilots are.
        scenario, episodes: what to fly.
        truth: open text file for the truth record, or None.
        ranging_port_base: companion i's ranging link listens on UDP host:base + i.
        homes: each vehicle's home (area frame, m), for the truth header; default the fake's rule.
    """

    def __init__(self, cfg: SitlConfig, aps: Autopilots, scenario: Scenario, episodes: Episodes,
                 truth: IO[str] | None, ranging_port_base: int = 14800,
                 homes: list[tuple[float, float]] | None = None) -> None:
        n = cfg.vehicles
        if len(aps.instances) != n:
            raise ValueError(f"{n} vehicles need {n} instance numbers, got {len(aps.instances)}")
        self.cfg, self.aps, self.scenario = cfg, aps, scenario
        self.clock = WallClock(cfg.physics_dt_s, aps.speed_factor)
        self.geo = AreaGeodesy(*parse_area_origin(cfg.area_origin))
        rngs = [np.random.default_rng(s) for s in np.random.SeedSequence(cfg.fault_seed).spawn(n + 2)]
        self.vehicles = [TelemetryVehicle(i, i + 1, home, self.geo, aps.speed_factor)
                         for i, home in enumerate(homes or vehicle_homes(cfg, scenario))]
        if len(self.vehicles) != n:
            raise ValueError(f"{n} vehicles need {n} homes, got {len(self.vehicles)}")
        host = aps.telemetry_host
        self.links: list[Link] = []
        self.telemetry: UdpTelemetry | TcpTelemetry
        if aps.stack == "px4-sih":
            self.telemetry = UdpTelemetry("0.0.0.0", aps.gcs_port, self.vehicles,
                                          [(host, 18570 + i) for i in aps.instances])
        else:
            self.telemetry = TcpTelemetry(self.vehicles, [(host, 5762 + 10 * i) for i in aps.instances])
        try:
            self.hub_link = Link("swarm", cfg.host, cfg.swarm_hub_port, [], cfg.fault_for("swarm", None), rngs[0], None)
            self.links.append(self.hub_link)
            self.ranging_link = Link("ranging", cfg.host, 0, [], cfg.fault_for("ranging", None), rngs[1], None)
            self.links.append(self.ranging_link)
        except OSError:
            self.close()
            raise
        now = lambda: self.clock.now_s  # noqa: E731 - the senders' clock
        self.swarm = SwarmHub(cfg, self.hub_link, self.vehicles, self.clock, None)
        # the team command only (no NAMED_VALUE_INT EP_START: its time is the fake's one clock),
        # to companion i in its own autopilot's UNIX time
        team = [Sender(TEAM_GCS_SYSID, TEAM_GCS_COMPID, [self.swarm.announcer_route(i)], now, None)
                for i in range(n)]
        self.world = ReportedWorld(cfg, scenario, episodes, self.vehicles, [], self.clock, truth,
                                   count_each_tick=False, team_senders=team)
        self.world.header_extra = {"autopilot": aps.stack, "instances": list(aps.instances),
                                   "speed_factor": aps.speed_factor, "positions": "reported by the autopilots"}
        self.sensors = []
        for i, v in enumerate(self.vehicles):
            snd = Sender(v.sysid, RANGING_COMPID, [(self.ranging_link, cfg.fault_for("ranging", i),
                                                    (cfg.host, ranging_port_base + i))], now, None)
            blackouts = [(a, b) for j, a, b in cfg.sensor_blackouts if j == i]
            self.sensors.append(RangingSensor(snd, scenario.detection_radius_m, cfg.range_noise_m,
                                              cfg.range_dropout, cfg.range_false_rate, blackouts, rngs[2 + i]))
        self.scan_period_s = 1.0 / cfg.ranging_rate_hz
        self.next_scan_s = [-math.inf] * n
        self.min_separation_m = math.inf
        self.min_separation_at: dict[str, Any] = {}
        self.stopping = False
        self.end_reason = ""
        self.handler_exceptions = 0

    def stop(self, reason: str = "stopped") -> None:
        self.stopping = True
        self.end_reason = self.end_reason or reason

    def close(self) -> None:
        for link in self.links:
            link.close()
        self.links = []
        self.telemetry.close()

    # -- the loop -----------------------------------------------------------------------
    def run(self) -> None:
        self.world.write_header()
        self.clock.start_wall_s = time.monotonic()
        while not self.stopping:
            self.telemetry.maintain()
            due = self.clock.due_tick()
            steps = 0
            while self.clock.tick < due and steps < MAX_TICKS_PER_POLL and not self.stopping:
                self.step()
                steps += 1
            socks = [self.hub_link.sock, *self.telemetry.fds()]
            timeout = max(0.0, min(0.02, self.clock.wall_time_of_tick(self.clock.tick + 1) - time.monotonic()))
            try:
                ready, _, _ = select.select(socks, [], [], timeout)
            except InterruptedError:
                continue
            if self.hub_link.sock in ready:
                self._guard(self._relay)
            self._guard(self._read_telemetry)
        self.world.write_end(self.handler_exceptions)

    def _guard(self, fn: Any) -> None:
        try:
            fn()
        except Exception:  # noqa: BLE001 - a trust boundary: counted, logged, the world goes on
            self.handler_exceptions += 1
            log.exception("error in %s", getattr(fn, "__name__", fn))

    def _relay(self) -> None:
        now = self.clock.now_s
        for m, addr in self.hub_link.receive(now):
            self.swarm.relay(m, addr, now)

    def _read_telemetry(self) -> None:
        for v in self.telemetry.receive():
            self.world.count_position(v.index, v.x, v.y)
            self._separation(v)

    def _separation(self, v: TelemetryVehicle) -> None:
        if v.alt < SEPARATION_MIN_ALT_M:
            return
        for w in self.vehicles:
            if w is v or not w.known or w.alt < SEPARATION_MIN_ALT_M:
                continue
            d = math.sqrt((v.x - w.x) ** 2 + (v.y - w.y) ** 2 + (v.alt - w.alt) ** 2)
            if d < self.min_separation_m:
                self.min_separation_m = d
                self.min_separation_at = {"world_time_s": round(self.clock.now_s, 2), "sysids": [v.sysid, w.sysid],
                                          "episode": self.world.episode, "state": self.world.state,
                                          "xyz": [[round(a, 2) for a in (u.x, u.y, u.alt)] for u in (v, w)]}

    def step(self) -> None:
        clock = self.clock
        clock.tick += 1
        self.world.step()
        self._ranging()
        for link in self.links:
            link.flush_delayed(clock.now_s)
        cfg = self.cfg
        if cfg.duration_s > 0 and clock.now_s >= cfg.duration_s:
            self.stop("duration reached")
        w = self.world
        if (cfg.exit_when_done and w.state == DONE and w.done_tick is not None
                and clock.tick - w.done_tick >= 3 * w.ticks_per_s):
            self.stop("all episodes done")

    def _ranging(self) -> None:
        """Each vehicle's scan on its own clock: a 10 Hz grid aligned with its episode start (so a
        scan comes at each decision time), the rogue drones at that vehicle's episode time."""
        w, sc = self.world, self.scenario
        e = min(w.episode, len(w.episodes) - 1)
        for i, (v, sensor) in enumerate(zip(self.vehicles, self.sensors, strict=True)):
            if not v.known:
                continue
            t = v.time_s()
            if t < self.next_scan_s[i]:
                continue
            targets = target_positions(sc, w.episodes.starts_m[e], w.episodes.pois_m[e], w.episode_time_of(i))
            sensor.send(self.clock.now_s, int(round(t * 1e6)), (v.x, v.y), targets)
            start = w.start_boot[i] if w.state in (SCHEDULED, RUNNING) else None
            period = self.scan_period_s
            phase = 0.0 if start is None else start % period
            self.next_scan_s[i] = phase + (math.floor((t - phase) / period + 1e-6) + 1) * period

    # -- results ------------------------------------------------------------------------
    def summary(self) -> dict[str, Any]:
        w = self.world
        return {
            "end_reason": self.end_reason, "stack": self.aps.stack, "instances": list(self.aps.instances),
            "speed_factor": self.aps.speed_factor,
            "world_time_s": round(self.clock.now_s, 3), "wall_time_s": round(self.clock.wall_elapsed_s(), 3),
            "episodes_done": len(w.results), "episodes": w.results,
            "handler_exceptions": self.handler_exceptions, "late_steps": w.late_steps,
            "outside_area_samples": list(w.outside_area_samples),
            "outside_area_max_m": [round(d, 4) for d in w.outside_area_max_m],
            "min_separation_m": None if math.isinf(self.min_separation_m) else round(self.min_separation_m, 3),
            "min_separation_at": self.min_separation_at, "swarm_relayed": self.swarm.relayed,
            "vehicles": [{"sysid": v.sysid, "positions": v.positions, "ranging_sent": s.sent,
                          "start_boot_s": None if b is None else round(b, 3), "statustext": v.texts[-20:],
                          # the last report: armed, flight mode, where (area frame) and its home
                          "final": {"armed": v.armed, "custom_mode": v.custom_mode, "home_xy": list(v.home_xy),
                                    "xyz": [round(a, 2) for a in (v.x, v.y, v.alt)] if v.known else None},
                          # how far the autopilot's UNIX clock (SYSTEM_TIME) is from this host's
                          "unix_minus_host_s": (None if v.unix_minus_boot_s is None or not v.known
                                                else round(v.unix_minus_boot_s + v.time_s() - time.time(), 3))}
                         for v, s, b in zip(self.vehicles, self.sensors, w.start_boot, strict=True)],
            "telemetry": self.telemetry.counts(),
            "links": {link.name: dict(link.counts) for link in self.links},
        }

