"""Closed-form checks of the sitl's parts: frames, dynamics, ranging sectors, configuration,
and the command line run in-process."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from mav_sat._util.signing import load_signing_key
from mav_sat.learning.episodes import sample_episodes
from mav_sat.learning.scenario import Scenario, target_positions
from mav_sat.sitl.__main__ import main
from mav_sat.sitl.config import FaultSpec, SitlConfig, VehicleLimits, parse_fault
from mav_sat.sitl.dynamics import LandedState, Vehicle
from mav_sat.sitl.geodesy import AreaGeodesy, area_to_ned, ned_to_area
from mav_sat.sitl.link import Sender
from mav_sat.sitl.ranging import RangingSensor
from mav_sat.sitl.testing import MavClient, SitlProcess, port_block


# -- frames ------------------------------------------------------------------------------------
def test_area_ned_axes_and_round_trip():
    home = (25.0, 25.0)
    assert area_to_ned(25.0, 28.0, 10.0, home) == (3.0, 0.0, -10.0)  # +y is north
    assert area_to_ned(27.0, 25.0, 0.0, home) == (0.0, 2.0, -0.0)  # +x is east
    for p in [(0.0, 0.0, 0.0), (50.0, 3.5, 12.0), (13.1, 49.9, 0.4)]:
        assert ned_to_area(*area_to_ned(*p, home), home) == pytest.approx(p)


def test_geodesy_signs_scale_and_round_trip():
    g = AreaGeodesy(47.397742, 8.545594, 488.0)
    lat, lon, alt = g.to_geodetic(0.0, 0.0, 0.0)
    assert (lat, lon, alt) == (47.397742, 8.545594, 488.0)
    lat_n, _, _ = g.to_geodetic(0.0, 100.0, 0.0)
    _, lon_e, alt_up = g.to_geodetic(100.0, 0.0, 5.0)
    assert lat_n > lat and lon_e > lon and alt_up == 493.0
    # metres per degree on WGS-84 from the standard series (an independent formula)
    phi = math.radians(lat)
    m_per_deg_lat = 111132.954 - 559.822 * math.cos(2 * phi) + 1.175 * math.cos(4 * phi)
    m_per_deg_lon = 111412.84 * math.cos(phi) - 93.5 * math.cos(3 * phi) + 0.118 * math.cos(5 * phi)
    assert (lat_n - lat) == pytest.approx(100.0 / m_per_deg_lat, rel=1e-5)
    assert (lon_e - lon) == pytest.approx(100.0 / m_per_deg_lon, rel=1e-5)
    for p in [(25.0, 25.0, 10.0), (50.0, 0.0, 1.0), (-3.0, 70.0, 0.0)]:
        assert g.to_area(*g.to_geodetic(*p)) == pytest.approx(p, abs=1e-6)


@given(x=st.floats(-2000, 2000), y=st.floats(-2000, 2000), alt=st.floats(0, 500),
       lat0=st.floats(-80, 80), lon0=st.floats(-179, 179))
def test_geodesy_round_trip_property(x, y, alt, lat0, lon0):
    g = AreaGeodesy(lat0, lon0, 100.0)
    assert g.to_area(*g.to_geodetic(x, y, alt)) == pytest.approx((x, y, alt), abs=1e-6)
    home = (x / 3, y / 7)
    assert ned_to_area(*area_to_ned(x, y, alt, home), home) == pytest.approx((x, y, alt), abs=1e-9)


# -- dynamics ----------------------------------------------------------------------------------
def _airborne(alt: float = 10.0) -> Vehicle:
    v = Vehicle(0, (25.0, 25.0), VehicleLimits())
    v.arm()
    v.takeoff(alt)
    for _ in range(2000):
        if "takeoff_done" in v.step(0.01):
            break
    assert v.landed_state == LandedState.IN_AIR
    v.hold()
    for _ in range(300):
        v.step(0.01)
    return v


@pytest.mark.parametrize("dx,dy", [(3.0, 0.0), (0.0, -3.0), (1.0, 0.0), (-3.0, 0.0)])
def test_a_lattice_step_lags_one_decision_like_real_firmware_then_settles(dx, dy):
    """Issue 11: PX4 SIH and ArduCopter are still ~0.5 m (1 m step) and ~2 m (3 m step) short
    one 1 s decision after a step from rest (results/arrival_error.json); so is the fake now,
    and it settles within a few seconds, never above its speed limit."""
    v = _airborne()
    x0, y0 = v.x, v.y
    v.goto(x0 + dx, y0 + dy, 10.0, None)
    peak = 0.0
    for _ in range(100):  # 1 s
        v.step(0.01)
        peak = max(peak, math.hypot(v.vx, v.vy))
    left = math.hypot(v.x - x0 - dx, v.y - y0 - dy)
    step = math.hypot(dx, dy)
    assert 0.3 * step < left < 0.8 * step, f"{left:.2f} m left of a {step} m step after 1 s"
    for _ in range(500):  # 5 s more
        v.step(0.01)
        peak = max(peak, math.hypot(v.vx, v.vy))
    assert math.hypot(v.x - x0 - dx, v.y - y0 - dy) < 0.05
    assert peak <= VehicleLimits().max_speed_m_s + 1e-9


def test_climb_and_speed_limits_and_landing():
    lim = VehicleLimits()
    v = Vehicle(0, (0.0, 0.0), lim)
    v.arm()
    v.takeoff(50.0)
    for _ in range(500):
        v.step(0.01)
        assert v.vz <= lim.climb_rate_m_s + 1e-9
    v.goto(1000.0, 0.0, v.alt, None)
    for _ in range(1000):
        v.step(0.01)
        assert math.hypot(v.vx, v.vy) <= lim.max_speed_m_s + 1e-9
    v.land()
    events = []
    for _ in range(10000):
        events += v.step(0.01)
        assert v.vz >= -lim.descent_rate_m_s - 1e-9
        if v.on_ground:
            break
    assert "touchdown" in events and v.alt == 0.0


def test_disarmed_vehicle_does_not_move():
    v = Vehicle(0, (5.0, 5.0), VehicleLimits())
    v.goto(10.0, 10.0, 10.0, None)
    for _ in range(100):
        v.step(0.01)
    assert (v.x, v.y, v.alt) == (5.0, 5.0, 0.0)


# -- ranging -----------------------------------------------------------------------------------
def _sensor(**kw) -> RangingSensor:
    args = dict(noise_m=0.0, dropout=0.0, false_rate=0.0, blackouts=[], rng=np.random.default_rng(0))
    args.update(kw)
    return RangingSensor(Sender(1, 158, [], lambda: 0.0, None), 5.0, **args)


@pytest.mark.parametrize("offset,sector", [((0, 3), 0), ((3, 0), 18), ((0, -3), 36), ((-3, 0), 54),
                                           ((2, 2), 9), ((-0.1, 4), 0), ((-0.5, 4), 71), ((-4, 2), 59)])
def test_ranging_sector_is_bearing_clockwise_from_north(offset, sector):
    s = _sensor()
    d = s.distances_cm((25.0, 25.0), np.array([[25.0 + offset[0], 25.0 + offset[1]]]))
    hits = {i: v for i, v in enumerate(d) if v <= 500}
    assert list(hits) == [sector]
    assert hits[sector] == round(math.hypot(*offset) * 100)


def test_ranging_limits_nearest_and_imperfections():
    s = _sensor()
    d = s.distances_cm((0.0, 0.0), np.array([[0.0, 5.01], [0.0, 2.0], [0.0, 4.0]]))
    assert d[0] == 200 and sum(v <= 500 for v in d) == 1 and len(d) == 72 and max(d) == 501
    drop = _sensor(dropout=1.0).distances_cm((0.0, 0.0), np.array([[0.0, 2.0]]))
    assert drop == [501] * 72
    false = _sensor(false_rate=0.5, rng=np.random.default_rng(1))
    n = sum(sum(v <= 500 for v in false.distances_cm((0.0, 0.0), np.zeros((0, 2)))) for _ in range(100))
    assert 0.4 * 7200 < n < 0.6 * 7200
    noisy = _sensor(noise_m=0.2, rng=np.random.default_rng(2))
    vals = [noisy.distances_cm((0.0, 0.0), np.array([[0.0, 3.0]]))[0] for _ in range(2000)]
    assert np.mean(vals) == pytest.approx(300, abs=2) and np.std(vals) == pytest.approx(20, rel=0.1)
    assert _sensor(blackouts=[(1.0, 2.0)]).blacked_out(1.5)


# -- configuration -----------------------------------------------------------------------------
def test_fault_parsing_and_errors():
    kind, veh, spec = parse_fault("offboard@1:loss=0.2,delay_ms=50")
    assert (kind, veh, spec) == ("offboard", 1, FaultSpec(loss=0.2, delay_ms=50.0))
    cfg = SitlConfig(vehicles=2, faults=(("offboard", None, FaultSpec(dup=0.1)), (kind, veh, spec)))
    assert cfg.fault_for("offboard", 0) == FaultSpec(dup=0.1) and cfg.fault_for("offboard", 1) == spec
    for bad, why in [("radio:loss=0.1", "kind must be one of"), ("offboard:lost=0.1", "unknown key 'lost'"),
                     ("offboard:loss=2", "probability in \\[0, 1\\], got 2.0"),
                     ("gcs:loss=x", "needs a number, got 'x'"), ("nonsense", "must look like KIND")]:
        with pytest.raises(ValueError, match=why):
            parse_fault(bad)


def test_signing_key_file_formats(tmp_path):
    raw = bytes(range(32))
    (tmp_path / "raw").write_bytes(raw)
    (tmp_path / "hex").write_text(raw.hex() + "\n")
    (tmp_path / "short").write_bytes(b"abc")
    assert load_signing_key(str(tmp_path / "raw")) == raw
    assert load_signing_key(str(tmp_path / "hex")) == raw
    with pytest.raises(ValueError, match="32 raw bytes or 64 hex"):
        load_signing_key(str(tmp_path / "short"))


@pytest.mark.parametrize("argv,msg", [
    (["--vehicles", "0"], "--vehicles"), (["--persona", "inav"], "--persona"),
    (["--speedup", "-1"], "--speedup"), (["--fault", "radio:loss=1"], "--fault kind"),
    (["--kill-heartbeat", "9@3"], "--kill-heartbeat vehicle"), (["--sensor-blackout", "0@5-2"], "START <= END"),
    (["--area-origin", "91,0,0"], "--area-origin"), (["--episodes-file", "/nonexistent.json"], "cannot read"),
])
def test_bad_arguments_give_a_clear_error_and_exit_code_2(argv, msg, capsys):
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse's own refusal (a value outside the choices)
        code = exc.code
    assert code == 2
    assert msg in capsys.readouterr().err


def test_main_runs_in_process_unpaced_and_prints_a_json_summary(capsys, tmp_path):
    ports = port_block()
    truth = tmp_path / "t.jsonl"
    code = main([*ports_args(ports), "--vehicles", "3", "--speedup", "max", "--duration-s", "5", "--json",
                 "--no-start-when-ready", "--autostart-delay-s", "1", "--truth", str(truth)])
    assert code == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["end_reason"] == "duration reached" and summary["sim_time_s"] == pytest.approx(5.0)
    assert len(summary["vehicles"]) == 3
    lines = [json.loads(x) for x in truth.read_text().splitlines()]
    assert lines[0]["type"] == "header" and [x["step"] for x in lines[1:-1]] == [1, 2]  # start at t = 3 s
    assert lines[-1]["type"] == "end" and lines[-1]["handler_exceptions"] == 0
    # the same seed gives the learning env's episodes
    expected = sample_episodes(Scenario(n_agents=3), 10, 12345)
    assert lines[0]["episodes"] == expected.to_json_obj() and lines[0]["seed"] == 12345
    tgt = target_positions(Scenario(n_agents=3), expected.starts_m[0], expected.pois_m[0], 2.0)
    np.testing.assert_allclose(lines[2]["targets_xy"], tgt, atol=1e-4)


def ports_args(p) -> list[str]:
    return p.args()


# -- regressions -------------------------------------------------------------------------------
@pytest.mark.parametrize("persona_name", ["px4", "ardupilot"])
def test_do_set_mode_with_nan_param1_is_refused_not_a_crash(persona_name):
    from mav_sat.sitl.autopilot import make_persona
    from mav_sat.sitl.personas.base import UNSUPPORTED, Now

    persona = make_persona(persona_name, Vehicle(0, (25.0, 25.0), VehicleLimits()), 1.0)
    mode = persona.mode
    for p1 in (math.nan, math.inf, -1.0, 1e12):
        assert persona.command(176, (p1, 4.0, 0.0, 0.0, 0.0, 0.0, 0.0), Now(0.0, 0.0)) == UNSUPPORTED
    assert persona.mode == mode


# -- process behaviour -------------------------------------------------------------------------
def test_sigint_stops_cleanly_with_a_summary_and_a_busy_port_is_a_clear_error(tmp_path):
    with SitlProcess(["--vehicles", "1", "--speedup", "5"], log_path=tmp_path / "a.log") as s:
        c = MavClient(s.ports.offboard_base)
        try:
            c.wait("HEARTBEAT", timeout_s=10, sysid=1)  # it is up and its ports are bound
        finally:
            c.close()
        second = subprocess.run([sys.executable, "-m", "mav_sat.sitl", *s.ports.args(), "--vehicles", "1"],
                                capture_output=True, text=True, timeout=120)
        assert second.returncode == 2  # a port in use is the user's to change (ExitCode.BAD_INPUT)
        assert "cannot bind UDP" in second.stderr and "choose other ports" in second.stderr
        os.kill(s.pid, signal.SIGINT)
        deadline = time.monotonic() + 10
        while s.alive() and time.monotonic() < deadline:
            time.sleep(0.05)
        code, out = s.stop()
    assert code == 0
    assert json.loads(out.strip().splitlines()[-1])["end_reason"] == "SIGINT"


def test_fault_specs_in_sequence():
    a, b = FaultSpec(loss=0.5, delay_ms=10, dup=0.1), FaultSpec(loss=0.5, delay_ms=5, corrupt=0.2)
    c = a.then(b)
    assert (c.loss, c.delay_ms, c.dup, c.corrupt) == pytest.approx((0.75, 15, 0.1, 0.2))
    assert FaultSpec().then(FaultSpec()) == FaultSpec() and not FaultSpec().then(FaultSpec()).active


def test_truth_goes_to_the_flight_recording_with_save(tmp_path, capsys):
    pytest.importorskip("rerun")
    from mav_sat.viz import read_recording

    rrd, truth = tmp_path / "sitl.rrd", tmp_path / "t.jsonl"
    code = main([*port_block().args(), "--vehicles", "2", "--speedup", "max", "--duration-s", "35",
                 "--no-start-when-ready", "--autostart-delay-s", "0", "--save", str(rrd), "--truth", str(truth)])
    assert code == 0
    rec = read_recording(rrd)
    assert {"/map/agents/uav_0", "/map/agents/uav_1", "/map/targets/tgt_0", "/score/F_total"} <= rec.entity_paths
    steps, f_total = rec.series("/score/F_total", "Scalars:scalars")
    episode = [json.loads(x) for x in truth.read_text().splitlines() if '"type":"episode"' in x]
    assert len(episode) == 1 and list(steps[:30]) == list(range(1, 31))
    assert f_total[29] == episode[0]["F"]  # F after step T, as the truth file says


def test_a_truncated_frame_does_not_swallow_the_next_datagram():
    """Regression: with one stream parser per source, a datagram ending in a partial frame
    (length byte 255) ate the next datagram's valid frame; each datagram is parsed on its own."""
    import socket

    from pymavlink.dialects.v20 import ardupilotmega as mavlink2

    from mav_sat.sitl.config import FaultSpec as Spec
    from mav_sat.sitl.link import Link

    port = port_block().gcs_local
    link = Link("test", "127.0.0.1", port, [], Spec(), np.random.default_rng(0), None)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        mav = mavlink2.MAVLink(None, 7, 1)
        hb = bytes(mav.heartbeat_encode(6, 8, 0, 0, 0, 3).pack(mav))
        tx.sendto(b"\xfd\xff\x00\x00\x01\x02", ("127.0.0.1", port))
        tx.sendto(hb, ("127.0.0.1", port))
        deadline = time.monotonic() + 10  # bounded; returns as soon as the heartbeat is read
        got = []
        while not got and time.monotonic() < deadline:
            got = [m for m, _ in link.receive(0.0) if m.get_type() == "HEARTBEAT"]
            time.sleep(0.01)
        assert len(got) == 1 and got[0].get_srcSystem() == 7
    finally:
        tx.close()
        link.close()


def test_a_bound_udp_port_is_seen_without_binding_it():
    import socket

    from mav_sat._util.udp_ports import udp_port_bound, wait_udp_bound

    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    try:
        if udp_port_bound(port) is None:
            pytest.skip("no /proc/net/udp on this host")
        assert udp_port_bound(port) and wait_udp_bound(port, 5.0)
    finally:
        s.close()
    assert udp_port_bound(port) is False
    assert wait_udp_bound(port, 10.0, give_up=lambda: True) is False  # gives up at once


@pytest.mark.parametrize("dt_s", [0.005, 0.01, 0.05])
@pytest.mark.parametrize("step_m", [1.0, 3.0])
def test_position_steps_overshoot_less_than_real_firmware_and_the_fence_margin(dt_s, step_m):
    """Five lattice steps at full pace (one a second) toward an edge cell, then stop: like real
    firmware the fake overshoots a little (PX4 SIH 1.2-1.6 m, ArduCopter 0.4 m after 3 m/s,
    results/edge_overshoot*.json), but less than PX4 and less than the controller's default fence
    margin, which keeps the overshoot inside the area; at every physics step size."""
    from mav_sat.onboard.controller.config import ControllerConfig
    from mav_sat.sitl.dynamics import Vehicle

    v = Vehicle(0, (0.0, 0.0), VehicleLimits())
    v.arm()
    v.takeoff(10.0)
    for _ in range(int(20 / dt_s)):
        v.step(dt_s)
    worst = -math.inf
    last = 5 * step_m
    for k in range(1, 6):
        v.goto(step_m * k, 0.0, 10.0, None)
        for _ in range(int(1.0 / dt_s)):
            v.step(dt_s)
            worst = max(worst, v.x - last)
    for _ in range(int(8.0 / dt_s)):
        v.step(dt_s)
        worst = max(worst, v.x - last)
    assert v.x == pytest.approx(last, abs=0.01)
    assert worst < 1.0, f"passed the target by {worst:.3f} m (PX4 SIH: 1.197 m at least)"
    assert worst < ControllerConfig().fence_margin_m
