"""What real PX4 SIH and ArduCopter SITL do at boot, pinned for the controller that will fly them.

Each test starts a fresh autopilot in a network namespace of its own (see firmware_fixtures) and
talks to it with plain pymavlink, as a ground station (245/190) on its companion link. Skipped with
one line where the firmware is not installed (docs/real-autopilots.md says how to build it).
"""

from __future__ import annotations

import time

import pytest
from firmware_fixtures import connect
from firmware_helpers import M, collect, command_long, request_interval, wait_for

pytestmark = pytest.mark.firmware


def _own(msgs: list, sysid: int) -> list:
    return [m for m in msgs if m.get_type() != "BAD_DATA" and m.get_srcSystem() == sysid]


def test_px4_sih_heartbeat_sysid_and_telemetry_unprompted(px4_sih):
    conn = connect(px4_sih)
    hb = wait_for(conn, "HEARTBEAT", 5, lambda m: m.get_srcSystem() == px4_sih.sysid)
    assert hb.autopilot == M.MAV_AUTOPILOT_PX4 and hb.type == M.MAV_TYPE_QUADROTOR
    assert px4_sih.sysid == px4_sih.instance + 1
    types = {m.get_type() for m in _own(collect(conn, 3.0), px4_sih.sysid)}
    assert {"LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "SYSTEM_TIME", "EXTENDED_SYS_STATE"} <= types
    # SITL's SYSTEM_TIME carries the host's UNIX clock (the lockstep clock only drives time_boot_ms)
    st = wait_for(conn, "SYSTEM_TIME", 5)
    assert st.time_unix_usec > 0
    assert abs(st.time_unix_usec / 1e6 - time.time()) < 5.0
    # HOME_POSITION gives home's offset in the local (EKF-origin) frame: x/y/z present and finite
    home = wait_for(conn, "HOME_POSITION", 20)
    assert home is not None, "PX4 sent no HOME_POSITION within 20 s"
    lpos = wait_for(conn, "LOCAL_POSITION_NED", 5)
    assert abs(lpos.x - home.x) < 1.0 and abs(lpos.y - home.y) < 1.0  # on the ground, at home
    conn.close()


def test_arducopter_streams_nothing_until_asked_and_request_data_stream_resets_its_group(arducopter):
    conn = connect(arducopter)
    sysid = arducopter.sysid
    hb = wait_for(conn, "HEARTBEAT", 5, lambda m: m.get_srcSystem() == sysid)
    assert hb.autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA and hb.type == M.MAV_TYPE_QUADROTOR
    assert {m.get_type() for m in _own(collect(conn, 3.0), sysid)} == {"HEARTBEAT"}
    # SET_MESSAGE_INTERVAL works per message: RAW_IMU (group RAW_SENSORS), ATTITUDE (group EXTRA1)
    assert request_interval(conn, M.MAVLINK_MSG_ID_RAW_IMU, 10) == M.MAV_RESULT_ACCEPTED
    assert request_interval(conn, M.MAVLINK_MSG_ID_ATTITUDE, 10) == M.MAV_RESULT_ACCEPTED
    collect(conn, 0.5)
    before = [m.get_type() for m in _own(collect(conn, 2.0), sysid)]
    assert before.count("RAW_IMU") >= 10 and before.count("ATTITUDE") >= 10
    # REQUEST_DATA_STREAM(RAW_SENSORS, stop) resets every message of that group, including the
    # interval just set for RAW_IMU; ATTITUDE (another group) keeps its interval.
    conn.mav.request_data_stream_send(sysid, 1, M.MAV_DATA_STREAM_RAW_SENSORS, 0, 0)
    collect(conn, 0.5)
    after = [m.get_type() for m in _own(collect(conn, 2.0), sysid)]
    assert after.count("RAW_IMU") == 0
    assert after.count("ATTITUDE") >= 10
    # ... and a start at 1 Hz on EXTRA1 replaces ATTITUDE's 10 Hz by the group's rate
    conn.mav.request_data_stream_send(sysid, 1, M.MAV_DATA_STREAM_EXTRA1, 1, 1)
    collect(conn, 0.5)
    slow = [m.get_type() for m in _own(collect(conn, 3.0), sysid)]
    assert 1 <= slow.count("ATTITUDE") <= 5
    conn.close()


def test_arducopter_local_position_is_relative_to_the_ekf_origin_and_system_time_is_gps_time(arducopter):
    conn = connect(arducopter)
    for msg_id, hz in ((M.MAVLINK_MSG_ID_SYSTEM_TIME, 2), (M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 5),
                       (M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 5), (M.MAVLINK_MSG_ID_HOME_POSITION, 1),
                       (M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, 1)):
        assert request_interval(conn, msg_id, hz) == M.MAV_RESULT_ACCEPTED
    st0 = wait_for(conn, "SYSTEM_TIME", 5)
    assert st0.time_unix_usec == 0  # no UNIX time before the (simulated) GPS has one
    home = wait_for(conn, "HOME_POSITION", 90)
    assert home is not None, "no HOME_POSITION within 90 s"
    assert (home.x, home.y, home.z) == (0.0, 0.0, 0.0)  # ArduPilot never fills home's local offset
    origin = wait_for(conn, "GPS_GLOBAL_ORIGIN", 10)
    assert origin is not None and abs(origin.latitude - home.latitude) < 100  # origin = where the EKF began
    st = wait_for(conn, "SYSTEM_TIME", 10, lambda m: m.time_unix_usec > 0)
    assert st is not None, "SYSTEM_TIME.time_unix_usec stayed 0 after GPS"
    if arducopter.speedup == 1:  # GPS time starts at the host's clock and runs with simulated time
        assert abs(st.time_unix_usec / 1e6 - time.time()) < 5.0
    lpos = wait_for(conn, "LOCAL_POSITION_NED", 60)
    assert lpos is not None and abs(lpos.x) < 1.0 and abs(lpos.y) < 1.0
    # A position target can also be fetched once: HOME_POSITION on request (MAV_CMD_REQUEST_MESSAGE)
    assert command_long(conn, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION) == M.MAV_RESULT_ACCEPTED
    conn.close()
