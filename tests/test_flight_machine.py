"""The flight state machine (issue 22), without sockets or processes: the transition table as
data, the one ``transition()``, and the handlers driven tick by tick over a
:class:`~mav_sat.onboard.controller.context.FlightContext` whose link is a plain double (a
state the test sets, a record of every command) and whose clock is the test's. The
heartbeat-loss failsafe is part of the machine: its scenarios are ticks here.
"""

from __future__ import annotations

import math
import time
from collections import deque
from pathlib import Path

import pytest
from link_doubles import ImmediateRequests

from mav_sat.onboard.controller import ControllerConfig, machine
from mav_sat.onboard.controller.loop import FlightController, placement_for_home
from mav_sat.onboard.controller.modewatch import OFFBOARD, TAKEOFF
from mav_sat.onboard.controller.phase import (
    AIRBORNE,
    TRANSITIONS,
    IllegalTransition,
    Phase,
    transition_table_markdown,
)
from mav_sat.onboard.link.modes import PX4_LAND, PX4_OFFBOARD, PX4_POSCTL, PX4_RTL, PX4_TAKEOFF
from mav_sat.onboard.link.state import VehicleState
from mav_sat.policy import load_policy

ROOT = Path(__file__).resolve().parent.parent
N4 = ROOT / "policies" / "n4_d.npz"
LANDED, IN_AIR = 1, 2  # MAV_LANDED_STATE


# -- the table -------------------------------------------------------------------------------
def test_the_table_names_every_phase_and_done_is_the_only_terminal():
    assert set(TRANSITIONS) == set(Phase)
    assert all(to <= set(Phase) for to in TRANSITIONS.values())
    assert [p for p, to in TRANSITIONS.items() if not to] == [Phase.DONE]
    assert all(p not in to for p, to in TRANSITIONS.items()), "a change to the same phase is no change"


def _reachable(start: Phase) -> set[Phase]:
    seen, todo = {start}, deque([start])
    while todo:
        for q in TRANSITIONS[todo.popleft()]:
            if q not in seen:
                seen.add(q)
                todo.append(q)
    return seen


def test_every_phase_is_reachable_from_connecting_and_every_phase_can_end():
    assert _reachable(Phase.CONNECTING) == set(Phase)
    assert all(Phase.DONE in _reachable(p) for p in Phase)


def test_the_vehicle_is_never_armed_from_a_phase_that_is_not_the_go():
    """Only CONNECTING (with ``fly --arm``) and WAIT_GO (the go) lead to ARMING; nothing airborne,
    waiting for the operator or after a failsafe arms."""
    assert {p for p, to in TRANSITIONS.items() if Phase.ARMING in to} == {Phase.CONNECTING, Phase.WAIT_GO}
    assert {p for p, to in TRANSITIONS.items() if Phase.HOLD in to} <= AIRBORNE


def test_the_table_in_docs_deploy_is_the_codes():
    text = (ROOT / "docs" / "deploy.md").read_text(encoding="utf-8")
    assert transition_table_markdown() in text, \
        "docs/deploy.md's transition table differs from phase.TRANSITIONS: paste transition_table_markdown()"


# -- a context with a link double ------------------------------------------------------------
class _Link(ImmediateRequests):
    """A VehicleLink's surface: a state the test sets, a record of every command sent."""

    def __init__(self) -> None:
        self.state = VehicleState(sysid=1)
        self.state.autopilot = 12
        self.flavour = "px4"
        self.commands: list[str] = []
        self.sent_global: list[tuple[float, float, float]] = []
        self.should_stop = lambda: False
        self.hb_age = (0.0, 0.0)
        self.companion_sysid = 1

    def poll(self, timeout_s):
        return []

    def heartbeat_age(self, wall):
        return self.hb_age

    def request_telemetry(self, *a):
        pass

    def send_position_global(self, lat, lon, rel_alt, vel_ned_m_s=None):
        self.sent_global.append((lat, lon, rel_alt))

    def return_to_launch(self):
        self.commands.append("rtl")

    def start_offboard_global(self, lat, lon, rel_alt):
        self.commands.append("offboard")

    def land(self):
        self.commands.append("land")

    def close(self):
        pass


class _Recorder:
    def __init__(self) -> None:
        self.events: list[tuple[str, str]] = []

    def warm_up(self):
        pass

    def log_event(self, kind, text, **kw):
        self.events.append((kind, text))

    def log_decision(self, *a, **kw):
        pass

    def log_decision_timing(self, *a, **kw):
        pass


@pytest.fixture(scope="module")
def policy():
    return load_policy(N4)


@pytest.fixture
def wall(monkeypatch):
    """The wall clock (time.monotonic) of every module, stepped by the test."""
    t = [1000.0]
    monkeypatch.setattr(time, "monotonic", lambda: t[0])
    return t


def _ctx(policy, phase: Phase, **kw):
    cfg = ControllerConfig(policy=str(N4), agent=0, swarm="none", start="now", failsafe_delay_s=3.0,
                           heartbeat_timeout_s=5.0, **kw)
    link = _Link()
    rec = _Recorder()
    ctx = FlightController(cfg, policy, link, recorder=rec).ctx  # type: ignore[arg-type]
    ctx.placement = placement_for_home(47.4, 8.5, 400.0, (25.0, 25.0))
    ctx.phase = phase
    ctx.data.land_what = "land"
    _put(ctx, 30.0, 30.0, 10.0, 100.0)
    ctx.link.state.armed, ctx.link.state.landed_state = True, IN_AIR
    return ctx, link, rec


def _put(ctx, x, y, alt, t_s, mode=PX4_OFFBOARD):
    lat, lon, _ = ctx.placement.area_to_geodetic(x, y, 0.0)
    s = ctx.link.state
    s.geodetic = (float(lat), float(lon), 400.0 + alt, alt)
    s.geodetic_time_s = s.time_s = t_s
    s.custom_mode = mode
    s.heartbeat_wall_s = time.monotonic()


def _tick(ctx):
    machine.tick(ctx, lambda timeout_s: None)


# -- transition() ----------------------------------------------------------------------------
def test_transition_logs_counts_and_records_every_change_and_refuses_one_not_in_the_table(policy, caplog):
    ctx, link, rec = _ctx(policy, Phase.TO_START)
    with caplog.at_level("INFO"):
        ctx.transition(Phase.READY, "at the start cell")
    assert ctx.phase == Phase.READY and ctx.transitions == {"TO_START->READY": 1}
    assert "phase to_start -> ready: at the start cell" in caplog.text
    assert rec.events == [("phase", "to_start -> ready: at the start cell")]
    ctx.transition(Phase.READY, "again")  # no change: nothing
    assert ctx.transitions == {"TO_START->READY": 1} and len(rec.events) == 1
    with pytest.raises(IllegalTransition, match="READY -> ARMING is not in the transition table"):
        ctx.transition(Phase.ARMING, "a bug")
    assert ctx.phase == Phase.READY


# -- the failsafe, folded into the machine ---------------------------------------------------
def test_heartbeat_lost_holds_then_rtl_within_the_delay_then_resume_waits_for_the_operator(policy, wall):
    """The old Failsafe.update scenario as ticks: lost -> HOLD (current position), 3 s later
    FAILSAFE (RTL, repeated until the HEARTBEAT shows it), link back -> resumed; the vehicle flies
    the RTL we asked for: not taken out of it (WAIT_HANDOVER), nothing commanded."""
    ctx, link, rec = _ctx(policy, Phase.EPISODE, on_recovery="resume")
    ctx.clock.begin(0, 90.0, 100.0)
    link.hb_age = (6.0, 1.5)  # 6 s of autopilot time, 1.5 s of wall time: lost
    _tick(ctx)
    assert ctx.phase == Phase.HOLD and ctx.resume_phase == Phase.EPISODE and ctx.link_lost
    wall[0] += 2.0
    _tick(ctx)
    assert ctx.phase == Phase.HOLD and link.commands == []
    wall[0] += 1.0  # 3 s of wall time in the hold
    _tick(ctx)
    assert ctx.phase == Phase.FAILSAFE and link.commands == ["rtl"]
    wall[0] += 0.5
    _tick(ctx)
    assert link.commands == ["rtl"]  # at most once a second
    wall[0] += 0.6
    _tick(ctx)
    assert link.commands == ["rtl", "rtl"]  # no HEARTBEAT showed it: again
    link.hb_age = (0.0, 0.0)
    _put(ctx, 30.0, 30.0, 10.0, 110.0, mode=PX4_RTL)
    _tick(ctx)
    assert ctx.phase == Phase.WAIT_HANDOVER and link.commands == ["rtl", "rtl"] and not ctx.link_lost
    assert dict(ctx.failsafe.events) == {"heartbeat_lost": 1, "failsafe_rtl": 1, "resumed": 1}
    assert ctx.transitions == {"EPISODE->HOLD": 1, "HOLD->FAILSAFE": 1, "FAILSAFE->WAIT_HANDOVER": 1}
    assert ("link", "heartbeat_lost") in rec.events and ("failsafe", "failsafe_rtl") in rec.events


def test_the_hold_is_bounded_in_wall_time_when_nothing_arrives_and_stay_leaves_it_to_the_failsafe(policy, wall):
    ctx, link, _ = _ctx(policy, Phase.TO_START, failsafe="land", on_recovery="stay")
    link.hb_age = (0.5, 5.5)  # the autopilot clock frozen (nothing arrives), wall time runs
    ctx.io.last_rx_wall_s = wall[0] - 5.5
    _tick(ctx)
    assert ctx.phase == Phase.HOLD
    wall[0] += 3.1
    _tick(ctx)
    assert ctx.phase == Phase.FAILSAFE and link.commands == ["land"]
    link.hb_age = (0.0, 0.0)
    ctx.io.last_rx_wall_s = wall[0]
    _tick(ctx)
    assert ctx.phase == Phase.DONE and ctx.failsafe.events["recovered_staying_safe"] == 1
    assert ctx.ended.startswith("failsafe")  # exit 4 (FlightController.exit_code)


def test_a_short_loss_returns_to_the_phase_it_interrupted(policy, wall):
    """From EPISODE back to the lattice at the step under way; from TAKING_OFF back to the climb."""
    ctx, link, _ = _ctx(policy, Phase.EPISODE)
    ctx.clock.begin(0, 90.0, 100.0)
    ctx.lattice.reset((30.0, 30.0))
    link.hb_age = (6.0, 1.5)
    _tick(ctx)
    link.hb_age = (0.0, 0.0)
    _put(ctx, 30.0, 30.0, 10.0, 105.0)
    _tick(ctx)
    assert ctx.phase == Phase.EPISODE and ctx.clock.k_next >= 16 and ctx.failsafe.events["link_recovered"] == 1
    ctx, link, _ = _ctx(policy, Phase.TAKING_OFF)
    ctx.data.deadline_wall_s = wall[0] + 60.0
    _put(ctx, 25.0, 25.0, 4.0, 100.0, mode=PX4_TAKEOFF)
    link.hb_age = (6.0, 1.5)
    _tick(ctx)
    assert ctx.phase == Phase.HOLD
    link.hb_age = (0.0, 0.0)
    _tick(ctx)
    assert ctx.phase == Phase.TAKING_OFF and link.commands == []
    assert ctx.data.deadline_wall_s == wall[0] + ctx.cfg.takeoff_timeout_s  # bounded afresh


@pytest.mark.parametrize("phase", [Phase.TAKING_OFF, Phase.TO_START, Phase.READY, Phase.EPISODE, Phase.RETURNING])
def test_the_same_link_check_holds_in_every_airborne_phase(policy, wall, phase):
    ctx, link, _ = _ctx(policy, phase)
    ctx.data.deadline_wall_s = wall[0] + 60.0
    link.hb_age = (6.0, 1.5)
    _tick(ctx)
    assert ctx.phase == Phase.HOLD and ctx.resume_phase == phase
    wall[0] += 3.0
    _tick(ctx)
    assert ctx.phase == Phase.FAILSAFE and link.commands == ["rtl"]


def test_link_lost_while_landing_leaves_the_landing_to_the_autopilot(policy, wall):
    ctx, link, _ = _ctx(policy, Phase.LANDING)
    ctx.data.deadline_wall_s = wall[0] + 60.0
    link.hb_age = (6.0, 1.5)
    _tick(ctx)
    assert ctx.phase == Phase.DONE and link.commands == []


@pytest.mark.parametrize("phase, what", [(Phase.TAKING_OFF, TAKEOFF), (Phase.TO_START, OFFBOARD),
                                         (Phase.EPISODE, OFFBOARD), (Phase.RETURNING, OFFBOARD)])
def test_a_mode_we_did_not_command_ends_commanding_in_every_airborne_phase(policy, wall, phase, what):
    ctx, link, _ = _ctx(policy, phase)
    ctx.data.deadline_wall_s = wall[0] + 60.0
    ctx.modes.expect("px4", what, wall[0] - 10.0)
    _put(ctx, 30.0, 30.0, 10.0, 100.0, mode=PX4_POSCTL)
    n = len(link.sent_global)
    _tick(ctx)
    assert ctx.phase == Phase.DONE and ctx.ended == "mode change to POSCTL" and not ctx.setpoints.enabled
    assert len(link.sent_global) == n and link.commands == []


@pytest.mark.parametrize("phase, then", [(Phase.TAKING_OFF, Phase.LANDING), (Phase.TO_START, Phase.RETURNING),
                                         (Phase.READY, Phase.RETURNING), (Phase.EPISODE, Phase.RETURNING),
                                         (Phase.FAILSAFE, Phase.DONE), (Phase.HOLD, Phase.HOLD)])
def test_a_signal_in_an_airborne_phase(policy, wall, phase, then):
    """TAKING_OFF lands where it is, the flight returns home, FAILSAFE leaves it to the autopilot,
    HOLD keeps holding (no link to command with)."""
    ctx, link, _ = _ctx(policy, phase)
    ctx.data.deadline_wall_s = wall[0] + 60.0
    ctx.data.since_wall_s, ctx.data.since_ap_s = wall[0], 100.0
    if phase == Phase.HOLD:
        link.hb_age = (6.0, 1.5)
    ctx.stop_requested = "SIGTERM"
    _tick(ctx)
    assert ctx.phase == then


def test_the_return_and_the_landing_are_ticks_not_loops(policy, wall):
    """RETURNING streams home at the layer one tick at a time; at home LANDING sends LAND, once
    while the HEARTBEAT shows it; disarmed, DONE."""
    ctx, link, _ = _ctx(policy, Phase.EPISODE)
    ctx.stop_requested = "SIGTERM"
    _tick(ctx)
    assert ctx.phase == Phase.RETURNING
    assert math.dist(ctx.placement.geodetic_to_area(*link.sent_global[-1][:2], 0.0)[:2], (25.0, 25.0)) < 1e-6
    _put(ctx, 25.0, 25.2, 10.0, 101.0)
    _tick(ctx)
    assert ctx.phase == Phase.LANDING and link.commands == []
    _tick(ctx)
    assert link.commands == ["land"]
    _put(ctx, 25.0, 25.2, 3.0, 103.0, mode=PX4_LAND)  # a HEARTBEAT after the command
    wall[0] += 3.0
    ctx.link.state.heartbeat_wall_s = wall[0]
    _tick(ctx)
    assert link.commands == ["land"]
    ctx.link.state.armed, ctx.link.state.landed_state = False, LANDED
    _tick(ctx)
    assert ctx.phase == Phase.DONE and ctx.stats["land_commands"] == 1
    assert list(ctx.transitions) == ["EPISODE->RETURNING", "RETURNING->LANDING", "LANDING->DONE"]


def test_a_whole_flight_is_ticks_each_pumping_once_and_no_handler_waits(policy, wall):
    """From the go to DONE on a link double whose vehicle is where it was sent: every tick pumps
    exactly once, and no handler reads the link itself (a handler that waited would have to)."""
    ctx, link, _ = _ctx(policy, Phase.CONNECTING, arm=True, steps=2)
    s = link.state
    _put(ctx, 25.0, 25.0, 0.0, 100.0, mode=0)
    s.armed, s.landed_state = False, LANDED
    hlat, hlon, _ = ctx.placement.area_to_geodetic(25.0, 25.0, 0.0)
    s.home, s.ned, s.ned_time_s = (float(hlat), float(hlon), 400.0), (0.0, 0.0, 0.0), 100.0
    from mav_sat.onboard.controller.preflight import failsafe_params

    link.read_params = lambda names, timeout_s=5.0: {n: v for n, v in failsafe_params("px4", 10.0, 1).items()
                                                     if n in names}
    link.arm = lambda: (link.commands.append("arm"), setattr(s, "armed", True))
    link.takeoff = lambda alt: (link.commands.append("takeoff"), setattr(s, "custom_mode", PX4_TAKEOFF),
                                setattr(s, "landed_state", IN_AIR))
    link.start_offboard_global = lambda lat, lon, alt: (link.commands.append("offboard"),
                                                        setattr(s, "custom_mode", PX4_OFFBOARD))
    link.land = lambda: (link.commands.append("land"), setattr(s, "custom_mode", PX4_LAND))

    def send(lat, lon, rel_alt, vel_ned_m_s=None):  # the vehicle is where it is sent
        link.sent_global.append((lat, lon, rel_alt))
        s.geodetic = (lat, lon, 400.0 + rel_alt, rel_alt)
    link.send_position_global = send
    link.poll = lambda timeout_s: pytest.fail("a handler read the link itself")
    from mav_sat.onboard.controller import connect

    connect.take_control(ctx)
    pumps = []
    calls = [0]

    def pump(timeout_s):
        calls[0] += 1
    t = 100.0
    for _ in range(2000):
        if ctx.phase == Phase.DONE:
            break
        calls[0] = 0
        t += 0.1
        wall[0] += 0.1
        s.time_s = s.geodetic_time_s = t
        s.heartbeat_wall_s = wall[0]
        if ctx.phase == Phase.TAKING_OFF:
            s.geodetic = (*s.geodetic[:2], 410.0, 10.0)  # the climb done
        if "land" in link.commands:
            s.armed, s.landed_state = False, LANDED
        machine.tick(ctx, pump)
        pumps.append(calls[0])
    assert ctx.phase == Phase.DONE and ctx.stats["steps_flown"] == 2, ctx.transitions
    assert set(pumps) == {1}
    assert link.commands == ["arm", "takeoff", "offboard", "land"]
    assert list(ctx.transitions) == ["CONNECTING->ARMING", "ARMING->TAKING_OFF", "TAKING_OFF->TO_START",
                                     "TO_START->READY", "READY->EPISODE", "EPISODE->RETURNING",
                                     "RETURNING->LANDING", "LANDING->DONE"]


class _RangingLink(_Link):
    """A separate ranging link that, like the pymavlink backend, refuses a read before open()."""

    def __init__(self) -> None:
        super().__init__()
        self.opened, self.polls = False, 0

    def open(self):
        self.opened = True

    def poll(self, timeout_s):
        if not self.opened:
            from mav_sat.onboard.link.base import LinkError

            raise LinkError("link not open; call connect() first")
        self.polls += 1
        return []

    def map_scans_with(self, state, clock):
        pass


def test_connecting_with_a_separate_ranging_link_reads_it_only_once_it_is_open(policy):
    """The machine pumps every tick from CONNECTING on, and the ranging link opens only when the
    vehicle is healthy: until then the pump reads the autopilot link alone (a firmware mission's
    controllers once all exited 4 here, 'link not open')."""
    cfg = ControllerConfig(policy=str(N4), agent=0, swarm="none", start="now", ranging="udpin:127.0.0.1:1")
    link, ranging = _Link(), _RangingLink()
    link.connect = lambda timeout_s: None
    link.missing_telemetry = lambda: ["HOME_POSITION"]  # not healthy yet
    ctl = FlightController(cfg, policy, link, ranging_link=ranging, recorder=_Recorder())  # type: ignore[arg-type]
    ctx = ctl.ctx
    for _ in range(3):  # connect, then two ticks waiting for telemetry
        machine.tick(ctx, ctl.pump)
    assert ctx.phase == Phase.CONNECTING and not ranging.opened and ranging.polls == 0
    link.missing_telemetry = lambda: []
    s = link.state
    s.home, s.geodetic, s.geodetic_time_s, s.time_s = (47.4, 8.5, 400.0), (47.4, 8.5, 400.0, 0.0), 100.0, 100.0
    s.heartbeat_wall_s = time.monotonic()
    try:
        machine.tick(ctx, ctl.pump)  # healthy: the ranging link opens (what comes next is not this test's)
    except Exception:  # noqa: BLE001 - the double has no pre-flight parameters; only the opening matters
        pass
    assert ranging.opened
    ctl.pump(0.0)
    assert ranging.polls == 1


# -- requests answered later: nothing waits, unanswered commands are repeated, then fail ------
class _LaterLink(_Link):
    """A link double whose autopilot answers ``delay`` pumps after a copy is sent, and only
    copies whose confirmation field is at least ``ack_from`` (None: never). Its commands are the
    real :class:`~mav_sat.onboard.link.requests.CommandRequest` (the repeat rule under test);
    every copy is recorded as ``(what, confirmation)``; only the test's pump advances them
    (``advance``): a handler that read the link itself would fail the test."""

    def __init__(self, delay: int = 0, ack_from: int | None = 0, result: int = 0) -> None:
        super().__init__()
        self.delay, self.ack_from, self.result = delay, ack_from, result
        self.copies: list[tuple[str, int]] = []
        self.open: list = []
        self.inflight: list[list] = []
        self.poll = lambda timeout_s: pytest.fail("a handler read the link itself")

    def _command(self, what, cmd, effect=lambda: None):
        from mav_sat.onboard.link.base import CommandRefused, LinkError
        from mav_sat.onboard.link.requests import CommandRequest

        box: list = []

        def send(confirmation):
            self.copies.append((what, confirmation))
            self.commands.append(what)
            if self.ack_from is not None and confirmation >= self.ack_from:
                self.inflight.append([self.delay, box, effect])
        req = CommandRequest(what, cmd, send, lambda r, m: CommandRefused(m, what, r, r in (1, 2, 4)), LinkError)
        box.append(req)
        self.open.append(req)
        return req

    def advance(self):
        """The pump's read: answers due now, then every open request serviced."""
        now = time.monotonic()
        due = [f for f in self.inflight if f[0] <= 0]
        self.inflight = [[f[0] - 1, *f[1:]] for f in self.inflight if f[0] > 0]
        for _, box, effect in due:
            req = box[0]
            if not req.done and self.result == 0:
                effect()
            req.on_ack(self.result, now)
        for r in self.open:
            r.service(now)
        self.open = [r for r in self.open if not r.done]

    def request_arm(self):
        return self._command("arm", 400, lambda: setattr(self.state, "armed", True))

    def request_takeoff(self, alt):
        s = self.state
        return self._command("takeoff", 22, lambda: (setattr(s, "custom_mode", PX4_TAKEOFF),
                                                     setattr(s, "landed_state", IN_AIR)))

    def request_offboard_global(self, lat, lon, rel_alt):
        return self._command("offboard", 176, lambda: setattr(self.state, "custom_mode", PX4_OFFBOARD))

    def request_land(self):
        return self._command("land", 21, lambda: setattr(self.state, "custom_mode", PX4_LAND))

    def request_rtl(self):
        return self._command("rtl", 20, lambda: setattr(self.state, "custom_mode", PX4_RTL))


@pytest.fixture
def no_waiting(monkeypatch):
    """A tick that waits fails the test: time.sleep and select.select (the pump is the test's)."""
    import select

    monkeypatch.setattr(time, "sleep", lambda s: pytest.fail(f"a tick slept {s} s"))
    monkeypatch.setattr(select, "select", lambda *a: pytest.fail("a tick waited in select"))


def _ready_on_the_ground(ctx, link):
    s = link.state
    _put(ctx, 25.0, 25.0, 0.0, 100.0, mode=0)
    s.armed, s.landed_state = False, LANDED
    hlat, hlon, _ = ctx.placement.area_to_geodetic(25.0, 25.0, 0.0)
    s.home, s.ned, s.ned_time_s = (float(hlat), float(hlon), 400.0), (0.0, 0.0, 0.0), 100.0
    from mav_sat.onboard.controller.preflight import failsafe_params

    link.read_params = lambda names, timeout_s=5.0: {n: v for n, v in failsafe_params("px4", 10.0, 1).items()
                                                     if n in names}


def _fly(ctx, link, wall, ticks=3000, step_s=0.1):
    """Tick the machine to DONE, the test's pump advancing the link once a tick; the vehicle is
    where it is sent and climbs at once; returns the pumps of each tick."""
    s = link.state
    pumps: list[int] = []

    def send(lat, lon, rel_alt, vel_ned_m_s=None):
        link.sent_global.append((lat, lon, rel_alt))
        s.geodetic = (lat, lon, 400.0 + rel_alt, rel_alt)
    link.send_position_global = send
    t = 100.0
    for _ in range(ticks):
        if ctx.phase == Phase.DONE:
            break
        n = [0]

        def pump(timeout_s, n=n):
            n[0] += 1
            link.advance()
        t += step_s
        wall[0] += step_s
        s.time_s = s.geodetic_time_s = t
        s.heartbeat_wall_s = wall[0]
        if ctx.phase == Phase.TAKING_OFF and s.landed_state == IN_AIR:
            s.geodetic = (*s.geodetic[:2], 410.0, 10.0)  # the climb done
        if s.custom_mode == PX4_LAND:
            s.armed, s.landed_state = False, LANDED
        machine.tick(ctx, pump)
        pumps.append(n[0])
    return pumps


@pytest.mark.parametrize("delay, sends", [(0, 1), (3, 1), (8, 1), (15, 2)])
def test_answers_that_come_ticks_later_fly_the_same_flight_and_no_tick_waits(policy, wall, no_waiting, delay, sends):
    """Every answer comes ``delay`` ticks after its copy: the same phases in the same order, one
    pump per tick. Under the repeat timeout (8 ticks: 0.8 s) each command goes once
    (confirmation 0); at 1.5 s a second copy (confirmation 1) goes after 1 s, and the first
    copy's late answer completes it (matched by its command id)."""
    ctx, _, _ = _ctx(policy, Phase.CONNECTING, arm=True, steps=2)
    link = _LaterLink(delay=delay)
    ctx.link = ctx.io.link = ctx.setpoints.link = link
    _ready_on_the_ground(ctx, link)
    from mav_sat.onboard.controller import connect

    connect.take_control(ctx)
    pumps = _fly(ctx, link, wall)
    assert ctx.phase == Phase.DONE and ctx.stats["steps_flown"] == 2, ctx.transitions
    assert set(pumps) == {1}
    assert link.copies == [(what, c) for what in ("arm", "takeoff", "offboard", "land") for c in range(sends)]
    assert list(ctx.transitions) == ["CONNECTING->ARMING", "ARMING->TAKING_OFF", "TAKING_OFF->TO_START",
                                     "TO_START->READY", "READY->EPISODE", "EPISODE->RETURNING",
                                     "RETURNING->LANDING", "LANDING->DONE"]


def test_a_command_never_answered_is_repeated_with_the_confirmation_field_then_fails_with_its_reason(
        policy, wall, no_waiting):
    """The arm request, unanswered: five copies, confirmation 0..4, one a second, then the
    machine stops with the reason (the vehicle was never armed: nothing else is commanded)."""
    from mav_sat.onboard.controller import connect
    from mav_sat.onboard.link.base import LinkError

    ctx, _, _ = _ctx(policy, Phase.CONNECTING, arm=True)
    link = _LaterLink(ack_from=None)
    ctx.link = ctx.io.link = ctx.setpoints.link = link
    _ready_on_the_ground(ctx, link)
    connect.take_control(ctx)
    with pytest.raises(LinkError, match=r"no COMMAND_ACK for arm \(command 400\) after 5 sends over 5\.0 s"):
        _fly(ctx, link, wall)
    assert link.copies == [("arm", c) for c in range(5)]
    assert ctx.phase == Phase.ARMING and not link.state.armed


def test_an_unanswered_land_is_asked_again_and_the_landing_still_ends(policy, wall, no_waiting):
    """LAND acknowledged only from its third copy (confirmation 2): the request repeats it, the
    vehicle lands, DONE; the HEARTBEATs that still show OFFBOARD meanwhile are no pilot's change."""
    ctx, _, _ = _ctx(policy, Phase.LANDING)
    link = _LaterLink(ack_from=2)
    ctx.link = ctx.io.link = ctx.setpoints.link = link
    _put(ctx, 25.0, 25.0, 10.0, 100.0)
    ctx.link.state.armed, ctx.link.state.landed_state = True, IN_AIR
    ctx.data.land_what = "land"
    ctx.data.deadline_wall_s = wall[0] + 60.0
    ctx.modes.expect("px4", OFFBOARD, wall[0])  # flown in OFFBOARD until LAND is accepted
    _fly(ctx, link, wall)
    assert ctx.phase == Phase.DONE and link.copies == [("land", 0), ("land", 1), ("land", 2)]


@pytest.mark.parametrize("ack_from, copies, how", [(2, 3, "acknowledged"), (None, 5, "not confirmed")])
def test_the_emergency_rtl_is_a_phase_repeated_until_acknowledged_or_bounded(policy, wall, no_waiting, ack_from,
                                                                            copies, how):
    """An exception while flying: EMERGENCY requests RTL; acknowledged only on its 2nd repeat
    (confirmation 2) it is confirmed after 3 copies; never answered, 5 copies in the 5 s bound,
    then DONE (the autopilot's own failsafe must take over). Each tick pumps once and waits for
    nothing; the clock is the test's (0.25 s a tick)."""
    ctx, _, _ = _ctx(policy, Phase.EPISODE)
    link = _LaterLink(ack_from=ack_from)
    ctx.link = ctx.io.link = ctx.setpoints.link = link
    ctl = FlightController.__new__(FlightController)
    object.__setattr__(ctl, "ctx", ctx)
    ticks = [0]

    def pump(timeout_s):
        ticks[0] += 1
        wall[0] += 0.25
        link.advance()
    object.__setattr__(ctl, "pump", pump)
    _put(ctx, 30.0, 30.0, 10.0, 100.0)
    link.state.armed, link.state.landed_state = True, IN_AIR
    ctx.setpoints.enabled = True
    ctl._emergency(RuntimeError("a bug"))
    assert ctx.phase == Phase.DONE
    assert link.copies == [("rtl", c) for c in range(copies)]
    assert ctx.stats["emergency_commands"] == copies
    assert list(ctx.transitions) == ["EPISODE->EMERGENCY", "EMERGENCY->DONE"]
    assert isinstance(ctx.error, RuntimeError)
