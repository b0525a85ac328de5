"""The onboard decision loop: one :class:`FlightController` per companion computer.

Sequence: connect, wait for a healthy vehicle (asking for the telemetry it needs), arm, take
off to the flight altitude, offboard, fly to the start cell; then for every episode the sitl
(or a mission) announces, decide at each step on the autopilot's clock; at the end (all
done, ``steps`` reached, or a signal) return home and land.

Decision ``k`` of an episode that starts at ``t0`` happens at autopilot time
``t0 + (k - 1) dt_s``, as in the learning simulator: the state is taken then (after the
ranging scan of that time and the peers' reports for it, each waited for a bounded time), the
new setpoint is sent at once and streamed until the next decision. Between decisions the
current setpoint is re-sent every ``setpoint_period_s`` of autopilot time and at least every
``setpoint_wall_period_s`` of wall time, so the offboard timeout (in simulated time on a
sped-up sitl) is never hit.

Failsafes (``controller.failsafe``): autopilot heartbeat lost -> hold (stream the current
position) -> RTL or LAND after ``failsafe_delay_s``; the link back -> resume or stay safe.
"""

from __future__ import annotations

import logging
import math
import select
import time
from collections import Counter
from typing import Any

import numpy as np

from mav_sat.onboard.controller.config import ControllerConfig
from mav_sat.onboard.controller.decision import DecisionMaker
from mav_sat.onboard.controller.failsafe import FAILSAFE, Failsafe
from mav_sat.onboard.controller.lattice import LatticeCell
from mav_sat.onboard.frames import AreaPlacement, GeodeticOrigin, earth_radii_m
from mav_sat.onboard.geofence import Geofence
from mav_sat.onboard.link.base import Announcement, LinkError, Scan, VehicleLink
from mav_sat.onboard.swarm import PeerTable, SwarmLink, merge_points, report_key
from mav_sat.onboard.tracker import Tracker, TrackerConfig
from mav_sat.policy import Policy

log = logging.getLogger(__name__)

__all__ = ["FlightController", "placement_for_home", "parse_origin"]

TO_START, READY, EPISODE, HOLD, FAILSAFE_PHASE, RETURNING, DONE = (
    "to_start", "ready", "episode", "hold", "failsafe", "returning", "done")
#: Autopilot time without LOCAL_POSITION_NED (while other messages come) before asking again (s).
TELEMETRY_STALE_S = 1.0
#: Covariance (m^2) given to a peer's reported target position when fused into the tracker.
PEER_POINT_COV = np.diag([0.25, 0.25])


def parse_origin(text: str) -> GeodeticOrigin:
    parts = text.split(",")
    try:
        lat, lon, alt = (float(p) for p in parts)
    except ValueError:
        raise ValueError(f"--area-origin must be LAT,LON,ALT (deg, deg, m), got {text!r}") from None
    return GeodeticOrigin(lat, lon, alt)


def placement_for_home(home_lat_deg: float, home_lon_deg: float, home_amsl_m: float,
                       home_area_m: tuple[float, float]) -> AreaPlacement:
    """The area placement whose point ``home_area_m`` (on the ground) is the given home."""
    hx, hy = home_area_m
    lat0 = home_lat_deg
    for _ in range(3):  # the radii depend (weakly) on the origin's latitude
        r_m, _ = earth_radii_m(lat0)
        lat0 = home_lat_deg - math.degrees(hy / r_m)
    _, r_n = earth_radii_m(lat0)
    lon0 = home_lon_deg - math.degrees(hx / (r_n * math.cos(math.radians(lat0))))
    return AreaPlacement(GeodeticOrigin(lat0, lon0, home_amsl_m), home_area_m=(hx, hy))


class FlightController:
    """The controller of one vehicle.

    Args:
        cfg: configuration.
        policy: the loaded, checked policy.
        link: the autopilot link (not yet connected).
        swarm_factory: builds the swarm link once the area placement is known (or None).
        ranging_link: a separate link for the ranging sensor, or None (use ``link``).
        signing_key: MAVLink 2 key for the swarm link.
    """

    def __init__(self, cfg: ControllerConfig, policy: Policy, link: VehicleLink,
                 ranging_link: VehicleLink | None = None, signing_key: bytes | None = None,
                 recorder: Any = None) -> None:
        self.cfg = cfg
        self.recorder = recorder  # mav_sat.viz.Recorder or None (no recording: every hook skipped)
        self.policy = policy
        self.sc = policy.scenario
        self.link = link
        self.ranging_link = ranging_link
        self.signing_key = signing_key
        self.use_ranging = cfg.ranging_url is not None
        self.fence = Geofence.from_scenario(self.sc, cfg.alt_min_m, cfg.alt_max_m, cfg.fence_margin_m)
        self.decider = DecisionMaker(policy, cfg.agent, self.fence, cfg.altitude, cfg.merge_radius_m)
        self.start = (float(self.sc.agent_start_m[0]), float(self.sc.agent_start_m[1]))
        self.lattice = LatticeCell(self.start, 1.0, cfg.arrival_tol_m, cfg.resnap_dist_m)
        self.tracker = Tracker(TrackerConfig.from_scenario(self.sc))
        self.peers = PeerTable(cfg.sysid, self.sc.n_agents, cfg.peer_stale_s)
        self.swarm: SwarmLink | None = None
        self.failsafe = Failsafe(cfg.heartbeat_timeout_s, cfg.heartbeat_timeout_wall_s, cfg.failsafe_delay_s,
                                 cfg.failsafe, cfg.on_recovery)
        self.placement: AreaPlacement | None = None
        self.phase = TO_START
        self.stop_requested = ""
        self.all_done = False
        self.setpoint: tuple[float, float, float] | None = None
        self._sp_ap = -math.inf
        self._sp_wall = -math.inf
        self._last_rx_wall = time.monotonic()
        self._failsafe_cmd_wall = -math.inf
        self._telemetry_req_wall = -math.inf
        # episode bookkeeping
        self.episode: int | None = None
        self.ep_start_s = 0.0
        self.k_next = 1
        self.reported = False
        self.finished: set[int] = set()
        self.last_scan_s = -math.inf
        self._own_detected: list[tuple[int, float, float, float, float]] = []
        self._phase_before_hold = TO_START
        self._own_cache: tuple[Any, Any] = (None, None)
        self._ned_cache: tuple[Any, Any] = (None, None)
        # results
        self.stats: Counter[str] = Counter()
        self.latencies_s: list[float] = []
        self.episodes_flown: list[int] = []

    # -- setup -----------------------------------------------------------------------------
    def setup(self) -> None:
        cfg = self.cfg
        self.link.connect(cfg.connect_timeout_s)
        self.link.request_telemetry()
        self.link.wait_healthy(cfg.healthy_timeout_s)
        if self.ranging_link is not None:
            self.ranging_link.open()  # type: ignore[attr-defined]
        s = self.link.state
        home = s.home
        if home is None and s.geodetic is not None:  # no HOME_POSITION: the ground below us
            home = (s.geodetic[0], s.geodetic[1], s.geodetic[2] - s.geodetic[3])
        if home is None:
            raise LinkError("no home position from the autopilot")
        if cfg.area_origin:
            origin = parse_origin(cfg.area_origin)
            hx, hy, _ = AreaPlacement(origin).geodetic_to_area(home[0], home[1], home[2])
            self.placement = AreaPlacement(origin, home_area_m=(float(hx), float(hy)))
        else:
            self.placement = placement_for_home(home[0], home[1], home[2], self.start)
        log.info("area placement: origin %s, home at %s (area frame)", self.placement.origin,
                 self.placement.home_area_m)
        if cfg.swarm_url is not None:
            self.swarm = SwarmLink(cfg.swarm_url, cfg.sysid, self.peers, self.placement, self.signing_key)
        self.take_control()

    def take_control(self) -> None:
        """Arm and take off if needed, enter offboard at the current position, head for start."""
        cfg, s = self.cfg, self.link.state
        if not (s.armed and s.in_air()):
            self.link.arm()
            self.link.takeoff(cfg.altitude)
            deadline = time.monotonic() + 60.0
            while True:
                self._pump(0.02)
                alt = self.own_area()
                if alt is not None and abs(alt[2] - cfg.altitude) < 0.5:
                    break
                if time.monotonic() >= deadline:
                    raise LinkError(f"vehicle {cfg.sysid} did not reach {cfg.altitude} m within 60 s")
        here = self.own_area()
        x, y = (here[0], here[1]) if here is not None else self.start
        c = self.decider.fence_point(x, y)
        self.link.start_offboard(*self.to_ned(c.x_m, c.y_m, c.altitude_m))
        self.set_setpoint(self.start[0], self.start[1])
        self.phase = TO_START
        log.info("vehicle %d in offboard, flying to the start cell", cfg.sysid)

    # -- frames ----------------------------------------------------------------------------
    def own_area(self) -> tuple[float, float, float] | None:
        """Own position, area frame (cached per LOCAL_POSITION_NED: the loop asks often)."""
        ned = self.link.state.ned
        if ned is None or self.placement is None:
            return None
        if self._own_cache[0] is not ned:
            x, y, a = self.placement.ned_to_area(*ned)
            self._own_cache = (ned, (float(x), float(y), float(a)))
        return self._own_cache[1]

    def to_ned(self, x: float, y: float, alt: float) -> tuple[float, float, float]:
        assert self.placement is not None
        key = (x, y, alt)
        if self._ned_cache[0] != key:
            n, e, d = self.placement.area_to_ned(x, y, alt)
            self._ned_cache = (key, (float(n), float(e), float(d)))
        return self._ned_cache[1]

    def set_setpoint(self, x: float, y: float) -> None:
        c = self.decider.fence_point(x, y)
        if c.clamped:
            self.stats["geofence_clamps"] += 1
        self.setpoint = (c.x_m, c.y_m, c.altitude_m)
        self._send_setpoint()

    def _send_setpoint(self) -> None:
        if self.setpoint is None:
            return
        x, y, a = self.setpoint
        if not self.fence.contains(x, y, a):  # cannot happen: the last gate
            self.stats["setpoints_outside_fence"] += 1
            return
        self.link.send_position_ned(*self.to_ned(x, y, a))
        self.stats["setpoints_sent"] += 1
        self._sp_ap = self.link.state.time_s or 0.0
        self._sp_wall = time.monotonic()

    # -- the loop --------------------------------------------------------------------------
    def _fds(self) -> list[int]:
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

    def _pump(self, timeout_s: float) -> None:
        """Wait (bounded) for traffic, then process everything that came."""
        fds = self._fds()
        if timeout_s > 0 and fds:
            try:
                select.select(fds, [], [], timeout_s)
            except (OSError, ValueError):
                time.sleep(timeout_s)
        before = sum(self.link.state.received.values())
        events: list[Scan | Announcement] = list(self.link.poll(0.0))
        if self.ranging_link is not None:
            events.extend(e for e in self.ranging_link.poll(0.0) if isinstance(e, Scan))
        if sum(self.link.state.received.values()) != before:
            self._last_rx_wall = time.monotonic()
        now = self.ap_now()
        for ev in events:
            if isinstance(ev, Scan):
                self._on_scan(ev)
            else:
                self._on_announcement(ev.name, ev.value, ev.time_s)
        if self.swarm is not None:
            for name, value, t in self.swarm.poll(now):
                self._on_announcement(name, value, t)

    def ap_now(self) -> float:
        t = self.link.state.time_s
        return -math.inf if t is None else t

    def run(self) -> dict[str, Any]:
        """Fly until done; returns the summary. Never leaves the vehicle without a command."""
        try:
            self.setup()
            while self.phase != DONE:
                self.step()
        finally:
            self.close()
        return self.summary()

    def _check_telemetry(self) -> None:
        """Position telemetry must keep coming while the heartbeat does: ask again if not."""
        s = self.link.state
        if s.time_s is None or s.ned_time_s is None:
            return
        wall = time.monotonic()
        if s.time_s - s.ned_time_s > TELEMETRY_STALE_S and wall - self._telemetry_req_wall > 2.0:
            self._telemetry_req_wall = wall
            self.stats["telemetry_rerequests"] += 1
            log.warning("vehicle %d: no LOCAL_POSITION_NED for %.1f s: asking for telemetry again",
                        self.cfg.sysid, s.time_s - s.ned_time_s)
            self.link.request_telemetry()

    def step(self) -> None:
        """One loop iteration (public for tests)."""
        cfg = self.cfg
        self._pump(0.01)
        self._check_failsafe()
        self._check_telemetry()
        if self.phase == FAILSAFE_PHASE and self.stop_requested:
            self.phase = DONE  # the autopilot flies its failsafe; nothing more to command
            return
        if self.phase in (HOLD, FAILSAFE_PHASE):
            if self.phase == HOLD:
                self._stream()
            elif self.failsafe.state == FAILSAFE:
                self._repeat_failsafe_command()
            return
        if self.stop_requested or (cfg.steps and self.stats["steps_flown"] >= cfg.steps) or (
                self.all_done and self.phase != EPISODE):
            self.return_and_land()
            return
        here = self.own_area()
        if self.phase == TO_START and here is not None and self.lattice_at_start(here):
            self.phase = READY
        if self.phase == EPISODE:
            self._episode_step()
        self._stream()

    def lattice_at_start(self, here: tuple[float, float, float]) -> bool:
        return (math.hypot(here[0] - self.start[0], here[1] - self.start[1]) <= 0.3
                and abs(here[2] - self.cfg.altitude) <= 0.3)

    def _stream(self) -> None:
        if (self.ap_now() - self._sp_ap >= self.cfg.setpoint_period_s
                or time.monotonic() - self._sp_wall >= self.cfg.setpoint_wall_period_s):
            self._send_setpoint()

    # -- inputs ----------------------------------------------------------------------------
    def _on_scan(self, scan: Scan) -> None:
        if not self.use_ranging:
            return
        self.stats["scans"] += 1
        here = self.own_area()
        if self.phase != EPISODE or here is None:
            return
        try:
            self.tracker.step(scan.time_s, here[:2], scan.returns)
        except ValueError as exc:  # clock went backwards (reboot): start over
            log.warning("tracker reset: %s", exc)
            self.tracker.reset()
            self.stats["tracker_resets"] += 1
            return
        self.last_scan_s = scan.time_s

    def _on_announcement(self, name: str, value: int, time_s: float) -> None:
        if name == "EP_END":
            if value == -1:
                self.all_done = True
            elif value == self.episode and self.phase == EPISODE:
                self._end_episode()
            return
        if name != "EP_START" or value in self.finished or value < 0:
            return
        if self.phase == EPISODE and value == self.episode:
            return
        if self.phase not in (READY, TO_START, EPISODE):
            return
        now = self.ap_now()
        if now >= time_s + self.sc.horizon_steps * self.sc.dt_s:
            return  # an old announcement
        was_ready = self.phase == READY
        self.episode, self.ep_start_s = value, time_s
        self.phase = EPISODE
        self.tracker.reset()
        self.peers.forget_reports()
        self.last_scan_s = -math.inf
        self.reported = False
        here = self.own_area()
        # Announced before its start, an episode is scheduled only once every vehicle is at the
        # start cell (the world's readiness rule): our own, slightly older, position may lag.
        if was_ready or here is None or now < time_s:
            self.lattice.reset(self.start)
        else:
            self.lattice.reset((here[0], here[1]))
            self.stats["rejoins"] += 1
        self.k_next = 1 if now < time_s else int(math.floor((now - time_s) / self.sc.dt_s + 1e-9)) + 1
        log.info("episode %d: start at %.3f s, first decision k=%d", value, time_s, self.k_next)
        if self.recorder is not None:
            self.recorder.log_event("episode", f"episode {value} starts at {time_s:.1f} s, first decision "
                                    f"k={self.k_next}", t_s=time_s, agent_id=self.cfg.agent, level="INFO")

    def _end_episode(self) -> None:
        if self.episode is not None:
            self.finished.add(self.episode)
            self.episodes_flown.append(self.episode)
        self.phase = TO_START
        self.set_setpoint(*self.start)

    # -- decisions -------------------------------------------------------------------------
    def _episode_step(self) -> None:
        sc, cfg = self.sc, self.cfg
        now = self.ap_now()
        if self.k_next > sc.horizon_steps:
            if now >= self.ep_start_s + sc.horizon_steps * sc.dt_s:
                self._end_episode()
            return
        t_dec = self.ep_start_s + (self.k_next - 1) * sc.dt_s
        if now < t_dec:
            return
        key = report_key(self.episode or 0, self.k_next)
        if not self.reported:
            scan_in = not self.use_ranging or self.last_scan_s >= t_dec - 1e-6
            if not scan_in and now < t_dec + cfg.scan_wait_s:
                return
            if not scan_in:
                self.stats["scan_waits_timed_out"] += 1
            self._own_detected = self._detected_tracks(t_dec)
            if self.swarm is not None:
                self.swarm.send_reports(self._own_detected, key, int(round(t_dec * 1000)))
            self.reported = True
        if self.swarm is not None and not self.peers.reports_complete(key, now, self._slow_peers()):
            if now < t_dec + cfg.report_wait_s:
                return
            self.stats["report_waits_timed_out"] += 1
            log.debug("k=%d: reports missing from %s", self.k_next,
                      sorted(s for s in self.peers.reporting_peers(now) if key not in self.peers.peers[s].reports))
        self._decide(key, now)

    def _slow_peers(self) -> set[int]:
        """Peers whose last report came later after its decision time than a decision may
        wait (a slow or delayed link): waiting for them would only make every decision late,
        so their previous report stands in at once."""
        slow = set()
        for s, p in self.peers.peers.items():
            if p.report_key is None or p.report_time_s is None or p.report_key // 1000 != self.episode:
                continue
            t_dec = self.ep_start_s + (p.report_key % 1000 - 1) * self.sc.dt_s
            if p.report_time_s - t_dec > self.cfg.report_wait_s:
                slow.add(s)
        return slow

    def _detected_tracks(self, t_dec: float) -> list[tuple[int, float, float, float, float]]:
        """Own confirmed (and, with ``detect_tentative``, tentative) tracks with a return in
        the latest scan, if that scan is recent."""
        if not self.use_ranging or self.last_scan_s < t_dec - 0.25:
            return []
        out = []
        for t in self.tracker.tracks:
            if t.detected and (t.confirmed or self.cfg.detect_tentative):
                out.append((t.id, float(t.x[0]), float(t.x[2]), float(t.x[1]), float(t.x[3])))
        return out

    def _decide(self, key: int, now: float) -> None:
        t0 = time.perf_counter()
        peer_raw, n_stale = self.peers.reports(key)
        self.stats["stale_peer_reports"] += n_stale
        # peers report the same targets: merge first (one fused point per target)
        peer_pts = [tuple(p) for p in merge_points(peer_raw, self.cfg.merge_radius_m)]
        own_pts = [(x, y) for _, x, y, _, _ in self._own_detected]
        targets = self.decider.known_targets(own_pts, peer_pts)
        here = self.own_area()
        cell = self.lattice.at_decision(None if here is None else (here[0], here[1]))
        peers_xy = [(p[0], p[1]) for p in self.peers.fresh_positions(now).values()]
        d = self.decider.decide(cell, peers_xy, targets)
        if d.setpoint.clamped:
            self.stats["geofence_clamps"] += 1
        self.lattice.command((d.setpoint.x_m, d.setpoint.y_m))
        self.setpoint = (d.setpoint.x_m, d.setpoint.y_m, d.setpoint.altitude_m)
        self._send_setpoint()
        self.latencies_s.append(time.perf_counter() - t0)
        if self.recorder is not None:  # after the setpoint went out: logging never delays it
            self._log_decision(d, cell)
        # the peers' points also refine our own tracks: after the setpoint, off the critical path
        if peer_pts and self.use_ranging and self.tracker.time_s is not None:
            try:
                self.tracker.update_points(self.tracker.time_s, peer_pts, PEER_POINT_COV, initiate=False)
            except ValueError:
                pass
        self.stats["steps_flown"] += 1
        self.stats["decision_lag_ms_sum"] += int(round((now - (self.ep_start_s + (self.k_next - 1)
                                                                * self.sc.dt_s)) * 1000))
        log.debug("lag %.3f ep %s k=%d at %.3f: cell %s action %d -> %s, known %d, peers %d",
                  now - (self.ep_start_s + (self.k_next - 1) * self.sc.dt_s), self.episode,
                  self.k_next, now, cell, d.action, d.cell, d.n_known, d.n_peers)
        self.k_next += 1
        self.reported = False

    def _log_decision(self, d: Any, cell: Any) -> None:
        """Recording hook: what this controller believed and chose at decision ``k_next``."""
        from mav_sat.viz import global_step

        sc, k = self.sc, self.k_next
        t_dec = self.ep_start_s + (k - 1) * sc.dt_s
        events = []
        if d.setpoint.clamped:
            events.append(("geofence", f"setpoint clamped to ({d.setpoint.x_m:.1f}, {d.setpoint.y_m:.1f})"))
        self.recorder.log_decision(
            self.cfg.agent, t_dec, global_step(self.episode or 0, k - 1, sc.horizon_steps), cell,
            sc.action_names[d.action], self.policy.q_values(self.cfg.agent, d.features), self.setpoint,
            tracks=[(t.id, t.pos_area, t.pos_cov) for t in self.tracker.confirmed_tracks],
            events=events, action_index=d.action, k=k)

    # -- failsafes -------------------------------------------------------------------------
    def _check_failsafe(self) -> None:
        wall = time.monotonic()
        ap_age, wall_age = self.link.heartbeat_age(wall)
        event = self.failsafe.update(ap_age, wall_age, wall - self._last_rx_wall, self.ap_now(), wall)
        if not event:
            return
        log.warning("vehicle %d: %s", self.cfg.sysid, event)
        if self.recorder is not None:
            t = self.ap_now()
            self.recorder.log_event("link" if event in ("heartbeat_lost", "link_recovered") else "failsafe", event,
                                    t_s=t if math.isfinite(t) else None, agent_id=self.cfg.agent)
        self.stats[f"failsafe_{event}" if not event.startswith("failsafe") else event] += 1
        if event == "heartbeat_lost":
            self._phase_before_hold = self.phase
            self.phase = HOLD
            here = self.own_area()
            if here is not None:
                self.set_setpoint(here[0], here[1])
        elif event == "link_recovered":
            self.phase = TO_START if self._phase_before_hold != EPISODE else EPISODE
            if self.phase == TO_START:
                self.set_setpoint(*self.start)
            else:  # back to the lattice, at the current step (the missed decisions are gone)
                now = self.ap_now()
                k_now = int(math.floor((now - self.ep_start_s) / self.sc.dt_s + 1e-9)) + 1
                self.k_next = max(self.k_next, k_now)
                self.reported = False
                if self.lattice.cell is not None:
                    self.set_setpoint(*self.lattice.cell)
        elif event.startswith("failsafe_"):
            self.phase = FAILSAFE_PHASE
            self._repeat_failsafe_command()
        elif event == "resumed":
            try:
                self.take_control()
            except LinkError as exc:
                log.warning("could not take control again: %s", exc)
        elif event == "recovered_staying_safe":
            self.phase = DONE

    def _repeat_failsafe_command(self) -> None:
        wall = time.monotonic()
        if wall - self._failsafe_cmd_wall < 1.0:
            return
        self._failsafe_cmd_wall = wall
        if self.cfg.failsafe == "rtl":
            self.link.return_to_launch()
        else:
            self.link.land()

    # -- the end ---------------------------------------------------------------------------
    def return_and_land(self, timeout_s: float = 60.0) -> None:
        """Fly home at the flight altitude, land, wait (bounded) for the touchdown."""
        log.info("vehicle %d: returning and landing (%s)", self.cfg.sysid,
                 self.stop_requested or ("all episodes done" if self.all_done else "steps reached"))
        self.phase = RETURNING
        assert self.placement is not None
        hx, hy = self.placement.home_area_m
        self.set_setpoint(hx, hy)
        deadline = time.monotonic() + min(20.0, timeout_s)
        while time.monotonic() < deadline:
            self._pump(0.02)
            self._stream()
            here = self.own_area()
            if here is not None and math.hypot(here[0] - hx, here[1] - hy) < 0.5:
                break
        deadline = time.monotonic() + timeout_s
        next_cmd = 0.0
        touchdown_wall: float | None = None
        while time.monotonic() < deadline:
            s = self.link.state
            if time.monotonic() >= next_cmd and touchdown_wall is None:
                self.link.land()
                next_cmd = time.monotonic() + 1.0
            self._pump(0.05)
            if s.landed_state == 1 and touchdown_wall is None:
                touchdown_wall = time.monotonic()
            # done when disarmed (autopilots disarm a few seconds after touchdown), or a while
            # after the touchdown if this one does not
            if not s.armed or (touchdown_wall is not None and time.monotonic() - touchdown_wall > 5.0):
                log.info("vehicle %d: landed (armed %s, landed state %d)", self.cfg.sysid, s.armed, s.landed_state)
                break
            if time.monotonic() - self._last_rx_wall > max(3.0, self.cfg.heartbeat_timeout_wall_s):
                log.warning("vehicle %d: link silent while landing; leaving it to the autopilot",
                            self.cfg.sysid)
                break
        else:
            log.warning("vehicle %d: not landed after %.0f s; leaving it to the autopilot", self.cfg.sysid, timeout_s)
        self.phase = DONE

    def close(self) -> None:
        for obj in (self.swarm, self.ranging_link, self.link):
            if obj is not None:
                try:
                    obj.close()
                except Exception:  # noqa: BLE001 - closing must not mask the real error
                    pass

    def summary(self) -> dict[str, Any]:
        lat = np.array(self.latencies_s) * 1000.0
        st = self.stats
        dropped = dict(self.link.state.dropped)
        if self.swarm is not None:
            dropped.update({f"swarm_{k}": v for k, v in self.swarm.dropped.items()})
        return {
            "agent": self.cfg.agent, "sysid": self.cfg.sysid, "flavour": self.link.flavour,
            "backend": self.cfg.backend, "steps_flown": st["steps_flown"],
            "setpoints_sent": st["setpoints_sent"], "geofence_clamps": st["geofence_clamps"],
            "setpoints_outside_fence": st["setpoints_outside_fence"],
            "failsafe_events": dict(self.failsafe.events),
            "episodes_flown": self.episodes_flown, "late_arrivals": self.lattice.late,
            "resnaps": self.lattice.resnaps, "rejoins": st["rejoins"],
            "scan_waits_timed_out": st["scan_waits_timed_out"],
            "report_waits_timed_out": st["report_waits_timed_out"],
            "stale_peer_reports": st["stale_peer_reports"],
            "telemetry_rerequests": st["telemetry_rerequests"],
            "mean_decision_lag_ms": (st["decision_lag_ms_sum"] / st["steps_flown"]) if st["steps_flown"] else None,
            "decision_latency_ms": {"p50": float(np.percentile(lat, 50)) if lat.size else None,
                                    "p99": float(np.percentile(lat, 99)) if lat.size else None},
            "dropped_messages": dropped, "tracker_births": self.tracker.n_births,
            "stopped_by": self.stop_requested or ("done" if self.all_done else ""),
        }
