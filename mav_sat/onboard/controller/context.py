"""What the phase handlers work on: the links, the setpoint stream, the clocks, the peers, the
tracker and the counters of one flight, and the one way the phase changes (:meth:`FlightContext.transition`).

The handlers (``controller.machine`` and the modules it names) take a :class:`FlightContext`,
never the :class:`~mav_sat.onboard.controller.loop.FlightController`; a test drives them with a
plain double of it. The context holds no loop: it is ticked from outside.

Every transition is checked against :data:`~mav_sat.onboard.controller.phase.TRANSITIONS`,
logged with its reason, counted (``transitions``, by ``"OLD->NEW"``) and recorded (a
``[phase]`` text-log line, when recording).
"""

from __future__ import annotations

import logging
import math
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from mav_sat.onboard.controller.config import ControllerConfig
from mav_sat.onboard.controller.decision import DecisionMaker
from mav_sat.onboard.controller.episode import EpisodeClock
from mav_sat.onboard.controller.failsafe import Failsafe
from mav_sat.onboard.controller.lattice import LatticeCell
from mav_sat.onboard.controller.modewatch import ModeWatch
from mav_sat.onboard.controller.phase import Phase, check_transition
from mav_sat.onboard.controller.pump import IoPump
from mav_sat.onboard.controller.setpoints import SetpointStream
from mav_sat.onboard.frames import AreaPlacement
from mav_sat.onboard.link.base import VehicleLink
from mav_sat.onboard.start import TeamCommand
from mav_sat.onboard.swarm import PeerTable, SwarmLink
from mav_sat.onboard.tracker import Tracker
from mav_sat.policy import Policy

if TYPE_CHECKING:
    from mav_sat.learning.scenario import Scenario

log = logging.getLogger(__name__)

__all__ = ["FlightContext", "PhaseData"]

#: At the start cell when within this horizontally and in altitude (m).
AT_START_TOL_M = 0.3

Detection = tuple[int, float, float, float, float]  # (track_id, x_m, y_m, vx_m_s, vy_m_s), area frame


@dataclass
class PhaseData:
    """What one stay in a phase keeps between its ticks (reset by every transition).

    Attributes:
        deadline_wall_s: the phase's bound (``time.monotonic()``): take-off, arming, return, landing.
        bound_s: RETURNING: the return's bound (wall s).
        tries: arming attempts so far.
        next_wall_s: the next arming attempt (wall s).
        stop_at_entry: ``stop_requested`` when the return began (a new signal lands where it is).
        land_what: RTL or LAND (``controller.modewatch``): what LANDING commands.
        last_cmd_wall_s: the last LAND / RTL sent (wall s).
        touchdown_wall_s: when the landed state first said on the ground (wall s), or None.
        landing_sent: LAND / RTL went out at least once.
        since_ap_s, since_wall_s: entry into HOLD (autopilot s, wall s).
        healthy: CONNECTING: the link is open (the pump reads it from then on).
        connected: CONNECTING: the first HEARTBEAT came.
        next_request_wall_s: CONNECTING: the next telemetry request (wall s).
        request: the request to the autopilot under way (``link.requests.Pending``), or None;
            cancelled by the transition out of the phase.
        checks: the pre-flight checks under way (``preflight.Checks``), or None.
        stage: what the phase is at (ARMING: "checks", "arm", "disarm", "takeoff"; WAIT_GO:
            "checks", "waiting"; EMERGENCY: "" before its first tick).
        sent_before: EMERGENCY: copies sent by its earlier requests.
    """

    deadline_wall_s: float = math.inf
    bound_s: float = 0.0
    tries: int = 0
    next_wall_s: float = -math.inf
    stop_at_entry: str = ""
    land_what: str = ""
    last_cmd_wall_s: float = -math.inf
    touchdown_wall_s: float | None = None
    landing_sent: bool = False
    since_ap_s: float = -math.inf
    since_wall_s: float = -math.inf
    healthy: bool = False
    connected: bool = False
    next_request_wall_s: float = -math.inf
    request: Any = None
    checks: Any = None
    stage: str = ""
    sent_before: int = 0


@dataclass
class FlightContext:
    """One flight's parts and state (see the module docstring)."""

    cfg: ControllerConfig
    policy: Policy
    link: VehicleLink
    ranging_link: VehicleLink | None
    recorder: Any
    signing_key: bytes | None
    decider: DecisionMaker
    lattice: LatticeCell
    tracker: Tracker
    peers: PeerTable
    failsafe: Failsafe
    stats: Counter[str]
    io: IoPump
    setpoints: SetpointStream
    clock: EpisodeClock
    start: tuple[float, float]
    #: scans are taken into the tracker (a ranging link is configured)
    use_ranging: bool = False
    modes: ModeWatch = field(default_factory=ModeWatch)
    phase: Phase = Phase.CONNECTING
    #: the phase's own data, fresh at every transition
    data: PhaseData = field(default_factory=PhaseData)
    #: the phase a HOLD interrupted (the link back returns to it)
    resume_phase: Phase = Phase.TO_START
    #: the link to the autopilot was lost and not (yet) back under our command: exit 4
    link_lost: bool = False
    transitions: Counter[str] = field(default_factory=Counter)
    #: who gave the go to arm: "fly --arm", "team command", or "" (none yet: never armed)
    go_by: str = ""
    armed_by: str = ""  # the go under which this controller armed the vehicle, or ""
    pending_start: TeamCommand | None = None  # a START heard while waiting, acted on once up
    wait_since_wall_s: float = math.inf  # entry into WAIT_GO / WAIT_HANDOVER (time.monotonic())
    #: wall time spent waiting (s): for the go, and for the operator's hand-over
    waited_s: dict[str, float] = field(default_factory=lambda: {"waited_for_go_s": 0.0,
                                                                "waited_for_operator_s": 0.0})
    stop_requested: str = ""
    land_timeout_s: float = 60.0  # LANDING's bound (wall s)
    ended: str = ""  # why the controller stopped commanding before the end, or ""
    all_done: bool = False
    shared_at_s: float = -math.inf  # autopilot time of the position last shared with the peers (s)
    failsafe_cmd_wall_s: float = -math.inf
    failsafe_sent_wall_s: float = -math.inf  # the first failsafe command (wall s)
    last_scan_s: float = -math.inf  # autopilot time of the last scan taken into the tracker (s)
    own_detected: list[Detection] = field(default_factory=list)  # own detections of the current decision
    latencies_s: list[float] = field(default_factory=list)
    #: per decision (from the second of an episode): distance from the cell commanded at the
    #: previous decision to the autopilot's reported position (m, horizontal)
    arrival_errors_m: list[float] = field(default_factory=list)
    episodes_flown: list[int] = field(default_factory=list)
    #: this agent's slot of the start cell (horizontal separation; None: the start cell itself)
    start_slot: tuple[float, float] | None = None
    #: the separation guard on every setpoint (``controller.deconflict``), or None
    deconflict: Any = None
    #: the exception that sent the machine to EMERGENCY (raised again once it is DONE), or None
    error: BaseException | None = None

    # -- the parts ---------------------------------------------------------------------------
    @property
    def sc(self) -> Scenario:
        return self.policy.scenario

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

    def own_area(self) -> tuple[float, float, float] | None:
        """Own position ``(x_m, y_m, altitude_m)``, area frame, or None."""
        return self.setpoints.own_area()

    @property
    def slot(self) -> tuple[float, float]:
        """Where this agent waits at the start cell: its slot (horizontal separation), or the cell."""
        return self.start_slot if self.start_slot is not None else self.start

    def at_start(self, here: tuple[float, float, float]) -> bool:
        """At this agent's slot of the start cell and the flight altitude (``here``: area frame, m)."""
        slot = self.slot
        return (math.hypot(here[0] - slot[0], here[1] - slot[1]) <= AT_START_TOL_M
                and abs(here[2] - self.cfg.flight_altitude_m) <= AT_START_TOL_M)

    def ap_time_or_none(self) -> float | None:
        t = self.io.ap_now()
        return t if math.isfinite(t) else None

    # -- the phase ---------------------------------------------------------------------------
    def transition(self, new: Phase, reason: str) -> None:
        """Change the phase to ``new`` because of ``reason``: checked against the table (raises
        IllegalTransition), logged, counted and recorded; the phase's own data starts afresh.
        A change to the phase already in is none (nothing logged)."""
        old = self.phase
        if new == old:
            return
        check_transition(old, new)
        for pending in (self.data.request, self.data.checks):
            if pending is not None and not getattr(pending, "done", False):
                pending.cancel()  # the phase moved on: nothing more is sent for it
        self.phase = new
        self.data = PhaseData()
        self.transitions[f"{old.name}->{new.name}"] += 1
        self.stats["phase_transitions"] += 1
        log.info("vehicle %d: phase %s -> %s: %s", self.cfg.sysid, old.value, new.value, reason)
        if self.recorder is not None:
            self.recorder.log_event("phase", f"{old.value} -> {new.value}: {reason}", t_s=self.ap_time_or_none(),
                                    agent_id=self.cfg.agent, level="INFO")

    def end_with(self, reason: str) -> None:
        """Stop commanding for good (the vehicle belongs to a pilot or its failsafe): phase DONE."""
        self.setpoints.enabled = False
        self.modes.stop()
        self.ended = reason
        self.transition(Phase.DONE, reason)

    def finish(self, reason: str) -> None:
        """The flight is over (nothing more to command): phase DONE."""
        self.modes.stop()
        self.transition(Phase.DONE, reason)

    def start_waiting(self) -> None:
        self.wait_since_wall_s = time.monotonic()

    def stop_waiting(self) -> float:
        """Add the wait that ends now to ``waited_s``; returns it (wall s)."""
        key = "waited_for_go_s" if self.phase == Phase.WAIT_GO else "waited_for_operator_s"
        waited_wall_s = time.monotonic() - self.wait_since_wall_s
        self.waited_s[key] += waited_wall_s
        self.wait_since_wall_s = math.inf
        return waited_wall_s

    def waited(self, key: str, phase: Phase) -> float:
        """Wall time spent in ``phase`` so far (s), the current stay included."""
        current_wall_s = 0.0
        if self.phase == phase and math.isfinite(self.wait_since_wall_s):
            current_wall_s = time.monotonic() - self.wait_since_wall_s
        return self.waited_s[key] + current_wall_s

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
