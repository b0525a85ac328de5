"""pymavlink and MAVProxy clients against the sitl: the ArduPilot GUIDED flow, PX4 offboard
rules, setpoint validation, parameters, requests, and MAVProxy on the shared GCS port."""

from __future__ import annotations

import math
import os
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mav_sat.sitl.testing import MavClient, SitlProcess

pytestmark = pytest.mark.integration

SPEEDUP = "10"
MASK_POS = 0x0DF8  # position only, yaw ignored
MASK_POS_YAW = 0x09F8
LAT0, LON0 = 47.397742, 8.545594
# WGS-84 meridional (R_M) and prime-vertical (R_N) radii at the origin latitude: the sitl's flat earth
_E2 = 6.69437999014e-3
_W = 1.0 - _E2 * math.sin(math.radians(47.397742)) ** 2
R_M, R_N = 6378137.0 * (1.0 - _E2) / _W**1.5, 6378137.0 / math.sqrt(_W)
FRAME_LOCAL_NED = 1
#: EKF origin at home: these tests pin client flows in home-relative numbers;
#: test_ekf_origin_is_not_home pins the origin's offset.
AT_HOME = ["--ekf-origin-east-m", "0", "--ekf-origin-north-m", "0"]


def _send_local(c: MavClient, target: int, n: float, e: float, d: float, mask: int = MASK_POS, frame: int = 1):
    c.mav.set_position_target_local_ned_send(0, target, 1, frame, mask, n, e, d, 0, 0, 0, 0, 0, 0, 0, 0)


def _pos(c: MavClient, sysid: int = 1, cond=None, timeout_s: float = 5.0):
    return c.wait("LOCAL_POSITION_NED", cond, timeout_s, sysid=sysid)


def _fly_to(c: MavClient, target: int, ned: tuple[float, float, float], tol: float = 0.1, timeout_s: float = 10):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        _send_local(c, target, *ned)
        p = _pos(c, target)
        if math.dist((p.x, p.y, p.z), ned) < tol:
            return p
        time.sleep(0.02)
    raise TimeoutError(f"vehicle {target} did not reach {ned}")


def test_pymavlink_flies_ardupilot_guided(tmp_path):
    with SitlProcess(["--vehicles", "2", "--persona", "ardupilot", "--speedup", SPEEDUP, *AT_HOME],
                     log_path=tmp_path / "sitl.log") as s:
        c = MavClient(s.ports.offboard_base)  # vehicle 0, sysid 1
        try:
            hb = c.wait("HEARTBEAT", timeout_s=5, sysid=1)
            c.request_streams(1)  # a stock ArduCopter streams only HEARTBEAT
            assert hb.autopilot == 3 and hb.custom_mode == 0 and hb.base_mode == 81
            # NAV_TAKEOFF outside GUIDED or disarmed is refused
            assert c.command(1, 22, 0, 0, 0, 0, 0, 0, 10) != 0
            assert c.command(1, 176, 1, 4) == 0  # GUIDED
            assert c.wait("HEARTBEAT", lambda m: m.custom_mode == 4, 3, sysid=1).base_mode == 89
            assert c.command(1, 400, 1) == 0
            c.wait("STATUSTEXT", lambda m: "Arming motors" in m.text, 3, sysid=1)
            assert c.wait("HEARTBEAT", lambda m: m.base_mode & 128, 3, sysid=1).base_mode == 217
            assert c.command(1, 22, 0, 0, 0, 0, 0, 0, 10) == 0
            c.wait("EXTENDED_SYS_STATE", lambda m: m.landed_state == 3, 3, sysid=1)  # TAKEOFF
            _pos(c, 1, lambda m: m.z < -9.9)
            c.wait("EXTENDED_SYS_STATE", lambda m: m.landed_state == 2, 3, sysid=1)  # IN_AIR
            p = _fly_to(c, 1, (3.0, -2.0, -10.0), tol=0.05)
            assert abs(p.x - 3.0) < 0.05 and abs(p.y + 2.0) < 0.05
            # geodetic: north +3 m raises latitude, east -2 m lowers longitude (home = (25, 25))
            c.drain()
            g = c.wait("GLOBAL_POSITION_INT", timeout_s=3, sysid=1)
            lat_expect = LAT0 + math.degrees((25.0 + 3.0) / R_M)
            lon_expect = LON0 + math.degrees((25.0 - 2.0) / (R_N * math.cos(math.radians(LAT0))))
            assert abs(g.lat / 1e7 - lat_expect) < 1e-6 and abs(g.lon / 1e7 - lon_expect) < 1e-6  # 11 cm
            assert abs(g.relative_alt / 1000 - 10.0) < 0.1
            # vehicle 1 (sysid 2) never moved: commands to sysid 2 on vehicle 0's port are ignored
            c.mav.command_long_send(2, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
            assert c.command(1, 21) == 0  # LAND
            c.wait("HEARTBEAT", lambda m: m.custom_mode == 9, 3, sysid=1)
            c.wait("EXTENDED_SYS_STATE", lambda m: m.landed_state == 4, 3, sysid=1)
            c.wait("HEARTBEAT", lambda m: not (m.base_mode & 128), 15, sysid=1)  # disarm on touchdown
            c.wait("EXTENDED_SYS_STATE", lambda m: m.landed_state == 1, 3, sysid=1)
        finally:
            c.close()
        c2 = MavClient(s.ports.offboard_base + 1)
        try:
            hb2 = c2.wait("HEARTBEAT", timeout_s=5, sysid=2)
            assert not hb2.base_mode & 128
        finally:
            c2.close()
        code, out = s.stop()
    assert code == 0
    assert '"wrong_target": 1' in out


def test_px4_offboard_rules_and_setpoint_validation(tmp_path):
    with SitlProcess(["--vehicles", "1", "--persona", "px4", "--speedup", SPEEDUP, "--setpoint-timeout-s", "0.5",
                      *AT_HOME],
                     log_path=tmp_path / "sitl.log") as s:
        c = MavClient(s.ports.offboard_base)
        try:
            assert c.wait("HEARTBEAT", timeout_s=5, sysid=1).custom_mode == 50593792  # HOLD
            # parameters: read, set, out-of-range set is answered with the unchanged value
            c.mav.param_request_read_send(1, 1, b"MIS_TAKEOFF_ALT", -1)
            assert c.wait("PARAM_VALUE", timeout_s=3).param_value == pytest.approx(2.5)
            c.mav.param_set_send(1, 1, b"MIS_TAKEOFF_ALT", 8.0, 9)
            assert c.wait("PARAM_VALUE", timeout_s=3).param_value == pytest.approx(8.0)
            c.mav.param_set_send(1, 1, b"MIS_TAKEOFF_ALT", float("nan"), 9)
            assert c.wait("PARAM_VALUE", timeout_s=3).param_value == pytest.approx(8.0)
            # an INT32 travels bytewise in the float, as PX4 sends it: the offboard-loss action Hold (5)
            c.mav.param_set_send(1, 1, b"COM_OBL_RC_ACT", struct.unpack("<f", struct.pack("<i", 5))[0], 6)
            got = c.wait("PARAM_VALUE", lambda m: m.param_id == "COM_OBL_RC_ACT", 3)
            assert struct.unpack("<i", struct.pack("<f", got.param_value))[0] == 5
            # requests: HOME_POSITION on demand, SET_MESSAGE_INTERVAL, unknown command
            assert c.command(1, 512, 242) == 0
            c.wait("HOME_POSITION", timeout_s=3)
            assert c.command(1, 511, 33, -1) == 0  # GLOBAL_POSITION_INT off on this link
            c.drain(0.3)
            with pytest.raises(TimeoutError):
                c.wait("GLOBAL_POSITION_INT", timeout_s=0.6, sysid=1)
            assert c.command(1, 511, 33, 0) == 0  # back to default
            c.wait("GLOBAL_POSITION_INT", timeout_s=2, sysid=1)
            assert c.command(1, 31000) == 3  # UNSUPPORTED
            assert c.command(1, 400, 1, float("inf")) == 2  # DENIED: an infinite parameter
            # OFFBOARD without a setpoint stream is refused
            assert c.command(1, 176, 1, 6, 0) == 2
            assert c.command(1, 400, 1) == 0
            assert c.command(1, 22, 0, 0, 0, 0, float("nan"), float("nan"), float("nan")) == 0
            _pos(c, 1, lambda m: m.z < -7.9)  # MIS_TAKEOFF_ALT = 8
            c.wait("HEARTBEAT", lambda m: m.custom_mode == 50593792, 5, sysid=1)  # HOLD after takeoff
            _send_local(c, 1, 0, 0, -8.0)
            assert c.command(1, 176, 1, 6, 0) == 0
            _fly_to(c, 1, (2.0, 1.0, -8.0), tol=0.05)
            # invalid setpoints are rejected and never flown: the vehicle keeps the last valid one
            bad = [(float("nan"), 0, -8), (float("inf"), 0, -8), (1e6, 0, -8), (0, 0, -1e4), (0, 0, 50.0)]
            t_end = time.monotonic() + 1.0
            while time.monotonic() < t_end:
                for n, e, d in bad:
                    _send_local(c, 1, n, e, d)
                c.mav.set_position_target_local_ned_send(0, 1, 1, 2, MASK_POS, 9, 9, -8, 0, 0, 0, 0, 0, 0, 0, 0)
                c.mav.set_position_target_local_ned_send(0, 1, 1, 1, 0x0FFF, 9, 9, -8, 0, 0, 0, 0, 0, 0, 0, 0)
                _send_local(c, 1, 2.0, 1.0, -8.0)  # the stream of the valid setpoint goes on
                time.sleep(0.02)
            p = _pos(c, 1)
            assert math.dist((p.x, p.y, p.z), (2.0, 1.0, -8.0)) < 0.05
            # a global setpoint (relative altitude) 3 m north of home
            lat = int(round((LAT0 + math.degrees((25.0 + 3.0) / R_M)) * 1e7))
            lon = int(round((LON0 + math.degrees(25.0 / (R_N * math.cos(math.radians(LAT0))))) * 1e7))
            deadline = time.monotonic() + 5
            while time.monotonic() < deadline:
                c.mav.set_position_target_global_int_send(0, 1, 1, 6, MASK_POS, lat, lon, 9.0, 0, 0, 0, 0, 0, 0, 0, 0)
                p = _pos(c, 1)
                if math.dist((p.x, p.y, p.z), (3.0, 0.0, -9.0)) < 0.05:
                    break
                time.sleep(0.02)
            else:
                raise AssertionError(f"global setpoint not reached: {p}")
            # the stream stops: with COM_OBL_RC_ACT 5 (Hold) OFFBOARD drops to HOLD and the vehicle stays put
            c.wait("STATUSTEXT", lambda m: "offboard" in m.text.lower(), 5, sysid=1)
            c.wait("HEARTBEAT", lambda m: m.custom_mode == 50593792, 3, sysid=1)
            p = _pos(c, 1)
            assert math.dist((p.x, p.y, p.z), (3.0, 0.0, -9.0)) < 0.3
            # DO_REPOSITION (COMMAND_INT, relative altitude): 4 m east of home at 7 m, in HOLD
            lon_e = int(round((LON0 + math.degrees((25.0 + 4.0) / (R_N * math.cos(math.radians(LAT0))))) * 1e7))
            lat_h = int(round((LAT0 + math.degrees(25.0 / R_M)) * 1e7))
            c.drain()
            c.mav.command_int_send(1, 1, 6, 192, 0, 0, -1, 1, 0, float("nan"), lat_h, lon_e, 7.0)
            assert c.wait("COMMAND_ACK", lambda m: m.command == 192, 3, sysid=1).result == 0
            _pos(c, 1, lambda m: math.dist((m.x, m.y, m.z), (0.0, 4.0, -7.0)) < 0.05)
            assert c.wait("HEARTBEAT", timeout_s=3, sysid=1).custom_mode == 50593792
            assert c.command(1, 21) == 0
            c.wait("HEARTBEAT", lambda m: not (m.base_mode & 128), 20, sysid=1)
        finally:
            c.close()
        code, out = s.stop()
    assert code == 0
    assert '"setpoint_absurd"' in out and '"setpoint_non_finite"' in out and '"setpoint_unsupported_frame"' in out


@pytest.mark.slow
def test_mavproxy_sees_all_vehicles_on_gcs_port_and_arms_one(tmp_path):
    mavproxy = Path(sys.executable).with_name("mavproxy.py")
    if not mavproxy.exists():
        pytest.skip("MAVProxy (dev extra) is not installed")
    with SitlProcess(["--vehicles", "4", "--persona", "ardupilot", "--speedup", "5"],
                     log_path=tmp_path / "sitl.log") as s:
        out_path = tmp_path / "mavproxy.out"
        with open(out_path, "w") as out:
            mp = subprocess.Popen([sys.executable, str(mavproxy), f"--master=udpin:127.0.0.1:{s.ports.gcs}",
                                   f"--state-basedir={tmp_path}", f"--logfile={tmp_path / 'mav.tlog'}"],
                                  stdin=subprocess.PIPE, stdout=out, stderr=subprocess.STDOUT, text=True,
                                  cwd=tmp_path, env={**os.environ, "PYTHONUNBUFFERED": "1"})
        try:
            deadline = time.monotonic() + 120  # MAVProxy imports slowly on a busy host
            while time.monotonic() < deadline and out_path.read_text().count("Detected vehicle") < 4:
                time.sleep(0.2)
            text = out_path.read_text()
            for sysid in range(1, 5):
                assert f"Detected vehicle {sysid}:1" in text, text
            mp.stdin.write("vehicle 3\n")
            mp.stdin.flush()
            deadline = time.monotonic() + 60  # MAVProxy took the command: no fixed sleep
            while time.monotonic() < deadline and "Set vehicle 3" not in out_path.read_text():
                time.sleep(0.1)
            assert "Set vehicle 3" in out_path.read_text(), out_path.read_text()[-2000:]
            mp.stdin.write("arm throttle\n")  # refused in STABILIZE, as ArduCopter refuses MAVLink arming there
            mp.stdin.flush()
            deadline = time.monotonic() + 20
            while time.monotonic() < deadline and "ARM_DISARM: FAILED" not in out_path.read_text():
                time.sleep(0.1)
            mp.stdin.write("mode GUIDED\n")
            mp.stdin.flush()
            c3 = MavClient(s.ports.offboard_base + 2)
            try:
                c3.wait("HEARTBEAT", lambda m: m.custom_mode == 4, 20, sysid=3)
            finally:
                c3.close()
            mp.stdin.write("arm throttle\n")
            mp.stdin.flush()
            c = MavClient(s.ports.offboard_base + 2)
            try:
                hb = c.wait("HEARTBEAT", lambda m: m.base_mode & 128, 60, sysid=3)
                assert hb.base_mode == 217 and hb.custom_mode == 4  # armed in GUIDED
            finally:
                c.close()
            c1 = MavClient(s.ports.offboard_base)
            try:
                assert not c1.wait("HEARTBEAT", timeout_s=5, sysid=1).base_mode & 128
            finally:
                c1.close()
            # the vehicle armed; MAVProxy prints the acknowledgement when it gets to it (a loaded
            # host once stopped it before it had: the text had FAILED, not yet ACCEPTED)
            deadline = time.monotonic() + 30
            while time.monotonic() < deadline and "ARM_DISARM: ACCEPTED" not in out_path.read_text():
                time.sleep(0.1)
        finally:
            if mp.poll() is None:
                os.kill(mp.pid, signal.SIGTERM)
                try:
                    mp.wait(3)
                except subprocess.TimeoutExpired:
                    os.kill(mp.pid, signal.SIGKILL)
                    mp.wait(5)
        text = out_path.read_text()
        assert "ARM_DISARM: FAILED" in text and "ARM_DISARM: ACCEPTED" in text, text[-2000:]


def test_udpout_client_becomes_a_peer_and_gets_replies(tmp_path):
    from pymavlink import mavutil

    with SitlProcess(["--vehicles", "2", "--persona", "px4", "--speedup", "5"], log_path=tmp_path / "sitl.log") as s:
        conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{s.ports.autopilot_base + 1}", source_system=245,
                                          source_component=190, dialect="ardupilotmega")
        try:
            deadline = time.monotonic() + 5
            hb = None
            while hb is None and time.monotonic() < deadline:
                conn.mav.heartbeat_send(6, 8, 0, 0, 0)  # a GCS heartbeat makes us a peer
                hb = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.3)
            assert hb is not None and hb.get_srcSystem() == 2
            conn.mav.command_long_send(2, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
            ack = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=3)
            assert ack is not None and ack.command == 400 and ack.result == 0 and ack.target_system == 245
        finally:
            conn.close()
        code, _ = s.stop()
    assert code == 0


def test_ardupilot_streams_requests_mission_timesync_and_rtl(tmp_path):
    with SitlProcess(["--vehicles", "1", "--persona", "ardupilot", "--speedup", "20", *AT_HOME],
                     log_path=tmp_path / "sitl.log") as s:
        c = MavClient(s.ports.offboard_base)
        try:
            c.wait("HEARTBEAT", timeout_s=5, sysid=1)
            # REQUEST_DATA_STREAM: POSITION off, then on at 2 Hz (simulated)
            c.mav.request_data_stream_send(1, 1, 6, 0, 0)
            c.drain(0.2)
            with pytest.raises(TimeoutError):
                c.wait("GLOBAL_POSITION_INT", timeout_s=0.5, sysid=1)
            c.mav.request_data_stream_send(1, 1, 6, 2, 1)
            a = c.wait("GLOBAL_POSITION_INT", timeout_s=2, sysid=1).time_boot_ms
            b = c.wait("GLOBAL_POSITION_INT", timeout_s=2, sysid=1).time_boot_ms
            assert b - a == 500
            c.mav.mission_request_list_send(1, 1, 0)
            assert c.wait("MISSION_COUNT", timeout_s=2, sysid=1).count == 0
            c.mav.timesync_send(0, 123456789)
            ts = c.wait("TIMESYNC", timeout_s=2, sysid=1)
            assert ts.ts1 == 123456789 and ts.tc1 > 0
            # SET_MODE (message 11) selects GUIDED, acknowledged as command 11
            c.drain()
            c.mav.set_mode_send(1, 1, 4)
            assert c.wait("COMMAND_ACK", lambda m: m.command == 11, 3, sysid=1).result == 0
            assert c.command(1, 400, 1) == 0
            assert c.command(1, 22, 0, 0, 0, 0, 0, 0, 10) == 0
            c.mav.request_data_stream_send(1, 1, 6, 10, 1)
            _pos(c, 1, lambda m: m.z < -9.9)
            _fly_to(c, 1, (5.0, 5.0, -10.0), tol=0.05)
            # offsets: LOCAL_OFFSET_NED 1 m east, then BODY_NED 1 m forward; the nose turned
            # toward the last target (ArduCopter's WP_YAW_BEHAVIOR default), so forward is east
            _send_local(c, 1, 0.0, 1.0, 0.0, frame=7)
            _pos(c, 1, lambda m: math.dist((m.x, m.y, m.z), (5.0, 6.0, -10.0)) < 0.05)
            c.mav.request_data_stream_send(1, 1, 10, 10, 1)  # EXTRA1: ATTITUDE
            att = c.wait("ATTITUDE", lambda m: abs(m.yaw - math.pi / 2) < 1e-3, 5, sysid=1)
            _send_local(c, 1, 1.0, 0.0, 0.0, frame=8)
            want = (5.0 + math.cos(att.yaw), 6.0 + math.sin(att.yaw), -10.0)
            _pos(c, 1, lambda m: math.dist((m.x, m.y, m.z), want) < 0.05)
            # a velocity setpoint: 2 m/s east
            c.mav.set_position_target_local_ned_send(0, 1, 1, 1, 0x0DC7, 0, 0, 0, 0.0, 2.0, 0.0, 0, 0, 0, 0, 0)
            v = _pos(c, 1, lambda m: abs(m.vy - 2.0) < 0.01)
            assert abs(v.vx) < 0.01 and abs(v.vz) < 0.01
            _pos(c, 1, lambda m: m.y > 9.0)
            _fly_to(c, 1, (5.0, 5.0, -10.0), tol=0.05)
            # RTL: climb to RTL_ALT (set to 15 m; it starts at the vehicle's 10 m layer), fly home, land, disarm
            c.mav.param_set_send(1, 1, b"RTL_ALT", 1500.0, 6)  # ArduPilot casts integers to the float
            c.wait("PARAM_VALUE", lambda m: m.param_id == "RTL_ALT" and m.param_value == 1500.0, 3)
            assert c.command(1, 176, 1, 6) == 0
            c.wait("HEARTBEAT", lambda m: m.custom_mode == 6, 3, sysid=1)
            _pos(c, 1, lambda m: m.z < -14.8, timeout_s=10)
            _pos(c, 1, lambda m: math.hypot(m.x, m.y) < 0.3 and m.z > -14, timeout_s=10)
            c.wait("HEARTBEAT", lambda m: not (m.base_mode & 128), 20, sysid=1)
            p = _pos(c, 1)
            assert math.hypot(p.x, p.y) < 0.3 and p.z == 0.0
        finally:
            c.close()
        code, _ = s.stop()
    assert code == 0


def test_px4_return_to_launch(tmp_path):
    with SitlProcess(["--vehicles", "1", "--persona", "px4", "--speedup", "20", *AT_HOME],
                     log_path=tmp_path / "sitl.log") as s:
        c = MavClient(s.ports.offboard_base)
        try:
            c.wait("HEARTBEAT", timeout_s=5, sysid=1)
            c.mav.param_set_send(1, 1, b"RTL_RETURN_ALT", 12.0, 9)
            c.wait("PARAM_VALUE", lambda m: m.param_id == "RTL_RETURN_ALT" and m.param_value == 12.0, 3)
            assert c.command(1, 400, 1) == 0
            assert c.command(1, 22, 0, 0, 0, 0, math.nan, math.nan, math.nan) == 0
            c.wait("HEARTBEAT", lambda m: m.custom_mode == 50593792 and m.system_status == 4, 10, sysid=1)
            lat = int(round((LAT0 + math.degrees((25.0 - 6.0) / R_M)) * 1e7))  # 6 m south of home
            lon = int(round((LON0 + math.degrees(25.0 / (R_N * math.cos(math.radians(LAT0))))) * 1e7))
            c.mav.command_int_send(1, 1, 6, 192, 0, 0, -1, 1, 0, math.nan, lat, lon, 5.0)
            _pos(c, 1, lambda m: math.dist((m.x, m.y, m.z), (-6.0, 0.0, -5.0)) < 0.05)
            assert c.command(1, 20) == 0
            c.wait("HEARTBEAT", lambda m: m.custom_mode == 84148224, 3, sysid=1)  # RTL
            _pos(c, 1, lambda m: m.z < -11.8, timeout_s=10)
            c.wait("HEARTBEAT", lambda m: not (m.base_mode & 128), 20, sysid=1)
            p = _pos(c, 1)
            assert math.hypot(p.x, p.y) < 0.5 and p.z == 0.0  # home (the fake overshoots; 0.30 m seen)
            c.wait("HEARTBEAT", lambda m: m.custom_mode == 50593792, 3, sysid=1)  # HOLD again, re-armable
        finally:
            c.close()
        code, _ = s.stop()
    assert code == 0


@pytest.mark.parametrize("persona", ["px4", "ardupilot"])
def test_ekf_origin_is_not_home(persona, tmp_path):
    """As real firmware: LOCAL_POSITION_NED and LOCAL_NED targets are relative to the EKF origin
    (GPS_GLOBAL_ORIGIN), here 3 m east and 2 m south of home; HOME_POSITION.x/y is home
    relative to it on PX4 and 0 on ArduPilot; a geodetic target is flown where it says."""
    with SitlProcess(["--vehicles", "1", "--persona", persona, "--speedup", SPEEDUP,
                      "--ekf-origin-east-m", "3", "--ekf-origin-north-m", "-2"],
                     log_path=tmp_path / "sitl.log") as s:
        c = MavClient(s.ports.offboard_base)
        try:
            c.wait("HEARTBEAT", timeout_s=5, sysid=1)
            c.request_streams(1, ids=(32, 33, 242, 245, 49))
            p = _pos(c, 1)
            assert (p.x, p.y, p.z) == (pytest.approx(2.0), pytest.approx(-3.0), 0.0)  # home, from the origin
            home = c.wait("HOME_POSITION", timeout_s=5, sysid=1)
            want = (2.0, -3.0) if persona == "px4" else (0.0, 0.0)
            assert (home.x, home.y) == (pytest.approx(want[0]), pytest.approx(want[1]))
            origin = c.wait("GPS_GLOBAL_ORIGIN", timeout_s=5, sysid=1)
            assert origin.latitude / 1e7 == pytest.approx(LAT0 + math.degrees((25.0 - 2.0) / R_M), abs=2e-7)
            assert origin.longitude / 1e7 == pytest.approx(
                LON0 + math.degrees((25.0 + 3.0) / (R_N * math.cos(math.radians(LAT0)))), abs=2e-7)
            if persona == "ardupilot":
                assert c.command(1, 176, 1, 4) == 0
                assert c.command(1, 400, 1) == 0
                assert c.command(1, 22, 0, 0, 0, 0, 0, 0, 10) == 0
            else:
                assert c.command(1, 400, 1) == 0
                assert c.command(1, 22, 0, 0, 0, 0, math.nan, math.nan, math.nan) == 0
                c.wait("HEARTBEAT", lambda m: m.custom_mode == 50593792 and m.system_status == 4, 10, sysid=1)
                _send_local(c, 1, 0, 0, -5)
                assert c.command(1, 176, 1, 6, 0) == 0
            # LOCAL_NED (0, 0): the EKF origin, 3 m east / 2 m south of home, not home
            _fly_to(c, 1, (0.0, 0.0, -5.0), tol=0.05)
            # at rest there (the fake, like real firmware, still moves when it first comes within 5 cm)
            c.wait("LOCAL_POSITION_NED", lambda m: math.hypot(m.x, m.y) < 0.01 and math.hypot(m.vx, m.vy) < 0.01,
                   30, sysid=1)
            g = c.wait("GLOBAL_POSITION_INT", timeout_s=3, sysid=1)
            assert g.lat / 1e7 == pytest.approx(origin.latitude / 1e7, abs=2e-7)
            assert g.lon / 1e7 == pytest.approx(origin.longitude / 1e7, abs=2e-7)
        finally:
            c.close()
        code, _ = s.stop()
    assert code == 0
