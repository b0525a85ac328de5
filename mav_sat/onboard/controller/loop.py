"""The onboard decision loop: one :class:`FlightController` per companion computer.

Sequence: connect, wait for a healthy vehicle (asking for the telemetry it needs), place the
area, then what the controller may do (``controller.connect``, "Authority"): without the
operator's go it waits on the ground and never arms; with it, arm, take off to the flight
altitude, offboard, fly to the start cell; an airborne vehicle is taken only in OFFBOARD /
GUIDED, selected by the operator. Then for
every episode the sitl (or a mission) announces, decide at each step on the autopilot's clock
(``controller.protocol``, times from ``controller.episode``); at the end (all done, ``steps``
reached, or a signal) return home and land (``controller.landing``).

The flight is one explicit state machine, ticked by :meth:`FlightController.step`; its parts,
each its own module:

* ``phase``: :class:`~mav_sat.onboard.controller.phase.Phase` and the table of allowed transitions;
* ``context``: :class:`~mav_sat.onboard.controller.context.FlightContext`, what the handlers work
  on (links, setpoint stream, clocks, peers, tracker, counters) and the one ``transition()``;
* ``machine``: the tick (pump once, the same checks in every airborne phase, the phase's handler);
* ``connect``: CONNECTING, WAIT_GO, ARMING, TAKING_OFF, WAIT_HANDOVER (who may take control);
* ``pump``: the I/O pump (wait for traffic on every link, read it all) and telemetry re-requests;
* ``setpoints``: fence, frame conversion and the streamed setpoint (the only way one goes out);
* ``episode``: the episode clock, ``t_k = t0 + (k - 1) dt_s``;
* ``protocol``: announcements, scans, and when and with what each decision is taken;
* ``reactions``: the link check, HOLD and FAILSAFE (``controller.failsafe`` has the rules);
* ``landing``: RETURNING and LANDING;
* ``modewatch``: a flight mode the controller did not command ends its commanding.

Safety: the controller stops commanding (and exits non-zero) when the mode changes without
its command or when it leaves the vehicle to a failsafe; any exception in the loop ends with
RTL or LAND (``failsafe``, phase EMERGENCY, ticked like every other) before it propagates;
a signal ends every wait (connect, take-off, return) and the vehicle is landed if it flies.

This module builds the parts and the context, runs the machine (:meth:`FlightController.run`),
enters EMERGENCY on an exception, and writes the summary.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections import Counter
from typing import TYPE_CHECKING, Any

import numpy as np

from mav_sat.errors import ExitCode
from mav_sat.onboard.controller import connect, landing, machine, protocol
from mav_sat.onboard.controller.config import ControllerConfig
from mav_sat.onboard.controller.connect import parse_origin, placement_for_home
from mav_sat.onboard.controller.context import AT_START_TOL_M, FlightContext
from mav_sat.onboard.controller.decision import DecisionMaker
from mav_sat.onboard.controller.deconflict import Deconflict
from mav_sat.onboard.controller.episode import EpisodeClock
from mav_sat.onboard.controller.failsafe import Failsafe
from mav_sat.onboard.controller.lattice import LatticeCell
from mav_sat.onboard.controller.phase import COMMANDING, Phase
from mav_sat.onboard.controller.protocol import PEER_POINT_COV
from mav_sat.onboard.controller.pump import IoPump
from mav_sat.onboard.controller.separation import Separation, slot_offset_m
from mav_sat.onboard.controller.setpoints import SetpointStream
from mav_sat.onboard.geofence import Geofence
from mav_sat.onboard.link.base import Scan, VehicleLink
from mav_sat.onboard.swarm import PeerTable
from mav_sat.onboard.tracker import Tracker, TrackerConfig
from mav_sat.policy import Policy

if TYPE_CHECKING:  # the recorder is optional (rerun): imported by whoever makes one
    from mav_sat.viz.recorder import Recorder

log = logging.getLogger(__name__)

# PEER_POINT_COV, parse_origin and placement_for_home live in their parts; named here for
# the callers that import them from the loop (tests).
__all__ = ["AT_START_TOL_M", "FlightController", "PEER_POINT_COV", "Phase", "parse_origin", "placement_for_home"]

#: A pause of the loop this long (wall s) while commanding is logged: no setpoint went out in it,
#: and PX4 leaves offboard after COM_OF_LOSS_T (1 s by default) without one.
LOOP_PAUSE_WARN_S = 0.5
#: The phases :meth:`FlightController.take_control` and ``return_and_land`` tick through.
_PASSING = (Phase.ARMING, Phase.TAKING_OFF, Phase.RETURNING, Phase.LANDING)
#: The context's attributes, read and written through the controller (its callers' names).
_CTX_NAMES = frozenset(f.name for f in dataclasses.fields(FlightContext)) | {"placement", "swarm"}


class FlightController:
    """The controller of one vehicle: builds the parts and their
    :class:`~mav_sat.onboard.controller.context.FlightContext` (``ctx``) and ticks the flight
    state machine (``controller.machine``) until DONE. The context's attributes read as the
    controller's (``ctl.phase``, ``ctl.stats``, ``ctl.tracker``, ...).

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
                 recorder: Recorder | None = None) -> None:
        if recorder is not None:
            recorder.warm_up()  # the first use of each archetype is slow: before the flight, not in it
        sc = policy.scenario
        if cfg.swarm_url is not None and not cfg.area_origin and sc.n_agents > 1:
            raise ValueError("a team of more than one vehicle needs area_origin (--area-origin LAT,LON,ALT of "
                             "the area's corner): real homes are metres apart, and without it each vehicle "
                             "would centre the area on its own home; a lone vehicle flies with --swarm none")
        fence = Geofence.from_scenario(sc, cfg.alt_min_m, cfg.alt_max_m, cfg.fence_margin_m)
        decider = DecisionMaker(policy, cfg.agent, fence, cfg.flight_altitude_m, cfg.merge_radius_m)
        start = (float(sc.agent_start_m[0]), float(sc.agent_start_m[1]))
        stats: Counter[str] = Counter()
        ctx = FlightContext(
            cfg=cfg, policy=policy, link=link, ranging_link=ranging_link, recorder=recorder,
            signing_key=signing_key, decider=decider,
            lattice=LatticeCell(start, 1.0, cfg.arrival_tol_m, cfg.resnap_dist_m),
            tracker=Tracker(TrackerConfig.from_scenario(sc)),
            peers=PeerTable(cfg.sysid, sc.n_agents, cfg.peer_stale_s),
            failsafe=Failsafe(cfg.heartbeat_timeout_s, cfg.heartbeat_timeout_wall_s, cfg.failsafe_delay_s,
                              cfg.failsafe, cfg.on_recovery),
            stats=stats, io=IoPump(link, ranging_link, stats),
            setpoints=SetpointStream(link, fence, decider, stats, cfg.setpoint_period_s, cfg.setpoint_wall_period_s,
                                     cfg.setpoint_sender),
            clock=EpisodeClock(sc.dt_s, sc.horizon_steps), start=start,
            use_ranging=cfg.ranging_url is not None, go_by="fly --arm" if cfg.arm else "")
        if ranging_link is not None:  # the sensor's own link: the autopilot's clock, pose and yaw for its scans
            ranging_link.map_scans_with(link.state, cfg.ranging_clock)
        elif cfg.ranging_clock != "autopilot":  # the autopilot link's own mapping, with the sensor's clock
            link.map_scans_with(link.state, cfg.ranging_clock)
        # horizontal separation: this agent's slot at the start cell, and the guard on every setpoint
        dx, dy = slot_offset_m(cfg.agent, sc.n_agents, cfg.horizontal_separation_m)
        ctx.start_slot = (start[0] + dx, start[1] + dy)
        if not fence.contains(*ctx.start_slot, cfg.flight_altitude_m):
            raise ValueError(f"agent {cfg.agent}'s start slot {ctx.start_slot} (horizontal_separation_m "
                             f"{cfg.horizontal_separation_m}) is outside the geofence: lower the separation")
        ctx.deconflict = Deconflict(Separation(cfg.agent, cfg.horizontal_separation_m, fence, cfg.flight_altitude_m),
                                    ctx.peers, ctx.own_area, lambda: ctx.swarm, link, stats)
        ctx.setpoints.guard = ctx.deconflict
        object.__setattr__(self, "ctx", ctx)
        ctx.setpoints.where = ctx.io.where = lambda: f"{ctx.phase.value} k={ctx.clock.k_next}"
        self.fence = fence
        self.sc = sc
        link.should_stop = lambda: bool(ctx.stop_requested)
        self._step_wall_s: float | None = None  # time.monotonic() at the start of the last step

    # -- the context's state, under the controller's names -------------------------------------
    def __getattr__(self, name: str) -> Any:
        if name == "ctx":
            raise AttributeError(name)
        return getattr(self.ctx, name)

    def __setattr__(self, name: str, value: Any) -> None:
        if name in _CTX_NAMES:
            setattr(self.ctx, name, value)
        else:
            object.__setattr__(self, name, value)

    @property
    def setpoint(self) -> tuple[float, float, float] | None:
        """The current setpoint ``(x_m, y_m, altitude_m)``, area frame."""
        return self.ctx.setpoints.setpoint

    @property
    def episode(self) -> int | None:
        return self.ctx.clock.episode

    @property
    def finished(self) -> set[int]:
        return self.ctx.clock.finished

    @property
    def k_next(self) -> int:
        return self.ctx.clock.k_next

    @k_next.setter
    def k_next(self, k: int) -> None:
        self.ctx.clock.k_next = k

    # -- driving the machine ---------------------------------------------------------------------
    def setup(self) -> None:
        """Before the first tick (nothing: connecting is the machine's first phase; tests replace it)."""

    def take_control(self, rearm: bool = True) -> None:
        """For tests and tools with a connected vehicle: decide (``connect.take_control``), then tick
        through ARMING and TAKING_OFF (each bounded by its own deadline)."""
        connect.take_control(self.ctx, rearm)
        self._tick_while(_PASSING)

    def return_and_land(self, timeout_s: float = 60.0, go_home: bool = True) -> None:
        """For tests and tools: begin the return (``landing.begin_return``), tick until DONE."""
        landing.begin_return(self.ctx, go_home, timeout_s)
        self._tick_while(_PASSING)

    def _tick_while(self, phases: tuple[Phase, ...]) -> None:
        while self.ctx.phase in phases:
            self.step()

    def set_setpoint(self, x: float, y: float) -> None:
        self.ctx.setpoints.set(x, y)

    def pump(self, timeout_s: float) -> None:
        """Wait (bounded, wall s) for traffic, then act on everything that came."""
        ctx = self.ctx
        ctx.io.pump(timeout_s, self._on_scan, self._ignore_announcement)
        if ctx.swarm is not None:
            for cmd in ctx.swarm.take_commands():
                protocol.on_team_command(ctx, cmd)

    def _on_scan(self, scan: Scan) -> None:
        protocol.on_scan(self.ctx, scan)

    def _on_announcement(self, name: str, value: int, time_s: float) -> None:
        protocol.on_announcement(self.ctx, name, value, time_s)

    def _ignore_announcement(self, name: str, value: int, time_s: float) -> None:
        """The sitl world's older NAMED_VALUE_INT EP_START / EP_END: not acted on (no real
        autopilot sends them; episodes start on the team command only), counted."""
        self.ctx.stats["named_announcements_ignored"] += 1

    # -- the loop -------------------------------------------------------------------------------
    def run(self) -> dict[str, Any]:
        """Fly until done; returns the summary. Never leaves a flying vehicle without a
        command: an exception ends with RTL or LAND before it propagates."""
        try:
            self.setup()
            while self.ctx.phase != Phase.DONE:
                self.step()
        except BaseException as exc:
            self._emergency(exc)
            raise
        finally:
            self.close()
        return self.summary()

    def step(self) -> None:
        """One tick of the flight state machine (``controller.machine``; public for tests)."""
        before = self.ctx.phase
        self._note_loop_pause()
        machine.tick(self.ctx, self.pump)
        if before in (Phase.CONNECTING, Phase.ARMING) or (before == Phase.WAIT_GO and self.ctx.phase != before):
            # the link's own exchanges (connect, parameters, arm) before anything streams: not a pause
            self._step_wall_s = None

    def _emergency(self, exc: BaseException) -> None:
        """On an exception: if the vehicle is armed and we still command it, phase EMERGENCY
        (``reactions.emergency``: RTL or LAND requested until acknowledged or seen, bounded),
        ticked until DONE; never raises (the original error goes on)."""
        ctx = self.ctx
        s = ctx.link.state
        commanding = ctx.setpoints.enabled or ctx.phase in (Phase.ARMING, Phase.TAKING_OFF)
        if not (s.armed and commanding and ctx.phase in COMMANDING):
            return  # not ours to command (connecting, waiting for the go or for the operator's hand-over)
        log.error("vehicle %d: %s: %r; commanding %s", ctx.cfg.sysid, type(exc).__name__, exc,
                  ctx.cfg.failsafe.upper())
        ctx.error = exc
        broken: list[BaseException] = []

        def pump(timeout_s: float) -> None:  # a link that fails to read must not stop the request going out
            if broken:
                return
            try:
                self.pump(timeout_s)
            except Exception as exc3:  # noqa: BLE001 - logged; the requests were sent already
                broken.append(exc3)
                log.error("vehicle %d: reading the links failed in the emergency: %r", ctx.cfg.sysid, exc3)
        try:
            ctx.transition(Phase.EMERGENCY, f"{type(exc).__name__}: {ctx.cfg.failsafe.upper()}")
            while ctx.phase == Phase.EMERGENCY:
                machine.tick(ctx, pump)
        except Exception as exc2:  # noqa: BLE001 - the original error must propagate
            log.error("vehicle %d: could not command %s: %r", ctx.cfg.sysid, ctx.cfg.failsafe.upper(), exc2)

    def _note_loop_pause(self) -> None:
        """The longest wall time between two steps (``max_loop_pause_ms``): no setpoint goes out
        in it; one of ``LOOP_PAUSE_WARN_S`` or more while commanding is logged."""
        ctx = self.ctx
        now_wall_s = time.monotonic()
        last_wall_s, self._step_wall_s = self._step_wall_s, now_wall_s
        if last_wall_s is None:
            return
        pause_ms = int(round((now_wall_s - last_wall_s) * 1000.0))
        ctx.stats["max_loop_pause_ms"] = max(ctx.stats["max_loop_pause_ms"], pause_ms)
        if pause_ms >= LOOP_PAUSE_WARN_S * 1000.0 and ctx.setpoints.enabled:
            ctx.stats["loop_pauses"] += 1
            log.warning("vehicle %d: the loop paused %.2f s (phase %s, decision k=%d): no setpoint went out "
                        "in it (a starved host?)", ctx.cfg.sysid, pause_ms / 1000.0, ctx.phase.value,
                        ctx.clock.k_next)

    # -- the end --------------------------------------------------------------------------------
    def close(self) -> None:
        ctx = self.ctx
        ctx.setpoints.close()  # the setpoint sender thread first: it sends on the link
        for obj in (ctx.swarm, ctx.ranging_link, ctx.link):
            if obj is not None:
                try:
                    obj.close()
                except Exception:  # noqa: BLE001 - closing must not mask the real error
                    pass

    def summary(self) -> dict[str, Any]:
        ctx = self.ctx
        lat = np.array(ctx.latencies_s) * 1000.0
        arr = np.array(ctx.arrival_errors_m)
        st = ctx.stats
        dropped = dict(ctx.link.state.dropped)
        if ctx.swarm is not None:
            dropped.update({f"swarm_{k}": v for k, v in ctx.swarm.dropped.items()})
        return {
            "agent": ctx.cfg.agent, "sysid": ctx.cfg.sysid, "flavour": ctx.link.flavour,
            "backend": ctx.cfg.backend, "steps_flown": st["steps_flown"],
            "setpoints_sent": st["setpoints_sent"], "geofence_clamps": st["geofence_clamps"],
            "setpoints_outside_fence": st["setpoints_outside_fence"],
            "failsafe_events": dict(ctx.failsafe.events),
            "episodes_flown": ctx.episodes_flown, "late_arrivals": ctx.lattice.late,
            "resnaps": ctx.lattice.resnaps,
            "resnaps_kept_on_detour": ctx.lattice.kept_deflected, "rejoins": st["rejoins"],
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
            "dropped_messages": dropped, "tracker_births": ctx.tracker.n_births,
            "stopped_by": ctx.ended or ctx.stop_requested or ("done" if ctx.all_done else ""),
            "exit_code": self.exit_code,
            "autopilot_sysid": ctx.link.state.sysid, "flight_altitude_m": ctx.cfg.flight_altitude_m,
            "peer_distance_holds": st["peer_distance_holds"], "land_commands": st["land_commands"],
            "failsafe_commands": st["failsafe_commands"], "arm_refusals": st["arm_refusals"],
            "emergency_commands": st["emergency_commands"],
            "max_loop_pause_ms": st["max_loop_pause_ms"], "loop_pauses": st["loop_pauses"],
            "setpoints_by_sender": st["setpoints_by_sender"],
            "armed_by": ctx.armed_by,
            "waited_for_go_s": round(ctx.waited("waited_for_go_s", Phase.WAIT_GO), 1),
            "waited_for_operator_s": round(ctx.waited("waited_for_operator_s", Phase.WAIT_HANDOVER), 1),
            "handovers": st["handovers"],
            "phase_transitions": dict(ctx.transitions), **ctx.deconflict.summary(),
            "timing": {"decision": ctx.clock.times.summary(), **ctx.setpoints.gaps.summary(),
                       **ctx.io.pauses.summary()},
        }

    @property
    def exit_code(self) -> int:
        """The flight's exit code (mav_sat.errors.ExitCode): 0 when it ended as asked (done,
        steps, a signal); 4 when the link to the autopilot was lost and the vehicle left to the
        failsafe (lost at the end, or back but not resumed: on_recovery stay); 3 when someone
        else took the vehicle (a flight mode the controller did not command)."""
        ctx = self.ctx
        if ctx.link_lost or ctx.phase in (Phase.HOLD, Phase.FAILSAFE) or ctx.ended.startswith("failsafe"):
            return int(ExitCode.NO_VEHICLE)
        return int(ExitCode.TAKEN_OVER) if ctx.ended else int(ExitCode.OK)
