"""The onboard decision loop: one :class:`FlightController` per companion computer.

Sequence: connect, wait for a healthy vehicle (asking for the telemetry it needs), place the
area, then what the controller may do (``controller.connect``, "Authority"): without the
operator's go it waits on the ground and never arms; with it, arm, take off to the flight
altitude, offboard, fly to the start cell; an airborne vehicle is taken only in OFFBOARD /
GUIDED, selected by the operator. Then for
every episode the sitl (or a mission) announces, decide at each step on the autopilot's clock
(``controller.protocol``, times from ``controller.episode``); at the end (all done, ``steps``
reached, or a signal) return home and land (``controller.landing``).

The parts, each its own module:

* ``phase``: :class:`~mav_sat.onboard.controller.phase.Phase`, what the loop is doing;
* ``connect``: connection, area placement, arming, take-off, offboard (take control);
* ``pump``: the I/O pump (wait for traffic on every link, read it all) and telemetry re-requests;
* ``setpoints``: fence, frame conversion and the streamed setpoint (the only way one goes out);
* ``episode``: the episode clock, ``t_k = t0 + (k - 1) dt_s``;
* ``protocol``: announcements, scans, and when and with what each decision is taken;
* ``reactions``: what the loop does on each failsafe event (``controller.failsafe`` decides);
* ``landing``: back home, land, wait for the touchdown;
* ``modewatch``: a flight mode the controller did not command ends its commanding.

Safety: the controller stops commanding (and exits non-zero) when the mode changes without
its command or when it leaves the vehicle to a failsafe; any exception in the loop ends with
RTL or LAND (``failsafe``) before it propagates; a signal ends every wait (connect, take-off,
return) and the vehicle is landed if it flies.

This module holds the controller's state and one loop iteration (:meth:`FlightController.step`).
"""

from __future__ import annotations

import logging
import math
import time
from collections import Counter
from typing import Any

import numpy as np

from mav_sat.errors import ExitCode
from mav_sat.onboard.controller import connect, landing, protocol, reactions
from mav_sat.onboard.controller.config import ControllerConfig
from mav_sat.onboard.controller.connect import parse_origin, placement_for_home
from mav_sat.onboard.controller.decision import DecisionMaker
from mav_sat.onboard.controller.episode import EpisodeClock
from mav_sat.onboard.controller.failsafe import FAILSAFE, OK, Failsafe
from mav_sat.onboard.controller.lattice import LatticeCell
from mav_sat.onboard.controller.modewatch import LAND, RTL, ModeWatch, expected_modes
from mav_sat.onboard.controller.phase import Phase
from mav_sat.onboard.controller.protocol import PEER_POINT_COV, Detection
from mav_sat.onboard.controller.pump import IoPump
from mav_sat.onboard.controller.setpoints import SetpointStream
from mav_sat.onboard.frames import AreaPlacement
from mav_sat.onboard.geofence import Geofence
from mav_sat.onboard.link.base import LinkStopped, Scan, VehicleLink
from mav_sat.onboard.start import TeamCommand
from mav_sat.onboard.swarm import PeerTable, SwarmLink
from mav_sat.onboard.tracker import Tracker, TrackerConfig
from mav_sat.policy import Policy

log = logging.getLogger(__name__)

# PEER_POINT_COV, parse_origin and placement_for_home live in their parts; named here for
# the callers that import them from the loop (tools/bench_latency.py, tests).
__all__ = ["FlightController", "PEER_POINT_COV", "Phase", "parse_origin", "placement_for_home"]

#: At the start cell when within this horizontally and in altitude (m).
AT_START_TOL_M = 0.3
#: The emergency RTL / LAND on an exception is sent again this often (wall s) until confirmed ...
EMERGENCY_REPEAT_S = 1.0
#: ... for at most this long (wall s).
EMERGENCY_CONFIRM_S = 5.0
MAV_CMD_NAV_RETURN_TO_LAUNCH, MAV_CMD_NAV_LAND = 20, 21
MAV_RESULT_ACCEPTED = 0
#: A pause of the loop this long (wall s) while commanding is logged: no setpoint went out in it,
#: and PX4 leaves offboard after COM_OF_LOSS_T (1 s by default) without one.
LOOP_PAUSE_WARN_S = 0.5


class FlightController:
    """The controller of one vehicle.

    Args:
        cfg: configuration.
        policy: the loaded, checked policy.
        link: the autopilot link (not yet connected).
        ranging_link: a separate link for the ranging sensor, or None (use ``link``).
        signing_key: MAVLink 2 key for the swarm link.
        recorder: a ``mav_sat.viz.Recorder``, or None (no recording: every hook skipped).
    """

    def __init__(self, cfg: ControllerConfig, policy: Policy, link: VehicleLink,
                 ranging_link: VehicleLink | None = None, signing_key: bytes | None = None,
                 recorder: Any = None) -> None:
        self.cfg = cfg
        self.recorder = recorder
        if recorder is not None:
            recorder.warm_up()  # the first use of each archetype is slow: before the flight, not in it
        self.policy = policy
        self.sc = policy.scenario
        self.link = link
        self.ranging_link = ranging_link
        self.signing_key = signing_key
        self.use_ranging = cfg.ranging_url is not None
        if cfg.swarm_url is not None and not cfg.area_origin and self.sc.n_agents > 1:
            raise ValueError("a team of more than one vehicle needs area_origin (--area-origin LAT,LON,ALT of "
                             "the area's corner): real homes are metres apart, and without it each vehicle "
                             "would centre the area on its own home; a lone vehicle flies with --swarm none")
        self.fence = Geofence.from_scenario(self.sc, cfg.alt_min_m, cfg.alt_max_m, cfg.fence_margin_m)
        self.decider = DecisionMaker(policy, cfg.agent, self.fence, cfg.flight_altitude_m, cfg.merge_radius_m)
        self.start = (float(self.sc.agent_start_m[0]), float(self.sc.agent_start_m[1]))
        self.lattice = LatticeCell(self.start, 1.0, cfg.arrival_tol_m, cfg.resnap_dist_m)
        self.tracker = Tracker(TrackerConfig.from_scenario(self.sc))
        self.peers = PeerTable(cfg.sysid, self.sc.n_agents, cfg.peer_stale_s)
        self.failsafe = Failsafe(cfg.heartbeat_timeout_s, cfg.heartbeat_timeout_wall_s, cfg.failsafe_delay_s,
                                 cfg.failsafe, cfg.on_recovery)
        self.stats: Counter[str] = Counter()
        self.io = IoPump(link, ranging_link, self.stats)
        self.setpoints = SetpointStream(link, self.fence, self.decider, self.stats, cfg.setpoint_period_s,
                                        cfg.setpoint_wall_period_s, cfg.setpoint_sender)
        self.clock = EpisodeClock(self.sc.dt_s, self.sc.horizon_steps)
        self.setpoints.where = self.io.where = lambda: f"{self.phase.value} k={self.clock.k_next}"
        self.phase = Phase.TO_START
        self.phase_before_hold = Phase.TO_START
        #: who gave the go to arm: "fly --arm", "team command", or "" (none yet: never armed)
        self.go_by = "fly --arm" if cfg.arm else ""
        self.armed_by = ""  # the go under which this controller armed the vehicle, or ""
        self.pending_start: TeamCommand | None = None  # a START heard while waiting, acted on once up
        self.wait_since_wall_s = math.inf  # entry into WAIT_GO / WAIT_HANDOVER (time.monotonic())
        #: wall time spent waiting (s): for the go, and for the operator's hand-over
        self.waited_s: dict[str, float] = {"waited_for_go_s": 0.0, "waited_for_operator_s": 0.0}
        self.stop_requested = ""
        self.ended = ""  # why the controller stopped commanding before the end, or ""
        self.all_done = False
        self.modes = ModeWatch()
        self.shared_at_s = -math.inf  # autopilot time of the position last shared with the peers (s)
        self.failsafe_cmd_wall_s = -math.inf
        self.failsafe_sent_wall_s = -math.inf  # the first failsafe command (wall s)
        link.should_stop = lambda: bool(self.stop_requested)
        self.last_scan_s = -math.inf  # autopilot time of the last scan taken into the tracker (s)
        self.own_detected: list[Detection] = []  # own detections of the current decision
        # results
        self.latencies_s: list[float] = []
        #: per decision (from the second of an episode): distance from the cell commanded at the
        #: previous decision to the autopilot's reported position (m, horizontal)
        self.arrival_errors_m: list[float] = []
        self.episodes_flown: list[int] = []
        self._step_wall_s: float | None = None  # time.monotonic() at the start of the last step

    # -- state kept by the parts ----------------------------------------------------------------
    @property
    def placement(self) -> AreaPlacement | None:
        return self.setpoints.placement

    @placement.setter
    def placement(self, value: AreaPlacement | None) -> None:
        self.setpoints.placement = value

    @property
    def swarm(self) -> SwarmLink | None:
        return self.io.swarm

    @swarm.setter
    def swarm(self, value: SwarmLink | None) -> None:
        self.io.swarm = value

    @property
    def setpoint(self) -> tuple[float, float, float] | None:
        """The current setpoint ``(x_m, y_m, altitude_m)``, area frame."""
        return self.setpoints.setpoint

    @property
    def episode(self) -> int | None:
        return self.clock.episode

    @property
    def finished(self) -> set[int]:
        return self.clock.finished

    @property
    def k_next(self) -> int:
        return self.clock.k_next

    @k_next.setter
    def k_next(self, k: int) -> None:
        self.clock.k_next = k

    # -- the parts, as methods ------------------------------------------------------------------
    def setup(self) -> None:
        connect.connect_and_take_control(self)

    def take_control(self, rearm: bool = True) -> None:
        connect.take_control(self, rearm)

    def return_and_land(self, timeout_s: float = 60.0, go_home: bool = True) -> None:
        landing.return_and_land(self, timeout_s, go_home)

    def own_area(self) -> tuple[float, float, float] | None:
        """Own position ``(x_m, y_m, altitude_m)``, area frame, or None."""
        return self.setpoints.own_area()

    def set_setpoint(self, x: float, y: float) -> None:
        self.setpoints.set(x, y)

    def pump(self, timeout_s: float) -> None:
        """Wait (bounded, wall s) for traffic, then act on everything that came."""
        self.io.pump(timeout_s, self._on_scan, self._ignore_announcement)
        if self.swarm is not None:
            for cmd in self.swarm.take_commands():
                protocol.on_team_command(self, cmd)

    def check_mode(self) -> bool:
        """An uncommanded flight mode: stop commanding for good, say so. Returns whether."""
        s = self.link.state
        why = self.modes.check(self.link.flavour, s.armed, s.custom_mode, s.heartbeat_wall_s)
        if not why:
            return False
        log.error("vehicle %d: %s; this controller sends nothing more", self.cfg.sysid, why)
        if self.recorder is not None:
            self.recorder.log_event("failsafe", why, t_s=None, agent_id=self.cfg.agent)
        self.end_with(f"mode change to {self.modes.changed_to}")
        return True

    def end_with(self, reason: str) -> None:
        """Stop commanding for good (the vehicle belongs to a pilot or its failsafe): phase DONE."""
        self.setpoints.enabled = False
        self.modes.stop()
        self.ended = reason
        self.phase = Phase.DONE

    def _on_scan(self, scan: Scan) -> None:
        protocol.on_scan(self, scan)

    def _on_announcement(self, name: str, value: int, time_s: float) -> None:
        protocol.on_announcement(self, name, value, time_s)

    def _ignore_announcement(self, name: str, value: int, time_s: float) -> None:
        """The sitl world's older NAMED_VALUE_INT EP_START / EP_END: not acted on (no real
        autopilot sends them; episodes start on the team command only), counted."""
        self.stats["named_announcements_ignored"] += 1

    # -- the loop -------------------------------------------------------------------------------
    def run(self) -> dict[str, Any]:
        """Fly until done; returns the summary. Never leaves a flying vehicle without a
        command: an exception ends with RTL or LAND before it propagates."""
        try:
            try:
                self.setup()
            except LinkStopped:
                log.warning("vehicle %d: %s while connecting", self.cfg.sysid, self.stop_requested)
                s = self.link.state
                # landed only if this controller armed it: an airborne vehicle found while
                # connecting is someone else's (a pilot's, or left from before a restart)
                if self.armed_by and s.armed and s.in_air() and self.placement is not None:
                    self.return_and_land()
                self.phase = Phase.DONE
            while self.phase != Phase.DONE:
                self.step()
        except BaseException as exc:
            self._emergency(exc)
            raise
        finally:
            self.close()
        return self.summary()

    def _emergency(self, exc: BaseException) -> None:
        """On an exception: command RTL or LAND (``failsafe``) if the vehicle is armed and we
        still command it, again every ``EMERGENCY_REPEAT_S`` until it is acknowledged (COMMAND_ACK
        ACCEPTED) or a HEARTBEAT since shows the mode (or disarmed), for at most
        ``EMERGENCY_CONFIRM_S`` (wall s); never raises (the original error goes on)."""
        s = self.link.state
        if not (s.armed and self.setpoints.enabled and self.phase not in (Phase.DONE, Phase.WAIT_GO,
                                                                         Phase.WAIT_HANDOVER)):
            return  # not ours to command (waiting for the go or for the operator's hand-over)
        rtl = self.cfg.failsafe == "rtl"
        log.error("vehicle %d: %s: %r; commanding %s", self.cfg.sysid, type(exc).__name__, exc,
                  self.cfg.failsafe.upper())
        self.setpoints.enabled = False
        cmd_id = MAV_CMD_NAV_RETURN_TO_LAUNCH if rtl else MAV_CMD_NAV_LAND
        modes = expected_modes(self.link.flavour, RTL if rtl else LAND)
        s.ack.pop(cmd_id, None)
        first = time.monotonic()
        next_send = first
        try:
            while True:
                now = time.monotonic()
                seen = s.heartbeat_wall_s is not None and s.heartbeat_wall_s > first
                if s.ack.get(cmd_id) == MAV_RESULT_ACCEPTED or (seen and (s.custom_mode in modes or not s.armed)):
                    log.info("vehicle %d: %s confirmed by the autopilot", self.cfg.sysid, self.cfg.failsafe.upper())
                    return
                if now - first >= EMERGENCY_CONFIRM_S:
                    log.error("vehicle %d: %s not confirmed within %.0f s (%d sent); the autopilot's own failsafe "
                              "must take over", self.cfg.sysid, self.cfg.failsafe.upper(), EMERGENCY_CONFIRM_S,
                              self.stats["emergency_commands"])
                    return
                if now >= next_send:
                    if rtl:
                        self.link.return_to_launch()
                    else:
                        self.link.land()
                    self.stats["emergency_commands"] += 1
                    next_send = now + EMERGENCY_REPEAT_S
                self.link.poll(0.05)
        except Exception as exc2:  # noqa: BLE001 - the original error must propagate
            log.error("vehicle %d: could not command %s: %r", self.cfg.sysid, self.cfg.failsafe.upper(), exc2)

    def step(self) -> None:
        """One loop iteration (public for tests)."""
        cfg = self.cfg
        self._note_loop_pause()
        self.pump(0.01)
        if self.phase in (Phase.WAIT_GO, Phase.WAIT_HANDOVER):
            # not our vehicle (yet): no failsafe, no mode watch, nothing commanded
            self.io.check_telemetry(cfg.sysid)
            protocol.share_position(self)
            try:
                connect.wait_tick(self)
            except LinkStopped:
                log.warning("vehicle %d: %s before arming", cfg.sysid, self.stop_requested)
                self.phase = Phase.DONE
            return
        reactions.check_failsafe(self)
        if self.phase == Phase.DONE or self.check_mode():
            return
        self.io.check_telemetry(cfg.sysid)
        protocol.share_position(self)
        if self.phase == Phase.FAILSAFE and self.stop_requested:
            self.phase = Phase.DONE  # the autopilot flies its failsafe; nothing more to command
            return
        if self.phase in (Phase.HOLD, Phase.FAILSAFE):
            if self.phase == Phase.HOLD:
                self.setpoints.stream(self.io.ap_now())
            elif self.failsafe.state == FAILSAFE:
                reactions.repeat_failsafe_command(self)
            return
        if self.stop_requested or (cfg.steps and self.stats["steps_flown"] >= cfg.steps) or (
                self.all_done and self.phase != Phase.EPISODE):
            self.return_and_land()
            return
        here = self.own_area()
        if self.phase == Phase.TO_START and here is not None and self.at_start(here):
            self.phase = Phase.READY
        if self.phase == Phase.READY and cfg.start == "now":
            protocol.start_now(self)
        if self.phase == Phase.EPISODE:
            protocol.episode_step(self)
        self.setpoints.stream(self.io.ap_now())

    def _note_loop_pause(self) -> None:
        """The longest wall time between two steps (``max_loop_pause_ms``): no setpoint goes out
        in it; one of ``LOOP_PAUSE_WARN_S`` or more while commanding is logged."""
        now = time.monotonic()
        last, self._step_wall_s = self._step_wall_s, now
        if last is None:
            return
        pause_ms = int(round((now - last) * 1000.0))
        self.stats["max_loop_pause_ms"] = max(self.stats["max_loop_pause_ms"], pause_ms)
        if pause_ms >= LOOP_PAUSE_WARN_S * 1000.0 and self.setpoints.enabled:
            self.stats["loop_pauses"] += 1
            log.warning("vehicle %d: the loop paused %.2f s (phase %s, decision k=%d): no setpoint went out "
                        "in it (a starved host?)", self.cfg.sysid, pause_ms / 1000.0, self.phase.value,
                        self.clock.k_next)

    def at_start(self, here: tuple[float, float, float]) -> bool:
        """At the start cell and the flight altitude (``here``: area frame, m)."""
        return (math.hypot(here[0] - self.start[0], here[1] - self.start[1]) <= AT_START_TOL_M
                and abs(here[2] - self.cfg.flight_altitude_m) <= AT_START_TOL_M)

    # -- the end --------------------------------------------------------------------------------
    def close(self) -> None:
        self.setpoints.close()  # the setpoint sender thread first: it sends on the link
        for obj in (self.swarm, self.ranging_link, self.link):
            if obj is not None:
                try:
                    obj.close()
                except Exception:  # noqa: BLE001 - closing must not mask the real error
                    pass

    def summary(self) -> dict[str, Any]:
        lat = np.array(self.latencies_s) * 1000.0
        arr = np.array(self.arrival_errors_m)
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
            "arrival_error_m": {"p50": float(np.percentile(arr, 50)) if arr.size else None,
                                "p99": float(np.percentile(arr, 99)) if arr.size else None,
                                "max": float(arr.max()) if arr.size else None, "n": int(arr.size)},
            "dropped_messages": dropped, "tracker_births": self.tracker.n_births,
            "stopped_by": self.ended or self.stop_requested or ("done" if self.all_done else ""),
            "exit_code": self.exit_code,
            "autopilot_sysid": self.link.state.sysid, "flight_altitude_m": self.cfg.flight_altitude_m,
            "peer_distance_holds": st["peer_distance_holds"], "land_commands": st["land_commands"],
            "failsafe_commands": st["failsafe_commands"], "arm_refusals": st["arm_refusals"],
            "emergency_commands": st["emergency_commands"],
            "max_loop_pause_ms": st["max_loop_pause_ms"], "loop_pauses": st["loop_pauses"],
            "setpoints_by_sender": st["setpoints_by_sender"],
            "armed_by": self.armed_by, "waited_for_go_s": round(self._waited("waited_for_go_s", Phase.WAIT_GO), 1),
            "waited_for_operator_s": round(self._waited("waited_for_operator_s", Phase.WAIT_HANDOVER), 1),
            "handovers": st["handovers"],
            "timing": {"decision": self.clock.times.summary(), **self.setpoints.gaps.summary(),
                       **self.io.pauses.summary()},
        }

    def _waited(self, key: str, phase: Phase) -> float:
        """Wall time spent in ``phase`` so far (s), the current stay included."""
        now = time.monotonic() - self.wait_since_wall_s if self.phase == phase else 0.0
        return self.waited_s[key] + now

    @property
    def exit_code(self) -> int:
        """The flight's exit code (mav_sat.errors.ExitCode): 0 when it ended as asked (done,
        steps, a signal); 4 when the link to the autopilot was lost and the vehicle left to the
        failsafe (lost at the end, or back but not resumed: on_recovery stay); 3 when someone
        else took the vehicle (a flight mode the controller did not command)."""
        if self.failsafe.state != OK or self.ended.startswith("failsafe"):
            return int(ExitCode.NO_VEHICLE)
        return int(ExitCode.TAKEN_OVER) if self.ended else int(ExitCode.OK)
