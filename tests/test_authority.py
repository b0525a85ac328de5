"""Flight authority (issue 22), with a fake link and no processes: the controller never arms
without the operator's go (``fly --arm`` or the team command's arm order), never takes an
airborne vehicle in a mode it did not command (it waits for the operator's OFFBOARD / GUIDED),
and never takes off after a signal that came while the autopilot armed. The same rules against
the sitl and real firmware: tests/test_fly_authority.py, tests/test_firmware_flight.py."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from link_doubles import ImmediateRequests

from mav_sat.onboard.controller import ControllerConfig
from mav_sat.onboard.controller.loop import FlightController, placement_for_home
from mav_sat.onboard.controller.phase import Phase
from mav_sat.onboard.link.modes import APM_GUIDED, APM_LOITER, APM_RTL, PX4_OFFBOARD, PX4_POSCTL, PX4_RTL, PX4_TAKEOFF
from mav_sat.onboard.link.state import VehicleState
from mav_sat.onboard.start import START, TeamCommand
from mav_sat.policy import load_policy

N4 = Path(__file__).resolve().parent.parent / "policies" / "n4_d.npz"
LANDED, IN_AIR = 1, 2  # MAV_LANDED_STATE


@pytest.fixture(scope="module")
def policy():
    return load_policy(N4)


class _Link(ImmediateRequests):
    """A VehicleLink's surface: a state the test sets, a record of every command sent."""

    def __init__(self, flavour: str = "px4") -> None:
        self.state = VehicleState(sysid=1)
        self.state.autopilot = 12 if flavour == "px4" else 3
        self.flavour = flavour
        self.sent_global: list[tuple[float, float, float]] = []
        self.commands: list[str] = []
        self.should_stop = lambda: False
        self.on_arm = lambda: None

    def poll(self, timeout_s):
        return []

    def heartbeat_age(self, wall):
        return 0.0, 0.0

    def request_telemetry(self, *a):
        pass

    def send_position_global(self, lat, lon, rel_alt, vel_ned_m_s=None):
        self.sent_global.append((lat, lon, rel_alt))

    def arm(self):
        self.commands.append("arm")
        self.state.armed = True
        self.on_arm()

    def disarm(self):
        self.commands.append("disarm")
        self.state.armed = False

    def takeoff(self, alt):
        self.commands.append("takeoff")
        self.state.custom_mode = PX4_TAKEOFF if self.flavour == "px4" else APM_GUIDED
        self.state.landed_state = IN_AIR
        self.state.geodetic = (*self.state.geodetic[:2], 400.0 + alt, alt)  # there at once

    def start_offboard_global(self, lat, lon, rel_alt):
        self.commands.append("offboard")
        self.state.custom_mode = PX4_OFFBOARD if self.flavour == "px4" else APM_GUIDED

    def land(self):
        self.commands.append("land")

    def return_to_launch(self):
        self.commands.append("rtl")

    def set_mode(self, *a, **k):
        self.commands.append("set_mode")

    def close(self):
        pass

    companion_sysid = 1

    def read_params(self, names, timeout_s=5.0):
        """What an autopilot configured as the pre-flight checks ask reports (agent 0's layer)."""
        from mav_sat.onboard.controller.preflight import failsafe_params

        values = failsafe_params(self.flavour, 10.0, self.companion_sysid)
        return {n: values[n] for n in names if n in values}

    def mode_commands(self) -> list[str]:
        return [c for c in self.commands if c in ("arm", "takeoff", "offboard", "land", "rtl", "set_mode")]


def _controller(policy, flavour="px4", **kw):
    cfg = ControllerConfig(policy=str(N4), agent=0, swarm="none", start="now", **kw)
    link = _Link(flavour)
    ctl = FlightController(cfg, policy, link)  # type: ignore[arg-type]
    ctl.placement = placement_for_home(47.4, 8.5, 400.0, (25.0, 25.0))
    return ctl, link


def _put(ctl, link, x, y, alt, landed, armed, mode, t_s=100.0):
    """The autopilot reports the vehicle at area (x, y), ``alt`` m above home, in ``mode``."""
    lat, lon, _ = ctl.placement.area_to_geodetic(x, y, 0.0)
    s = link.state
    s.geodetic = (float(lat), float(lon), 400.0 + alt, alt)
    s.geodetic_time_s = s.time_s = t_s
    s.landed_state, s.armed, s.custom_mode = landed, armed, mode
    s.heartbeat_wall_s = math.inf  # a HEARTBEAT that is always fresh
    # a home where the vehicle took off, and an EKF position (what the pre-flight checks look for)
    hlat, hlon, _ = ctl.placement.area_to_geodetic(*ctl.placement.home_area_m, 0.0)
    s.home = (float(hlat), float(hlon), 400.0)
    s.ned, s.ned_time_s = (0.0, 0.0, -alt), t_s


def _area(ctl, sent):
    x, y, _ = ctl.placement.geodetic_to_area(sent[0], sent[1], 0.0)
    return float(x), float(y), sent[2]


def test_without_a_go_the_controller_waits_on_the_ground_and_never_arms(policy, caplog):
    ctl, link = _controller(policy)
    _put(ctl, link, 25.0, 25.0, 0.0, LANDED, False, 0)
    with caplog.at_level("INFO"):
        ctl.take_control()
        for _ in range(20):
            ctl.step()
    assert ctl.phase == Phase.WAIT_GO and link.commands == [] and link.sent_global == []
    assert caplog.text.count("vehicle 1: waiting for the go (fly --arm") == 1  # said once
    ctl.stop_requested = "SIGTERM"
    ctl.step()
    s = ctl.summary()
    assert ctl.phase == Phase.DONE and s["exit_code"] == 0 and s["armed_by"] == "" and link.commands == []
    assert s["waited_for_go_s"] >= 0.0 and s["stopped_by"] == "SIGTERM"


def test_fly_arm_is_the_go(policy):
    ctl, link = _controller(policy, arm=True)
    _put(ctl, link, 25.0, 25.0, 0.0, LANDED, False, 0)
    ctl.take_control()
    assert link.commands[:3] == ["arm", "takeoff", "offboard"] and ctl.phase == Phase.TO_START
    assert ctl.summary()["armed_by"] == "fly --arm"


def test_the_arm_order_of_a_team_command_is_the_go_and_its_start_is_kept(policy):
    from mav_sat.onboard.controller import protocol

    ctl, link = _controller(policy)
    _put(ctl, link, 25.0, 25.0, 0.0, LANDED, False, 0)
    ctl.take_control()
    protocol.on_team_command(ctl, TeamCommand(START, 3, 2e9, 0, (255, 190), arm=False))  # no arm order
    ctl.step()
    assert ctl.phase == Phase.WAIT_GO and link.commands == []
    protocol.on_team_command(ctl, TeamCommand(START, 4, 2e9, 0, (255, 190), arm=True))
    link.state.unix_minus_boot_s = 2e9 - 200.0  # the start is at autopilot time 200 s: to come
    phases = []
    for _ in range(3):  # one tick each: the go, the arming, the take-off (nothing blocks)
        ctl.step()
        phases.append(ctl.phase)
    assert phases == [Phase.ARMING, Phase.TAKING_OFF, Phase.EPISODE], phases
    assert link.commands[:3] == ["arm", "takeoff", "offboard"], link.commands
    assert ctl.summary()["armed_by"] == "team command"
    assert ctl.phase == Phase.EPISODE and ctl.episode == 4  # the START heard while waiting, acted on


@pytest.mark.parametrize("flavour, pilot_mode, ours", [("px4", PX4_POSCTL, PX4_OFFBOARD),
                                                       ("ardupilot", APM_LOITER, APM_GUIDED)])
def test_an_airborne_vehicle_in_a_pilots_mode_is_never_taken_until_the_operator_hands_it_over(
        policy, caplog, flavour, pilot_mode, ours):
    """A restart (with the go, even) finds the vehicle airborne in the pilot's mode: no mode is
    commanded, a hold at the current position streams (ignored outside OFFBOARD / GUIDED, and
    what PX4 needs before it accepts the operator's switch); once the operator selects OFFBOARD
    / GUIDED the controller continues to the start cell."""
    ctl, link = _controller(policy, flavour=flavour, arm=True)
    _put(ctl, link, 31.0, 19.0, 12.0, IN_AIR, True, pilot_mode)
    with caplog.at_level("WARNING"):
        ctl.take_control()
        for i in range(30):
            _put(ctl, link, 31.0 + 0.1 * i, 19.0, 12.0, IN_AIR, True, pilot_mode, 100.0 + 0.2 * i)
            ctl.step()
    want = "GUIDED" if flavour == "ardupilot" else "OFFBOARD"
    assert f"is airborne in {'LOITER' if flavour == 'ardupilot' else 'POSCTL'}: waiting for the operator " \
           f"to switch it to {want}" in caplog.text
    assert ctl.phase == Phase.WAIT_HANDOVER and link.mode_commands() == []
    assert len(link.sent_global) >= 10  # streamed at the setpoint period (each step is 0.2 s of autopilot time)
    x, y, alt = _area(ctl, link.sent_global[-1])
    assert abs(x - 33.9) < 1e-6 and abs(y - 19.0) < 1e-6 and alt == 12.0  # where it is, not the start cell
    _put(ctl, link, 33.9, 19.0, 12.0, IN_AIR, True, ours, 110.0)  # the operator hands it over
    ctl.step()
    assert ctl.phase == Phase.TO_START and link.mode_commands() == [] and ctl.summary()["handovers"] == 1
    assert _area(ctl, link.sent_global[-1])[:2] == pytest.approx(ctl.start_slot)  # its slot of the start cell


def test_a_vehicle_that_lands_under_the_pilot_is_left_on_the_ground_even_with_the_go(policy):
    ctl, link = _controller(policy, arm=True)
    _put(ctl, link, 31.0, 19.0, 12.0, IN_AIR, True, PX4_POSCTL)
    ctl.take_control()
    ctl.step()
    _put(ctl, link, 31.0, 19.0, 0.0, LANDED, False, PX4_POSCTL)  # the pilot landed it
    for _ in range(5):
        ctl.step()
    assert ctl.phase == Phase.DONE and ctl.exit_code == 3 and link.mode_commands() == []


@pytest.mark.parametrize("flavour, mode", [("px4", PX4_RTL), ("px4", PX4_POSCTL), ("ardupilot", APM_RTL),
                                           ("ardupilot", APM_GUIDED)])
def test_a_restart_that_finds_its_vehicle_armed_on_the_ground_never_arms_takes_off_or_commands_it(
        policy, caplog, flavour, mode):
    """Issue 22, the regression: a restarted ``fly --arm`` found the vehicle armed but landed (an
    RTL that had just touched down, before the autopilot's own disarm: PX4 COM_DISARM_LAND 2 s,
    ArduCopter disarms on touchdown in RTL / LAND and after DISARM_DELAY elsewhere) and, as
    ``in_air()`` was false, took the arming path: the arm "succeeded" at once and NAV_TAKEOFF went
    out. Now an armed vehicle is never ours whatever the go: WAIT_HANDOVER, nothing sent (no
    setpoint either: one could lift it), and when the autopilot disarms it, DONE, exit 3 (left
    on the ground). Even GUIDED on the ground is not a hand-over: that is for an airborne vehicle."""
    ctl, link = _controller(policy, flavour=flavour, arm=True)
    _put(ctl, link, 25.0, 25.0, 0.0, LANDED, True, mode)
    with caplog.at_level("WARNING"):
        ctl.take_control()
        for i in range(20):
            _put(ctl, link, 25.0, 25.0, 0.0, LANDED, True, mode, 100.0 + 0.2 * i)
            ctl.step()
    assert "is armed on the ground in" in caplog.text and "not by this controller" in caplog.text
    assert ctl.phase == Phase.WAIT_HANDOVER and link.commands == [] and link.sent_global == []
    _put(ctl, link, 25.0, 25.0, 0.0, LANDED, False, mode, 105.0)  # the autopilot's own disarm
    ctl.step()
    assert ctl.phase == Phase.DONE and ctl.exit_code == 3 and link.commands == [] and link.sent_global == []
    assert ctl.summary()["armed_by"] == ""


def test_a_vehicle_armed_on_the_ground_that_the_pilot_flies_can_then_be_handed_over(policy):
    """Found armed on the ground (not ours), then taken off by the pilot: in the air the usual
    hand-over holds (OFFBOARD selected by the operator: the controller flies on)."""
    ctl, link = _controller(policy, arm=True)
    _put(ctl, link, 25.0, 25.0, 0.0, LANDED, True, PX4_POSCTL)
    ctl.take_control()
    ctl.step()
    _put(ctl, link, 25.0, 25.0, 8.0, IN_AIR, True, PX4_POSCTL, 101.0)
    ctl.step()
    assert ctl.phase == Phase.WAIT_HANDOVER and link.sent_global  # the hold streams in the air
    _put(ctl, link, 25.0, 25.0, 8.0, IN_AIR, True, PX4_OFFBOARD, 102.0)
    ctl.step()
    assert ctl.phase == Phase.TO_START and link.mode_commands() == []


def test_baro_drift_on_the_ground_is_not_airborne_where_the_landed_state_comes():
    s = VehicleState(sysid=1)
    s.geodetic = (47.4, 8.5, 400.8, 0.8)  # 0.8 m "above home" on the ground
    assert s.in_air()  # no EXTENDED_SYS_STATE yet: the altitude is all there is
    s.landed_state = LANDED
    assert not s.in_air()
    s.landed_state = IN_AIR
    s.geodetic = (47.4, 8.5, 400.2, 0.2)
    assert s.in_air()


def test_a_signal_while_the_autopilot_arms_disarms_on_the_ground_without_a_take_off(policy):
    ctl, link = _controller(policy, arm=True)
    _put(ctl, link, 25.0, 25.0, 0.0, LANDED, False, 0)

    def signal_now():
        ctl.stop_requested = "SIGTERM"
    link.on_arm = signal_now
    ctl.take_control()
    assert link.commands == ["arm", "disarm"] and not link.state.armed and ctl.phase == Phase.DONE


@pytest.mark.parametrize("flavour, rtl", [("px4", PX4_RTL), ("ardupilot", APM_RTL)])
def test_resume_after_a_failsafe_never_overrides_the_failsafe_mode(policy, flavour, rtl):
    """on_recovery resume: the link is back and the vehicle flies the RTL the controller asked
    for as its failsafe: it is not taken out of RTL; it waits for the operator's OFFBOARD/GUIDED."""
    ctl, link = _controller(policy, flavour=flavour, on_recovery="resume")
    _put(ctl, link, 30.0, 30.0, 10.0, IN_AIR, True, rtl)
    ctl.phase, ctl.link_lost = Phase.FAILSAFE, True
    ctl.step()  # heartbeat back: "resumed"
    assert ctl.failsafe.events["resumed"] == 1
    for _ in range(5):
        ctl.step()
    assert ctl.phase == Phase.WAIT_HANDOVER and link.mode_commands() == []


def test_an_exception_while_waiting_for_the_operator_commands_nothing(policy):
    ctl, link = _controller(policy)
    _put(ctl, link, 30.0, 30.0, 10.0, IN_AIR, True, PX4_POSCTL)
    ctl.setup = lambda: ctl.take_control()  # connected

    def broken(timeout_s):
        raise RuntimeError("a bug")
    link.poll = broken
    with pytest.raises(RuntimeError, match="a bug"):
        ctl.run()
    assert link.mode_commands() == []  # no RTL for a vehicle that is the pilot's
