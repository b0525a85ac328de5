"""The links' boundary: malformed, hostile or unsigned MAVLink is dropped and counted, never
acted on. Real sockets on loopback, a pymavlink "attacker" on the other end; no sitl needed.
"""

from __future__ import annotations

import math
import socket
import time

import pytest

from mav_sat.onboard.controller.loop import placement_for_home
from mav_sat.onboard.link.base import LinkError, VehicleState, check_message
from mav_sat.onboard.link.mavsdk_link import DirectMessage
from mav_sat.onboard.link.pymavlink_link import PymavlinkLink, mavlink2_connection
from mav_sat.onboard.link.validate import connection_for
from mav_sat.onboard.swarm import PeerTable, SwarmLink, icao_address
from mav_sat.sitl.testing import free_udp_port


def test_a_peers_lattice_cell_comes_with_its_report_and_stands_for_it_in_the_state():
    """Two real swarm links: the sender's report of decision 1003 (3 copies) carries its lattice
    cell (POSITION_TARGET_GLOBAL_INT before the marker); the receiver's state position of that
    peer is the cell for that decision, and where it really is (GLOBAL_POSITION_INT) for any
    other."""
    port_a = free_udp_port()
    place = placement_for_home(47.397742, 8.545594, 488.0, (25.0, 25.0))
    table = PeerTable(own_sysid=1, n_agents=2, stale_s=2.0)
    rx = SwarmLink(f"udpin:127.0.0.1:{port_a}", 1, table, place)
    tx = SwarmLink(f"udpout:127.0.0.1:{port_a}", 2, PeerTable(own_sysid=2, n_agents=2), place)
    try:
        lat, lon, _ = place.area_to_geodetic(26.8, 27.3, 0.0)  # one decision behind its cell
        tx.send_position(float(lat), float(lon), 498.0, 10.0, (0.0, 0.0, 0.0), 5000, None)
        tx.send_reports([(7, 30.0, 31.0, 0.5, 0.0)], 1003, 5000, cell=(28.0, 28.0, 13.0), copies=3)
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline and rx.received["NAMED_VALUE_INT"] < 3:
            rx.poll(5.0, 0.05)
        for t in ("ADSB_VEHICLE", "POSITION_TARGET_GLOBAL_INT", "NAMED_VALUE_INT"):
            assert tx.sent[t] == 3 and rx.received[t] == 3, t
        pts, _ = table.reports(1003)  # three copies, one report
        assert len(pts) == 1 and abs(pts[0][0] - 30.0) < 0.01 and abs(pts[0][1] - 31.0) < 0.01
        cx, cy = table.state_positions(1003, 5.0)[2]
        assert abs(cx - 28.0) < 0.01 and abs(cy - 28.0) < 0.01
        x, y = table.state_positions(1004, 5.0)[2]  # no cell for that decision: where it is
        assert abs(x - 26.8) < 0.01 and abs(y - 27.3) < 0.01
        assert table.state_positions(1003, 9.0) == {}  # a peer gone silent is in no state
    finally:
        tx.close()
        rx.close()


KEY = bytes(range(32))
OTHER_KEY = bytes(range(1, 33))




def _sender(port: int, sysid: int, compid: int, key: bytes | None = None):
    return mavlink2_connection(f"udpout:127.0.0.1:{port}", sysid, compid, key)


def _poll_until(link, pred, timeout_s=3.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        link.poll(0.05)
        if pred():
            return True
    return False


def test_hostile_autopilot_traffic_is_dropped_and_counted():
    port = free_udp_port()
    link = PymavlinkLink(f"udpin:127.0.0.1:{port}", sysid=1)
    link.open()
    good = _sender(port, 1, 1)
    wrong_sys = _sender(port, 7, 1)
    wrong_comp = _sender(port, 1, 55)
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        raw.sendto(b"\xfd\x09garbage-not-mavlink" * 3, ("127.0.0.1", port))
        _poll_until(link, lambda: link.state.dropped["bad_data"] > 0, 1.0)
        wrong_sys.mav.heartbeat_send(2, 12, 129, 393216, 4, 3)
        wrong_sys.mav.local_position_ned_send(1000, 99.0, 99.0, -10.0, 0, 0, 0)
        wrong_comp.mav.local_position_ned_send(1000, 99.0, 99.0, -10.0, 0, 0, 0)
        good.mav.local_position_ned_send(1000, math.nan, 1.0, -10.0, 0, 0, 0)
        good.mav.local_position_ned_send(1000, 1e9, 1.0, -10.0, 0, 0, 0)
        good.mav.obstacle_distance_send(1000, 0, [65535] * 72, 0, 10, 500, 5.0, 0.0, 1)  # wrong component
        good.mav.heartbeat_send(2, 12, 1, 50593792, 3, 3)
        good.mav.local_position_ned_send(2000, 3.0, -2.0, -10.0, 0, 0, 0)
        assert _poll_until(link, lambda: link.state.ned is not None and link.state.heartbeat_wall_s is not None)
        s = link.state
        assert s.ned == (3.0, -2.0, -10.0)
        assert s.time_s == 2.0 and s.autopilot == 12 and not s.armed
        # (the parser resynchronises after the garbage, which may swallow the next frame)
        assert s.dropped["wrong_sysid"] >= 1
        assert s.dropped["wrong_compid"] >= 2
        assert s.dropped["non_finite"] == 1 and s.dropped["absurd"] == 1
        assert s.dropped["bad_data"] >= 1
        # only the real autopilot gets what we send (pymavlink's udpin answers every sender)
        assert {a[1] for a in link.conn.clients} == {good.port.getsockname()[1]}
    finally:
        raw.close()
        for c in (good, wrong_sys, wrong_comp):
            c.close()
        link.close()


def test_signed_link_ignores_unsigned_and_wrongly_signed_traffic():
    port = free_udp_port()
    link = PymavlinkLink(f"udpin:127.0.0.1:{port}", sysid=1, signing_key=KEY)
    link.open()
    unsigned = _sender(port, 1, 1)
    wrong = _sender(port, 1, 1, OTHER_KEY)
    right = _sender(port, 1, 1, KEY)
    try:
        unsigned.mav.local_position_ned_send(1000, 5.0, 5.0, -10.0, 0, 0, 0)
        wrong.mav.local_position_ned_send(1000, 6.0, 6.0, -10.0, 0, 0, 0)
        assert _poll_until(link, lambda: link.state.dropped["bad_data"] >= 2, 10.0)  # both seen, both refused
        assert link.state.ned is None
        right.mav.local_position_ned_send(1000, 7.0, 7.0, -10.0, 0, 0, 0)
        assert _poll_until(link, lambda: link.state.ned is not None)
        assert link.state.ned == (7.0, 7.0, -10.0)
        # what the link sends is signed: a receiver with the key accepts it, one without refuses
        link.send_position_ned(1.0, 2.0, -10.0)
        m = right.recv_match(type="SET_POSITION_TARGET_LOCAL_NED", blocking=True, timeout=10.0)
        assert m is not None and m._signed
    finally:
        for c in (unsigned, wrong, right):
            c.close()
        link.close()


def test_swarm_link_drops_what_is_not_a_teammates_report():
    port = free_udp_port()
    table = PeerTable(own_sysid=1, n_agents=3, stale_s=2.0)
    place = placement_for_home(47.397742, 8.545594, 488.0, (25.0, 25.0))
    swarm = SwarmLink(f"udpin:127.0.0.1:{port}", 1, table, place)
    lat, lon, _ = place.area_to_geodetic(30.0, 27.0, 0.0)
    lat7, lon7 = int(round(float(lat) * 1e7)), int(round(float(lon) * 1e7))
    peer = _sender(port, 2, 1)
    peer_ctl = _sender(port, 2, 192)
    stranger = _sender(port, 42, 1)
    try:
        stranger.mav.global_position_int_send(0, lat7, lon7, 498000, 10000, 0, 0, 0, 0)
        peer.mav.global_position_int_send(0, 95 * 10**7, lon7, 498000, 10000, 0, 0, 0, 0)  # |lat| > 90
        peer_ctl.mav.adsb_vehicle_send(icao_address(3, 1), lat7, lon7, 1, 0, 0, 0, 0, b"X", 14, 0, 1, 0)
        peer_ctl.mav.adsb_vehicle_send(icao_address(2, 1), lat7, lon7, 1, 0, 0, 0, 0, b"X", 9, 0, 1, 0)
        peer.mav.global_position_int_send(0, lat7, lon7, 498000, 10000, 0, 0, 0, 0)
        peer_ctl.mav.adsb_vehicle_send(icao_address(2, 4), lat7, lon7, 1, 0, 0, 0, 0, b"T", 14, 0, 1, 0)
        peer_ctl.mav.named_value_int_send(0, b"MS_RPT", 1001)
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline and 1001 not in table.peers[2].reports:
            swarm.poll(1.0, 0.05)
        pos = table.fresh_positions(1.0)
        assert set(pos) == {2}
        assert abs(pos[2][0] - 30.0) < 0.01 and abs(pos[2][1] - 27.0) < 0.01
        pts, _ = table.reports(1001)
        assert len(pts) == 1 and abs(pts[0][0] - 30.0) < 0.01
        assert swarm.dropped["wrong_sysid"] == 1
        assert swarm.dropped["absurd"] == 1
        assert swarm.dropped["bad_report"] == 1 and swarm.dropped["adsb_not_a_track"] == 1
    finally:
        for c in (peer, peer_ctl, stranger):
            c.close()
        swarm.close()


def test_check_message_on_mavsdk_style_messages():
    st = VehicleState(sysid=2)
    ok = DirectMessage("LOCAL_POSITION_NED", 2, 1, {"time_boot_ms": 5, "x": 1.0, "y": 2.0, "z": -3.0,
                                                   "vx": 0.0, "vy": 0.0, "vz": 0.0})
    assert check_message(ok, st) == ""
    assert check_message(DirectMessage("LOCAL_POSITION_NED", 3, 1, ok.__dict__), st) == "wrong_sysid"
    nan = DirectMessage("LOCAL_POSITION_NED", 2, 1, {**ok.__dict__, "x": float("nan")})
    assert check_message(nan, st) == "non_finite"
    ann = DirectMessage("NAMED_VALUE_INT", 2, 1, {"time_boot_ms": 1, "value": 0, "name": "EP_START"})
    assert check_message(ann, st) == "wrong_compid"  # only the world's component announces


@pytest.mark.parametrize("url,want", [("udpin:127.0.0.1:14540", "udpin://127.0.0.1:14540"),
                                      ("udpin://0.0.0.0:14540", "udpin://0.0.0.0:14540"),
                                      ("tcp:127.0.0.1:5760", "tcpout://127.0.0.1:5760"),
                                      ("/dev/ttyAMA0,921600", "serial:///dev/ttyAMA0:921600")])
def test_mavsdk_url_from_a_pymavlink_connection_string(url, want):
    assert connection_for("mavsdk", url) == want


def _recv_all(conn, seconds):
    out = []
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        m = conn.recv_match(blocking=True, timeout=0.05)
        if m is not None:
            out.append(m)
    return out


def test_companion_heartbeat_learnt_sysid_and_set_message_interval_only():
    """Issue 11, mismatches 10, 11, 14: the companion's own 1 Hz ONBOARD_CONTROLLER HEARTBEAT
    under the sysid learnt from the autopilot's; telemetry asked for with SET_MESSAGE_INTERVAL
    only (ArduPilot's REQUEST_DATA_STREAM would reset a whole group)."""
    port = free_udp_port()
    link = PymavlinkLink(f"udpin:127.0.0.1:{port}", sysid=0, flavour="ardupilot")
    ap = _sender(port, 3, 1)
    try:
        link.open()
        ap.mav.heartbeat_send(2, 3, 81, 0, 3, 3)
        link.connect(3.0)
        assert link.state.sysid == 3
        link.request_telemetry()
        got = []

        def seen() -> tuple[list, set[int]]:
            return ([m for m in got if m.get_type() == "HEARTBEAT"],
                    {int(m.param1) for m in got if m.get_type() == "COMMAND_LONG" and m.command == 511})

        # until two heartbeats came (bounded): a busy host delays them, it cannot make a test
        # that waits for a count fail; the rate is checked against the time the polls took
        t_first = time.monotonic()
        deadline = t_first + 60.0
        while time.monotonic() < deadline and (len(seen()[0]) < 2 or not {2, 30, 32, 33, 245} <= seen()[1]):
            ap.mav.heartbeat_send(2, 3, 81, 0, 3, 3)
            link.poll(0.1)
            got.extend(_recv_all(ap, 0.05))
        polled_s = time.monotonic() - t_first
        hbs, intervals = seen()
        assert 2 <= len(hbs) <= 1 + polled_s  # 1 Hz at most: the first at once, then one a second
        assert all((m.type, m.autopilot, m.get_srcSystem(), m.get_srcComponent()) == (18, 8, 3, 192) for m in hbs)
        assert not [m for m in got if m.get_type() == "REQUEST_DATA_STREAM"]
        assert {2, 30, 32, 33, 245} <= intervals  # SYSTEM_TIME, ATTITUDE, LOCAL/GLOBAL position, landed
    finally:
        ap.close()
        link.close()


def test_no_heartbeat_from_our_sysid_names_the_one_that_is_there():
    port = free_udp_port()
    link = PymavlinkLink(f"udpin:127.0.0.1:{port}", sysid=2)
    ap = _sender(port, 1, 1)
    try:
        link.open()
        for _ in range(5):
            ap.mav.heartbeat_send(2, 12, 1, 0, 3, 3)
        with pytest.raises(LinkError, match=r"system\(s\) \[1\].*autopilot_sysid"):
            link.connect(1.0)
    finally:
        ap.close()
        link.close()


def test_unix_stamped_body_frame_scan_mapped_through_system_time_and_turned_by_yaw():
    """Issue 11, mismatches 4 and 5: an OBSTACLE_DISTANCE stamped in UNIX time (as ArduPilot
    reads it) does not move the autopilot clock; it is placed on it through SYSTEM_TIME, and a
    BODY_FRD scan is turned by the vehicle's heading at its time."""
    port = free_udp_port()
    link = PymavlinkLink(f"udpin:127.0.0.1:{port}", sysid=1)
    link.open()
    ap = _sender(port, 1, 1)
    sensor = _sender(port, 1, 158)
    unix0 = 1_765_000_000.0
    try:
        ap.mav.system_time_send(int(unix0 * 1e6), 100_000)
        ap.mav.attitude_send(100_000, 0.0, 0.0, math.pi / 2, 0.0, 0.0, 0.0)  # nose east
        ap.mav.global_position_int_send(100_000, 473977420, 85455940, 498000, 10000, 0, 0, 0, 9000)
        assert _poll_until(link, lambda: link.state.geodetic is not None and link.state.unix_minus_boot_s is not None)
        dist = [65535] * 72
        dist[0] = 300  # 3 m, dead ahead
        sensor.mav.obstacle_distance_send(int((unix0 + 0.25) * 1e6), 0, dist, 0, 10, 500, 5.0, -2.5, 12)
        scans = []
        deadline = time.monotonic() + 3.0
        while not scans and time.monotonic() < deadline:
            scans.extend(link.poll(0.05))
        (scan,) = scans
        assert scan.time_s == pytest.approx(100.25)
        assert link.state.time_s == pytest.approx(100.0)  # the sensor's clock never moves the autopilot's
        (rng, bearing), = scan.returns
        assert rng == pytest.approx(3.0) and bearing == pytest.approx(math.pi / 2, abs=math.radians(2.5))
        assert scan.pose is not None and scan.pose[3] == pytest.approx(math.pi / 2)
        assert scan.decoded.n_unknown == 71
    finally:
        for c in (ap, sensor):
            c.close()
        link.close()


def test_unsigned_frames_accepted_only_where_configured():
    port = free_udp_port()
    link = PymavlinkLink(f"udpin:127.0.0.1:{port}", sysid=1, signing_key=KEY, accept_unsigned=True)
    link.open()
    unsigned = _sender(port, 1, 1)
    try:
        unsigned.mav.local_position_ned_send(1000, 5.0, 5.0, -10.0, 0, 0, 0)
        assert _poll_until(link, lambda: link.state.ned == (5.0, 5.0, -10.0))
    finally:
        unsigned.close()
        link.close()


def test_timesync_maps_unix_time_when_the_autopilot_has_none():
    """Issue 11, mismatch 3: no GPS time (SYSTEM_TIME says 0): the companion's TIMESYNC round
    trip places this computer's UNIX clock on the autopilot's boot clock."""
    port = free_udp_port()
    link = PymavlinkLink(f"udpin:127.0.0.1:{port}", sysid=1)
    ap = _sender(port, 1, 1)
    boot0 = time.monotonic() - 42.0  # the autopilot booted 42 s ago
    try:
        link.open()
        ap.mav.heartbeat_send(2, 12, 1, 0, 3, 3)
        ap.mav.system_time_send(0, 42_000)  # no UNIX time yet
        link.connect(3.0)
        t_first = time.monotonic()
        deadline = t_first + 60.0
        while link.state.timesync_unix_minus_boot_s is None and time.monotonic() < deadline:
            link.poll(0.05)
            for m in _recv_all(ap, 0.05):
                if m.get_type() == "TIMESYNC" and m.tc1 == 0:  # answer as an autopilot does
                    ap.mav.timesync_send(int((time.monotonic() - boot0) * 1e9), m.ts1)
        exchange_s = time.monotonic() - t_first
        assert link.state.unix_minus_boot_s is None
        # the round trip's midpoint is off by at most half the round trip, which lies within the
        # exchange above: an error bound from what happened, not a time a busy host could exceed
        m0 = time.monotonic()
        boot = link.state.unix_to_boot_s(time.time())
        m1 = time.monotonic()
        assert m0 - boot0 - exchange_s / 2 - 1e-3 <= boot <= m1 - boot0 + exchange_s / 2 + 1e-3, (boot, m0, m1)
    finally:
        ap.close()
        link.close()


def test_mavsdk_companion_heartbeat_is_an_onboard_controller_of_the_vehicle():
    """Issue 11: PX4 notices a mission computer by an ONBOARD_CONTROLLER HEARTBEAT from the
    vehicle's system; mavsdk's default (a ground station: MAV_TYPE_GCS, 245/190) is not one.
    A pymavlink stand-in autopilot (sysid 1, PX4) on the other end records what comes."""
    pytest.importorskip("mavsdk")
    from mav_sat.onboard.link.mavsdk_link import MavsdkLink

    port = free_udp_port()
    ap = _sender(port, 1, 1)
    link = MavsdkLink(f"udpin:127.0.0.1:{port}", sysid=1)
    got = []
    try:
        import threading

        stop = threading.Event()

        def autopilot():  # 2 Hz HEARTBEAT (quadrotor, PX4), and whatever comes back
            while not stop.is_set():
                ap.mav.heartbeat_send(2, 12, 81, 0, 3, 3)
                got.extend(_recv_all(ap, 0.5))
        t = threading.Thread(target=autopilot, daemon=True)
        t.start()
        link.connect(10.0)
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and len([m for m in got if m.get_type() == "HEARTBEAT"]) < 3:
            link.poll(0.1)
        stop.set()
        t.join(5.0)
    finally:
        link.close()
        ap.close()
    hbs = [(m.get_srcSystem(), m.get_srcComponent(), m.type) for m in got if m.get_type() == "HEARTBEAT"]
    assert len(hbs) >= 3, hbs
    assert set(hbs) == {(1, 191, 18)}, hbs  # MAV_TYPE_ONBOARD_CONTROLLER from system 1, component 191
