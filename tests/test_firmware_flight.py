"""``mav-sat fly`` on real PX4 SIH and real ArduCopter: a whole flight, and the safe behaviours.

One autopilot per firmware for the whole module (booting ArduCopter to a usable EKF takes ~40 s),
with sysid 1 (both stacks' default, the controller's agent 0) on a test instance number; every test
leaves it landed and disarmed. The controller runs as a child process in the autopilot's network
namespace, exactly as a user starts it; a test's ground station (sysid 245) on the autopilot's
other link records what the autopilot itself reports, and plays the pilot (mode changes, LAND).
"""

from __future__ import annotations

import json
import os
import signal
import time

import pytest
from firmware_fixtures import PX4_SPEEDUP, _start, connect
from firmware_flight import (
    APM_GUIDED,
    APM_LOITER,
    MAV_TYPE_ONBOARD_CONTROLLER,
    PX4_OFFBOARD,
    Fly,
    Gcs,
    Relay,
    area_xy,
    checked_params,
)

from mav_sat.policy import load_policy

pytestmark = pytest.mark.firmware

POLICY = "policies/n4_d.npz"
SCENARIO = load_policy(os.path.join(os.path.dirname(__file__), "..", POLICY)).scenario
ALTITUDE_M = 10.0
#: What fails on real firmware today, per (test, firmware): strict xfail, so the lead sees when it is
#: fixed (fw-ctrl's controller work of issue 11). Each reason is what the last run showed.
KNOWN_GAPS: dict[tuple[str, str], str] = {}
#: Failing in some runs only: not strict (a strict xfail would make CI flaky), to be fixed, not kept.
FLAKY_GAPS: dict[tuple[str, str], str] = {}


@pytest.fixture(autouse=True)
def _known_gap(request):
    kind = request.node.callspec.params.get("firmware") if hasattr(request.node, "callspec") else None
    key = (request.node.originalname, kind)
    if key in KNOWN_GAPS:
        request.applymarker(pytest.mark.xfail(strict=True, reason=f"{kind}: {KNOWN_GAPS[key]}"))
    elif key in FLAKY_GAPS:
        request.applymarker(pytest.mark.xfail(strict=False, reason=f"{kind}: {FLAKY_GAPS[key]}"))


def _speedup(kind):
    return float(os.environ.get("MAV_SAT_PX4_SPEEDUP" if kind == "px4-sih" else "MAV_SAT_ARDUCOPTER_SPEEDUP",
                                PX4_SPEEDUP))


#: The shared ArduCopter's tests run in one pytest-xdist worker (make test-slow), one after another.
@pytest.fixture(scope="module",
                params=["px4-sih", pytest.param("arducopter", marks=pytest.mark.xdist_group("flight-arducopter"))])
def firmware(request):
    """``(kind, shared instance)``: one ArduCopter for the module (~40 s to a usable EKF); PX4 boots
    in seconds, so each test gets a fresh one (``autopilot``)."""
    if request.param == "px4-sih":
        yield request.param, None
        return
    for inst in _start(request.param, _speedup(request.param), sysid_override=1,
                       params=checked_params(request.param, ALTITUDE_M)):
        connect(inst).close()  # ArduCopter boots on (and opens SERIAL1) once SERIAL0 has had a client
        yield request.param, inst


@pytest.fixture
def autopilot(firmware):
    kind, shared = firmware
    if shared is not None:
        yield shared
        return
    for inst in _start(kind, _speedup(kind), sysid_override=1, params=checked_params(kind, ALTITUDE_M)):
        _wait_ready(inst)
        yield inst


@pytest.fixture
def fresh_px4():
    """A PX4 SIH that has just booted (not waited for: it refuses arming for a while)."""
    yield from _start("px4-sih", _speedup("px4-sih"), sysid_override=1, params=checked_params("px4-sih", ALTITUDE_M))


def _wait_ready(inst, timeout_s=60.0):
    """Wait, as a pilot would, until PX4 says it is ready (HEARTBEAT system_status STANDBY) and has
    a global position (the controller started earlier has its arming refused, MAV_RESULT 1, and
    asks again: test_arming_right_after_boot_is_asked_again_until_px4_is_ready)."""
    conn = connect(inst, url=inst.gcs_url, timeout_s=timeout_s)
    try:
        deadline = time.monotonic() + timeout_s
        standby = position = False
        while not (standby and position) and time.monotonic() < deadline:
            m = conn.recv_match(type=["HEARTBEAT", "GLOBAL_POSITION_INT"], blocking=True, timeout=0.5)
            if m is None or m.get_srcSystem() != inst.sysid:
                continue
            if m.get_type() == "HEARTBEAT":
                standby = standby or (m.get_srcComponent() == 1 and m.system_status == 3)
            else:
                position = position or (m.lat != 0 or m.lon != 0)
    finally:
        conn.close()


@pytest.fixture
def gcs(autopilot):
    g = Gcs(autopilot)
    yield g
    g.land_and_wait_disarmed()  # the next test finds it on the ground
    g.close()


@pytest.fixture
def start_fly(autopilot, gcs):
    """``start_fly(*args)`` starts ``mav-sat fly``; every one still running is stopped by PID afterwards."""
    started = []

    def start(*args):
        started.append(Fly(autopilot, *args))
        return started[-1]

    yield start
    for f in started:
        f.stop()


def fly_args(url, steps=30, *extra, go=True):
    """The flight's command line; ``go``: with the operator's go (``--arm``), as a flight needs."""
    return ["--policy", POLICY, "--agent", "0", "--autopilot", url, "--swarm", "none", "--ranging", "none",
            "--start", "now", "--steps", str(steps), "--altitude-m", str(ALTITUDE_M), "--json",
            *(["--arm"] if go else []), *extra]


def airborne(s):
    return s.armed() and bool(s.positions) and s.positions[-1][3] > ALTITUDE_M - 1.0


def offboard(kind, mode):
    return mode == (PX4_OFFBOARD if kind == "px4-sih" else APM_GUIDED)


def test_fly_30_decisions_then_sigterm_in_the_return_lands_disarmed_inside_the_area_with_a_1hz_heartbeat(
        autopilot, gcs, start_fly):
    """A whole flight, and SIGTERM once it is returning (a systemd stop then): it still lands, exit 0,
    armed once. (A return left alone is flown to the end by test_firmware_flightlog and
    test_firmware_mission, exit 0.)"""
    fly = start_fly(*fly_args(autopilot.companion_url))
    assert fly.wait_said("returning", 200.0), f"never returned:\n{fly.tail()}"  # takeoff <= 60 s, 30 decisions
    fly.signal(signal.SIGTERM)
    code = fly.wait(90.0)  # the return and landing
    assert code == 0, f"not a clean exit (0) after SIGTERM in the return, got {code}:\n{fly.tail()}"
    summary = json.loads(fly.stdout.strip().splitlines()[-1])
    assert summary["steps_flown"] == 30
    assert gcs.wait(lambda s: not s.armed() and s.landed_state == 1, 60.0), "not landed and disarmed at the end"
    assert len(gcs.seen.arm_events()) == 1
    s = gcs.seen
    assert s.home is not None and len(s.positions) > 100
    outside = [(x, y) for _, lat, lon, _ in s.positions
               for x, y in [area_xy(s, lat, lon, SCENARIO.agent_start_m)]
               if not (0 <= x <= SCENARIO.area_x_m and 0 <= y <= SCENARIO.area_y_m)]
    assert not outside, f"{len(outside)} reported positions outside the area, e.g. {outside[:3]}"
    hbs = [t for t, _, typ, _ in s.companion_heartbeats if typ == MAV_TYPE_ONBOARD_CONTROLLER]
    assert len(hbs) >= 20, "the companion's ONBOARD_CONTROLLER HEARTBEAT did not reach the ground station"
    rate = (len(hbs) - 1) / (hbs[-1] - hbs[0])
    assert 0.7 <= rate <= 1.5, f"companion HEARTBEAT at {rate:.2f} Hz, expected 1 Hz"


def test_a_mode_change_by_the_pilot_stops_the_controller_without_rearming(autopilot, gcs, start_fly):
    fly = start_fly(*fly_args(autopilot.companion_url))
    assert gcs.wait(airborne, 120.0, fly), f"never airborne:\n{fly.tail()}"
    time.sleep(5.0)  # into the episode
    gcs.set_mode(4, 3, APM_LOITER)  # PX4 HOLD (AUTO_LOITER); ArduCopter LOITER
    t_change = time.monotonic()
    code = fly.wait(30.0)
    assert code not in (0, None), f"controller should exit non-zero after the mode change, got {code}:\n{fly.tail()}"
    assert any("mode" in ln.lower() for ln in fly.lines), "the controller did not say why it stopped"
    gcs.wait(lambda s: False, 5.0)
    later = [m for t, _, m in gcs.seen.heartbeats if t > t_change + 2.0]
    assert later and not any(offboard(autopilot.kind, m) for m in later), "the controller took the vehicle back"
    assert len(gcs.seen.arm_events()) == 1, "re-armed after the pilot took over"


def test_a_heartbeat_loss_failsafe_that_recovers_never_rearms_a_landed_vehicle(autopilot, gcs, start_fly):
    relay = Relay(autopilot, 24600)
    try:
        fly = start_fly(*fly_args(relay.url))
        assert gcs.wait(airborne, 120.0, fly), f"never airborne:\n{fly.tail()}"
        time.sleep(4.0)
        relay.cut()  # the companion link is lost both ways
        time.sleep(4.0)  # the controller holds, then commands its failsafe (which cannot arrive)
        assert gcs.land_and_wait_disarmed(90.0), "the pilot's LAND did not land and disarm the vehicle"
        arms = len(gcs.seen.arm_events())
        relay.mend()
        t_mend = time.monotonic()
        code = fly.wait(30.0)
        assert code == 4, f"expected exit 4 (link lost, vehicle left to its failsafe), got {code}:\n{fly.tail()}"
        summary = json.loads(fly.stdout.strip().splitlines()[-1])
        events = summary["failsafe_events"]
        assert events.get("heartbeat_lost", 0) >= 1, f"the loss was never noticed: {events}"
        assert events.get("failsafe_rtl", 0) + events.get("failsafe_land", 0) >= 1, f"no failsafe commanded: {events}"
        gcs.wait(lambda s: False, max(0.0, t_mend + 10.0 - time.monotonic()))
        assert len(gcs.seen.arm_events()) == arms and not gcs.seen.armed(), "re-armed a landed vehicle"
    finally:
        relay.close()


def test_sigterm_while_connecting_is_honoured_at_once(autopilot, start_fly):
    """The wait for a HEARTBEAT may last an hour, so an exit within the hang bound is the
    signal's doing (no duration asserted); the signal goes once the controller says it is
    connecting (its handler is installed by then), not after a fixed sleep."""
    fly = start_fly(*fly_args("udpin:0.0.0.0:24700", 30, "--connect-timeout-s", "3600"))  # nothing sends there
    assert fly.wait_said("connecting to the autopilot", 180.0), f"never started connecting:\n{fly.tail()}"
    assert fly.proc.poll() is None, f"exited before the signal:\n{fly.tail()}"
    fly.signal(signal.SIGTERM)
    code = fly.wait(120.0)  # a hang bound, far below the wait's hour
    assert code == 0, f"not a clean exit after SIGTERM while connecting (code {code}):\n{fly.tail()}"
    assert any("while connecting" in ln for ln in fly.lines), fly.tail()


def test_sigterm_during_takeoff_lands_without_finishing_the_climb(autopilot, gcs, start_fly):
    fly = start_fly(*fly_args(autopilot.companion_url))
    assert gcs.wait(lambda s: s.armed() and bool(s.positions) and 1.0 < s.positions[-1][3] < 5.0, 120.0, fly), \
        f"never saw the climb:\n{fly.tail()}"
    t_sig = time.monotonic()
    fly.signal(signal.SIGTERM)
    code = fly.wait(90.0)
    assert code == 0, f"not a clean exit (0) within 90 s of SIGTERM, got {code}:\n{fly.tail()}"
    assert gcs.wait(lambda s: not s.armed(), 30.0), "not disarmed after the SIGTERM landing"
    top = max(alt for t, _, _, alt in gcs.seen.positions if t > t_sig + 2.0)
    assert top < ALTITUDE_M - 1.0, f"climbed on to {top:.1f} m after SIGTERM"


def test_arming_right_after_boot_is_asked_again_until_px4_is_ready(fresh_px4):
    """PX4 refuses arming (MAV_RESULT 1) for a while after boot: the controller, started at
    once, asks again (bounded, arm_retry_s) instead of giving up, then flies its steps."""
    gcs = Gcs(fresh_px4)
    fly = Fly(fresh_px4, *fly_args(fresh_px4.companion_url, 3))
    try:
        code = fly.wait(200.0)
        assert code == 0, f"mav-sat fly exited {code}:\n{fly.tail()}"
        summary = json.loads(fly.stdout.strip().splitlines()[-1])
        assert summary["steps_flown"] == 3
        assert summary["arm_refusals"] >= 1, f"arming was never refused, so nothing was asked again: {summary}"
        assert gcs.wait(lambda s: not s.armed() and s.landed_state == 1, 60.0), "not landed and disarmed"
    finally:
        fly.stop()
        gcs.land_and_wait_disarmed()
        gcs.close()


#: The pilot's mode of the override tests: PX4 HOLD (AUTO_LOITER); ArduCopter BRAKE (17), which
#: holds position and altitude by itself (its LOITER follows the sticks, and SITL's throttle
#: input is low: it would land, and there would be nothing airborne left to hand back).
APM_BRAKE = 17


def test_without_a_go_it_stays_connected_60_s_and_never_arms(autopilot, gcs, start_fly):
    """No --arm, no team command: the controller connects, places the area, says it waits for
    the go, and for 60 s (wall) the autopilot, as an independent ground station hears it, is
    never armed while the companion's HEARTBEAT keeps coming; SIGTERM then ends it with 0."""
    fly = start_fly(*fly_args(autopilot.companion_url, go=False))
    assert fly.wait_said("waiting for the go", 180.0), f"never waited for the go:\n{fly.tail()}"
    t0 = time.monotonic()
    gcs.wait(lambda s: False, 60.0)
    t1 = time.monotonic()
    s = gcs.seen
    window = [armed for t, armed, _ in s.heartbeats if t0 <= t <= t1]
    assert len(window) >= 50, f"only {len(window)} autopilot HEARTBEATs in the 60 s"
    assert not any(armed for _, armed, _ in s.heartbeats), "the autopilot was armed without a go"
    companion = [t for t, _, typ, _ in s.companion_heartbeats if typ == MAV_TYPE_ONBOARD_CONTROLLER and t0 <= t <= t1]
    assert len(companion) >= 40, f"the companion's HEARTBEAT: {len(companion)} in 60 s (not connected?)"
    assert fly.proc.poll() is None, f"exited while waiting:\n{fly.tail()}"
    fly.signal(signal.SIGTERM)
    code = fly.wait(60.0)
    assert code == 0, f"exit {code} after SIGTERM while waiting:\n{fly.tail()}"
    summary = json.loads(fly.stdout.strip().splitlines()[-1])
    assert summary["armed_by"] == "" and summary["waited_for_go_s"] >= 60.0, summary
    print(f"\n{autopilot.kind}: waited for the go {summary['waited_for_go_s']:.1f} s, {len(window)} autopilot "
          f"HEARTBEATs in the 60 s window, all disarmed; companion HEARTBEATs {len(companion)}")


def test_a_pilots_override_then_the_same_command_again_keeps_the_pilots_mode(autopilot, gcs, start_fly):
    """fly --arm flies; the pilot switches the vehicle to HOLD (PX4) / BRAKE (ArduCopter): exit 3.
    The same command started again (as systemd would) finds it airborne in the pilot's mode: for
    25 s it stays in that mode, armed once only, never re-commanded; the operator then selects
    OFFBOARD / GUIDED and the controller flies on until SIGTERM lands it."""
    args = fly_args(autopilot.companion_url)
    fly = start_fly(*args)
    assert gcs.wait(airborne, 120.0, fly), f"never airborne:\n{fly.tail()}"
    time.sleep(5.0)
    gcs.set_mode(4, 3, APM_BRAKE)  # the pilot's mode
    code = fly.wait(30.0)
    assert code == 3, f"expected exit 3 after the pilot's mode change, got {code}:\n{fly.tail()}"
    assert gcs.wait(lambda s: not offboard(autopilot.kind, s.mode()), 10.0)
    pilot_mode = gcs.seen.mode()
    again = start_fly(*args)  # the same command
    assert again.wait_said("waiting for the operator to switch it to", 180.0), f"did not wait:\n{again.tail()}"
    t0 = time.monotonic()
    gcs.wait(lambda s: False, 25.0)
    later = [(armed, mode) for t, armed, mode in gcs.seen.heartbeats if t > t0]
    assert len(later) >= 20 and all(a and m == pilot_mode for a, m in later), \
        f"left the pilot's mode {pilot_mode} or disarmed: {sorted(set(later))}"
    assert len(gcs.seen.arm_events()) == 1, "re-armed"
    assert again.proc.poll() is None, f"exited while waiting:\n{again.tail()}"
    gcs.set_mode(6, 0, APM_GUIDED)  # the operator hands it back
    assert again.wait_said("handed over by the operator", 30.0), f"not continued:\n{again.tail()}"
    assert gcs.wait(lambda s: offboard(autopilot.kind, s.mode()), 10.0)
    time.sleep(3.0)
    again.signal(signal.SIGTERM)
    code = again.wait(150.0)
    assert code == 0, f"exit {code} after SIGTERM:\n{again.tail()}"
    assert gcs.wait(lambda s: not s.armed(), 60.0), "not landed and disarmed after SIGTERM"
    assert len(gcs.seen.arm_events()) == 1
    summary = json.loads(again.stdout.strip().splitlines()[-1])
    assert summary["handovers"] == 1 and summary["armed_by"] == "", summary
    print(f"\n{autopilot.kind}: after the restart 25 s in the pilot's mode {pilot_mode}: {len(later)} HEARTBEATs, "
          f"all armed in that mode, arm events {len(gcs.seen.arm_events())}; waited for the operator "
          f"{summary['waited_for_operator_s']:.1f} s")


def test_a_restart_that_finds_the_vehicle_armed_on_the_ground_never_takes_it(autopilot, gcs, start_fly):
    """Issue 22: a restarted ``fly --arm`` that finds its vehicle armed but landed (here the pilot
    armed it on the ground: what a restart sees in the seconds between an RTL's touchdown and the
    autopilot's own disarm) once took the arming path and sent NAV_TAKEOFF. Now it waits, sends
    nothing, and when the autopilot disarms the vehicle by itself (PX4: COM_DISARM_PRFLT, 10 s by
    default, armed without a take-off; ArduCopter: DISARM_DELAY, 10 s, landed with the throttle
    low) it exits 3, the vehicle never airborne and armed once (the pilot's). The controller is
    started on a cut relay and the link mended once the pilot has armed, so that it connects
    within the autopilot's disarm delay on a loaded host (its start-up takes seconds). ArduCopter
    refuses arming while its GCS failsafe is on ("Arm: GCS failsafe on": no HEARTBEAT from
    SYSID_MYGCS, the companion's system, for FS_GCS_TIMEOUT), so meanwhile the test's ground
    station plays the companion's HEARTBEAT, as a companion running before the restart did."""
    relay = Relay(autopilot, 24800)
    try:
        relay.cut()
        if autopilot.kind == "arducopter":
            gcs.companion_of = autopilot.sysid
        fly = start_fly(*fly_args(relay.url))
        assert fly.wait_said("connecting to the autopilot", 180.0), f"never started:\n{fly.tail()}"
        gcs.set_mode(4, 3, APM_LOITER)  # PX4 HOLD, ArduCopter LOITER: modes the pilot arms in
        deadline = time.monotonic() + 60.0
        while not gcs.seen.armed() and time.monotonic() < deadline:  # refused for a moment after a landing
            gcs.arm()
            gcs.wait(lambda s: s.armed(), 3.0)
        assert gcs.seen.armed(), f"the pilot could not arm it: {gcs.seen.texts[-5:]}"
        t_armed = time.monotonic()
        relay.mend()
        said = fly.wait_said("is armed on the ground in", 30.0)
        gcs.companion_of = 0  # the controller's own HEARTBEAT from now on
        code = fly.wait(60.0)
        t_end = time.monotonic()
        assert said, f"did not say it waits (the disarm came first?):\n{fly.tail()}"
        assert code == 3, f"expected exit 3 (left on the ground), got {code}:\n{fly.tail()}"
        assert any("left on the ground, never re-armed" in ln for ln in fly.lines), fly.tail()
        top = max((alt for t, _, _, alt in gcs.seen.positions if t > t_armed), default=0.0)
        assert top < 1.0, f"it climbed to {top:.1f} m"
        assert len(gcs.seen.arm_events()) == 1 and not gcs.seen.armed(), "armed again"
        t_disarm = next(t for t, armed, _ in gcs.seen.heartbeats if t > t_armed and not armed)
        print(f"\n{autopilot.kind}: armed on the ground by the pilot; the restarted controller waited and sent "
              f"nothing; the autopilot disarmed it {t_disarm - t_armed:.1f} s after the arming; controller exit 3 "
              f"{t_end - t_armed:.1f} s after it; highest altitude {top:.2f} m, arm events "
              f"{len(gcs.seen.arm_events())}")
    finally:
        relay.close()
