"""Integration: real processes on loopback. The sitl and one ``mav-sat fly`` process per
vehicle, through the mission runner (or by hand for the failsafe), on a fresh block of UDP
ports each, every wait bounded, every process stopped by its own PID.

Kept short (one or two episodes, speed-up 2.5-10) so the whole file runs in a few minutes; the
20-episode 95 % / 85 % checks are ``tools/mission_check.py``.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from mav_sat._util.udp_ports import udp_port_bound, wait_udp_bound
from mav_sat.experiments.harness.mission import Faults, MissionConfig, run_mission
from mav_sat.policy import Policy, load_policy, save_policy
from mav_sat.sitl.testing import MavClient, SitlProcess, port_block

ROOT = Path(__file__).resolve().parent.parent
N4 = str(ROOT / "policies" / "n4_d.npz")
N2 = str(ROOT / "policies" / "n2_d.npz")

pytestmark = [pytest.mark.integration, pytest.mark.timeout(600)]  # a hang guard; a busy host is slow


@pytest.fixture(scope="module")
def n1_policy(tmp_path_factory) -> str:
    """A one-agent team: agent 0's weights of the shipped N=4 D policy (a valid policy file)."""
    p = load_policy(N4)
    one = Policy(scenario=p.scenario.replace(n_agents=1), coder_config=p.coder_config,
                 weights=np.ascontiguousarray(p.weights[:1]), reward=p.reward,
                 empty_distance_m=p.empty_distance_m, train_config=p.train_config, seed=p.seed,
                 commit=p.commit, evaluation={}, extra={"derived_from": "n4_d.npz agent 0"})
    path = tmp_path_factory.mktemp("policy") / "n1.npz"
    save_policy(one, path)
    return str(path)


def _mission(tmp_path, **kw) -> dict:
    for attempt in range(3):  # another process may grab a port of the block between check and bind
        ports = port_block(first=31000)
        cfg = MissionConfig(port_base=ports.offboard_base, workdir=str(tmp_path / f"mission{attempt}"), **kw)
        try:
            return run_mission(cfg)
        except RuntimeError as exc:
            if "exited at once" not in str(exc) or attempt == 2:
                raise
    raise AssertionError("unreachable")


def _check_flown(res: dict) -> None:
    assert res["episodes_flown"] == res["episodes"], res
    # the sitl's truth, not the controllers' word: no vehicle left the area, no handler raised
    assert res["outside_area_samples"] == 0, (res["outside_area_samples_per_vehicle"], res["outside_area_max_m"])
    assert res["handler_exceptions"] == 0, res["workdir"]
    assert res["setpoints_outside_fence"] == 0
    assert not res["sitl_rejected"].get("setpoint_absurd"), res["sitl_rejected"]
    for c in res["controllers"]:
        assert c is not None and c["setpoints_outside_fence"] == 0 and c["steps_flown"] > 0, c


@pytest.fixture(scope="module")
def signed_one_vehicle(tmp_path_factory, n1_policy) -> dict:
    """One signed one-vehicle mission (the sitl and the controller keyed alike), shared by the tests
    that read it: the exact counts of a one-vehicle flight and the signed mission's flight. At x2.5,
    not x10, so that a busy host's stall of the controller's process is 4 times less simulated time
    (x10 failed once under load: 23 of 30 decisions)."""
    tmp = tmp_path_factory.mktemp("signed_one_vehicle")
    key = tmp / "key.hex"
    key.write_text(bytes(range(32)).hex())
    return _mission(tmp, vehicles=1, policy=n1_policy, episodes=1, seed=3, speedup=2.5, signing_key=str(key))


@pytest.mark.slow
def test_one_vehicle_px4_pymavlink(signed_one_vehicle):
    res = signed_one_vehicle
    _check_flown(res)
    c = res["controllers"][0]
    assert c["flavour"] == "px4" and c["steps_flown"] == 30 and c["stopped_by"] == "done"


@pytest.mark.slow
def test_four_vehicles_px4_pymavlink_match_the_simulator(tmp_path):
    # the one test here that asserts F: at x2.5 a decision's 100 ms (simulated) wait for the peers'
    # reports is 40 ms of wall time, twice the x5 margin against a busy host's scheduling delays
    res = _mission(tmp_path, vehicles=4, policy=N4, episodes=2, seed=11, speedup=2.5)
    _check_flown(res)
    assert res["ratio"] >= 0.8, res["per_episode"]  # 2 episodes; the 95 % check is tools/mission_check.py
    # the sitl's truth: at the start the team waits in its slots, the horizontal separation apart
    # (the plan keeps 1.5 m; the truth is held to it less a tracking margin of 0.5 m, as in test_demo)
    assert res["min_horizontal_by_state_m"]["scheduled"] >= 1.0, res["min_horizontal_by_state_m"]


@pytest.mark.slow
def test_two_vehicles_ardupilot_pymavlink_search_only_with_an_explicit_area_origin(tmp_path):
    """ArduPilot persona; ``--ranging none`` (an autopilot without the simulated sensor) and
    ``--area-origin`` at the sitl's own origin (geodetic placement instead of home = start)."""
    res = _mission(tmp_path, vehicles=2, policy=N2, episodes=1, seed=5, speedup=2.5, autopilot="ardupilot",
                   extra_fly_args=("--ranging", "none", "--area-origin", "47.397742,8.545594,488.0"))
    _check_flown(res)
    for c in res["controllers"]:
        assert c["flavour"] == "ardupilot" and c["tracker_births"] == 0 and c["resnaps"] == 0


@pytest.mark.slow
def test_two_vehicles_px4_mavsdk(tmp_path):
    pytest.importorskip("mavsdk")
    res = _mission(tmp_path, vehicles=2, policy=N2, episodes=1, seed=5, speedup=10.0, backend="mavsdk")
    _check_flown(res)
    assert all(c["backend"] == "mavsdk" for c in res["controllers"])


@pytest.mark.slow
def test_faults_noise_loss_delay(tmp_path):
    res = _mission(tmp_path, vehicles=2, policy=N2, episodes=1, seed=5, speedup=5.0,
                   faults=Faults(noise_m=0.5, loss=0.2, delay_ms=100.0))
    _check_flown(res)


@pytest.mark.slow
def test_killed_controller_restarts_and_rejoins(tmp_path):
    # speed-up 1: the killed vehicle's own failsafe (offboard loss, then Return) acts within a few
    # simulated seconds; at 5 those were less wall time than a restart takes on a loaded host, and
    # the restarted controller never came to wait for the hand-over (failed at load 7-10)
    res = _mission(tmp_path, vehicles=2, policy=N2, episodes=2, seed=5, speedup=1.0, faults=Faults(kill=(1, 0)))
    assert res["restarted"] and res["restarted"][0]["agent"] == 1
    # the restarted controller never takes its airborne vehicle back by itself: either the runner,
    # as the operator, switched it back to OFFBOARD once the controller waited for that, or (a restart
    # slower than the vehicle's own failsafe, on a loaded host) it found the vehicle landed and
    # disarmed and armed it on the runner's go; never anything else
    log = next(tmp_path.rglob("fly1.log")).read_text(errors="replace")
    restarted_part = log[log.rindex("connecting to the autopilot"):]
    assert res["restarted"][0]["handed_back"] or (
        "phase connecting -> arming: the go (fly --arm)" in restarted_part
        and "waiting for the operator" not in restarted_part), (res["restarted"], restarted_part[:3000])
    _check_flown(res)  # the other one kept flying, the restarted one finished the mission
    again = res["controllers"][1]
    assert again["steps_flown"] > 0 and 1 in again["episodes_flown"]


@pytest.mark.slow
def test_signed_mission_flies_and_a_wrong_key_refuses_to_arm(tmp_path, n1_policy, signed_one_vehicle):
    _check_flown(signed_one_vehicle)  # the sitl serves only frames signed with its key
    key = tmp_path / "key.hex"
    key.write_text(bytes(range(32)).hex())
    wrong = tmp_path / "wrong.hex"
    wrong.write_text(bytes(range(1, 33)).hex())
    res = _mission(tmp_path / "w", vehicles=1, policy=n1_policy, episodes=1, seed=3, speedup=10.0,
                   signing_key=str(key), controller_signing_key=str(wrong),
                   extra_fly_args=("--connect-timeout-s", "4"))
    assert res["episodes_flown"] == 0
    assert "no HEARTBEAT" in res["controllers"][0]["error"]
    assert res["sitl_vehicles"][0]["armed"] is False and res["sitl_vehicles"][0]["accepted_setpoints"] == 0


@pytest.mark.slow
def test_heartbeat_loss_holds_then_rtl(tmp_path, n1_policy):
    """The autopilot stops sending HEARTBEAT (sitl fault): hold, then RTL within the delay."""
    # The controller starts first and the sitl once it listens: the heartbeat stops 120 simulated
    # seconds (12 s of wall time) after the sitl starts, however slowly the controller's process
    # starts on a busy host; enough episodes that the vehicle is still flying then.
    p = port_block(first=33000)
    err = open(tmp_path / "fly.log", "w")
    fly = subprocess.Popen([sys.executable, "-m", "mav_sat.cli", "-v", "fly", "--arm", "--policy", n1_policy,
                            "--offboard-port-base", str(p.offboard_base), "--swarm-port-base", str(p.swarm_base),
                            "--failsafe", "rtl", "--failsafe-delay-s", "2", "--connect-timeout-s", "120", "--json"],
                           cwd=ROOT, stdout=subprocess.PIPE, stderr=err, text=True)
    gcs = MavClient(p.gcs)  # the sitl's telemetry to a ground station
    sitl = None
    try:
        listening = wait_udp_bound(p.offboard_base, 120, give_up=lambda: fly.poll() is not None)
        assert listening or udp_port_bound(p.offboard_base) is None, (tmp_path / "fly.log").read_text()[-2000:]
        sitl = SitlProcess(["--vehicles", "1", "--speedup", "10", "--episodes", "30", "--seed", "3",
                            "--kill-heartbeat", "0@120",
                            # the fault under test is the heartbeat's: a controller starved for a
                            # second of wall time on a busy host must not trip offboard loss first
                            "--setpoint-timeout-s", "5"], ports=p, log_path=tmp_path / "sitl.log")
        deadline = time.monotonic() + 90
        text = ""
        while time.monotonic() < deadline and "failsafe_rtl" not in text:
            time.sleep(0.5)
            text = (tmp_path / "fly.log").read_text()
        assert "heartbeat_lost" in text and "failsafe_rtl" in text, text[-2000:]
        assert text.index("heartbeat_lost") < text.index("failsafe_rtl")
        # the autopilot flies the RTL, however long the command took on this host: after the climb
        # and the way home it lands (MAV_LANDED_STATE_LANDING; the HEARTBEAT, with the mode, is the
        # stream the fault stopped). A bounded wait on that, not a fixed sleep.
        gcs.drain()
        gcs.wait("EXTENDED_SYS_STATE", lambda m: m.landed_state == 4, 60, sysid=1)
    finally:
        gcs.close()
        if fly.poll() is None:
            os.kill(fly.pid, signal.SIGTERM)
        try:
            out, _ = fly.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            os.kill(fly.pid, signal.SIGKILL)
            out, _ = fly.communicate(timeout=5)
        err.close()
        code, summary = sitl.stop() if sitl is not None else (None, "")
    s = json.loads([ln for ln in out.splitlines() if ln.startswith("{")][-1])
    assert s["failsafe_events"].get("failsafe_rtl") == 1
    veh = json.loads(summary)["vehicles"][0]
    # still landing, or (a slow host) down, disarmed and back in HOLD as PX4 does after an RTL
    assert veh["mode"] in ("RTL", "LAND") or (veh["mode"] == "HOLD" and not veh["armed"]), veh


def _fly_alone(tmp_path, policy: str, extra: list[str], until: str | None, timeout_s: float = 90.0):
    """One sitl vehicle and one ``mav-sat fly`` process; SIGTERM it once ``until`` is logged.
    The sitl has far more episodes than the flight can finish while a busy host keeps this
    test from sending the signal: the flight ends by the signal (or ``--steps``), never by
    running out of episodes."""
    sitl = SitlProcess(["--vehicles", "1", "--speedup", "10", "--episodes", "100", "--seed", "3"],
                       ports=port_block(first=35000), log_path=tmp_path / "sitl.log")
    p = sitl.ports
    log_path = tmp_path / "fly.log"
    err = open(log_path, "w")
    fly = subprocess.Popen([sys.executable, "-m", "mav_sat.cli", "-v", "fly", "--arm", "--policy", policy,
                            "--offboard-port-base", str(p.offboard_base), "--swarm-port-base", str(p.swarm_base),
                            "--json", *extra], cwd=ROOT, stdout=subprocess.PIPE, stderr=err, text=True)
    try:
        deadline = time.monotonic() + timeout_s
        while until is not None and time.monotonic() < deadline and until not in log_path.read_text():
            time.sleep(0.2)
        if until is not None:
            assert until in log_path.read_text()
            os.kill(fly.pid, signal.SIGTERM)
        out, _ = fly.communicate(timeout=timeout_s)
    finally:
        if fly.poll() is None:
            os.kill(fly.pid, signal.SIGKILL)
            fly.communicate(timeout=5)
        err.close()
        code, summary = sitl.stop()
    return fly.returncode, json.loads([ln for ln in out.splitlines() if ln.startswith("{")][-1]), \
        json.loads(summary)["vehicles"][0]


@pytest.mark.slow
def test_steps_limit_then_return_and_land(tmp_path, n1_policy):
    code, s, veh = _fly_alone(tmp_path, n1_policy, ["--steps", "5"], until=None)
    assert code == 0 and s["steps_flown"] == 5 and s["stopped_by"] == ""
    assert veh["armed"] is False  # landed: the autopilot disarmed after the touchdown


@pytest.mark.slow
def test_sigterm_returns_and_lands(tmp_path, n1_policy):
    code, s, veh = _fly_alone(tmp_path, n1_policy, [], until="episode 0: start")
    assert code == 0 and s["stopped_by"] == "SIGTERM"
    assert veh["armed"] is False  # landed: the autopilot disarmed after the touchdown


def test_the_mission_runner_knows_the_sitls_area_origin():
    """The runner gives a team's controllers the sitl's --area-origin without importing sitl."""
    from mav_sat.experiments.harness.mission import SITL_AREA_ORIGIN
    from mav_sat.sitl.config import SitlConfig

    assert SITL_AREA_ORIGIN == SitlConfig().area_origin


@pytest.mark.slow
@pytest.mark.parametrize("persona, mode", [("px4", (3, 0)), ("ardupilot", (5, 0))])  # POSCTL, LOITER
def test_uncommanded_mode_change_stops_the_controller_without_landing(tmp_path, n1_policy, persona, mode):
    """Issue 11, mismatch 7: a ground station switches the vehicle to POSCTL (PX4) / LOITER
    (ArduCopter) mid-episode: the controller says so, sends nothing more and exits 3; the
    vehicle stays armed and airborne in the pilot's mode. (100 episodes: the team cannot run
    out of them before the mode change, however late a busy host lets this test send it.)"""
    sitl = SitlProcess(["--vehicles", "1", "--persona", persona, "--speedup", "5", "--episodes", "100",
                        "--seed", "3"], ports=port_block(first=37000), log_path=tmp_path / "sitl.log")
    p = sitl.ports
    log_path = tmp_path / "fly.log"
    err = open(log_path, "w")
    fly = subprocess.Popen([sys.executable, "-m", "mav_sat.cli", "-v", "fly", "--arm", "--policy", n1_policy,
                            "--flavour", persona, "--offboard-port-base", str(p.offboard_base),
                            "--swarm-port-base", str(p.swarm_base), "--json"],
                           cwd=ROOT, stdout=subprocess.PIPE, stderr=err, text=True)
    gcs = MavClient(p.gcs)
    try:
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline and "episode 0: start" not in log_path.read_text():
            time.sleep(0.2)
        assert "episode 0: start" in log_path.read_text()
        time.sleep(2.0)
        main, sub = mode
        if persona == "px4":
            assert gcs.command(1, 176, 1, main, sub, timeout_s=10) == 0
        else:
            assert gcs.command(1, 176, 1, main, timeout_s=10) == 0
        out, _ = fly.communicate(timeout=30)
    finally:
        gcs.close()
        if fly.poll() is None:
            os.kill(fly.pid, signal.SIGKILL)
            fly.communicate(timeout=5)
        err.close()
        code, summary = sitl.stop()
    s = json.loads([ln for ln in out.splitlines() if ln.startswith("{")][-1])
    text = log_path.read_text()
    want = "POSCTL" if persona == "px4" else "LOITER"
    assert fly.returncode == 3 and s["stopped_by"] == f"mode change to {want}", (s, text[-1500:])
    assert "without our command" in text and s["land_commands"] == 0 and s["failsafe_commands"] == 0
    veh = json.loads(summary)["vehicles"][0]
    assert veh["armed"] is True and veh["mode"] == want, veh


@pytest.mark.slow
def test_sigterm_while_connecting_ends_the_wait(tmp_path, n1_policy):
    """No autopilot answers: SIGTERM ends the wait for its HEARTBEAT, exit 0. The wait's own
    limit is an hour, so an exit within the test's bound can only be the signal's doing (no
    duration is asserted), and the child cannot time out before the signal on a busy host."""
    ports = port_block(first=39500)
    log_path = tmp_path / "fly.log"
    with open(log_path, "w") as err:
        fly = subprocess.Popen([sys.executable, "-m", "mav_sat.cli", "-v", "fly", "--arm", "--policy", n1_policy,
                                "--offboard-port-base", str(ports.offboard_base), "--swarm", "none",
                                "--start", "now", "--connect-timeout-s", "3600", "--json"],
                               cwd=ROOT, stdout=subprocess.PIPE, stderr=err, text=True)
        try:
            deadline = time.monotonic() + 180  # bounded; a busy host only makes the wait longer
            while time.monotonic() < deadline and "connecting to the autopilot" not in log_path.read_text():
                time.sleep(0.2)
            assert "connecting to the autopilot" in log_path.read_text(), log_path.read_text()[-1000:]
            # the log line comes after the handler is installed and before the wait, which
            # checks for a stop request before it first blocks
            assert fly.poll() is None, log_path.read_text()[-1000:]
            os.kill(fly.pid, signal.SIGTERM)
            out, _ = fly.communicate(timeout=120)  # a hang bound, far below the wait's hour
        finally:
            if fly.poll() is None:
                os.kill(fly.pid, signal.SIGKILL)
                fly.communicate(timeout=5)
    s = json.loads([ln for ln in out.splitlines() if ln.startswith("{")][-1])
    assert fly.returncode == 0 and s["stopped_by"] == "SIGTERM", (s, log_path.read_text()[-1000:])
    assert "while connecting" in log_path.read_text()


def test_firmware_missions_tune_arducopter_for_the_lattice_and_a_user_parameter_wins() -> None:
    """ArduCopter's default GUIDED shaping (2.5 m/s^2, 5 m/s^3) ran a decision and more behind the
    policy's 3 m moves; a mission sets the top of the documented ranges, and ``--autopilot-param``
    of the same name replaces it (a user may put the firmware's default back)."""
    from mav_sat.experiments.harness.mission.real import stack_params

    assert stack_params("arducopter") == {"WPNAV_ACCEL": 500.0, "PSC_JERK_XY": 20.0}
    assert stack_params("px4-sih") == {}
    assert stack_params("arducopter", (("PSC_JERK_XY", 5.0), ("SIM_WIND_SPD", 3.0))) == {
        "WPNAV_ACCEL": 500.0, "PSC_JERK_XY": 5.0, "SIM_WIND_SPD": 3.0}
