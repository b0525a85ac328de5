"""The team start (mav_sat.onboard.start) and ``mav-sat start``: real pymavlink on loopback UDP."""

from __future__ import annotations

import json
import socket
import threading
import time

import pytest

from mav_sat.cli import main
from mav_sat.onboard.link.pymavlink_link import mavlink2_connection
from mav_sat.onboard.start import TeamStart, UnixClockMap, ack_team_start, decode_team_start, send_team_start


def _free_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def _pair(key=None):
    port = _free_port()
    rx = mavlink2_connection(f"udpin:127.0.0.1:{port}", 1, 192, key)
    tx = mavlink2_connection(f"udpout:127.0.0.1:{port}", 255, 190, key)
    return tx, rx


@pytest.mark.parametrize("unix_s", [1_800_000_000.25, 2**31 + 12.5, 2**32 - 1.000001])
def test_team_start_round_trips_through_pymavlink_to_the_microsecond(unix_s):
    tx, rx = _pair()
    send_team_start(tx, TeamStart(7, unix_s, 1.0))
    msg = rx.recv_match(type="COMMAND_INT", blocking=True, timeout=2.0)
    got = decode_team_start(msg)
    assert got is not None and got.episode == 7 and got.dt_s == 1.0
    assert abs(got.start_unix_s - unix_s) < 1.5e-6  # past 2**31 s too (uint32 seconds in the int32 x)
    tx.close()
    rx.close()


def test_other_command_ints_and_bad_values_are_not_a_team_start():
    tx, rx = _pair()
    tx.mav.command_int_send(0, 0, 2, 31011, 0, 0, 1.0, 0, 0, 0, 1_800_000_000, 0, 0)  # another user command
    tx.mav.command_int_send(0, 0, 2, 31010, 0, 0, 1.5, 0, 0, 0, 1_800_000_000, 0, 0)  # episode not an integer
    tx.mav.command_int_send(0, 0, 2, 31010, 0, 0, 1.0, 0, 0, 0, 1_800_000_000, 1_000_000, 0)  # usec out of range
    tx.mav.command_int_send(0, 0, 0, 31010, 0, 0, 1.0, 0, 0, 0, 1_800_000_000, 0, 0)  # a coordinate frame
    got = [rx.recv_match(type="COMMAND_INT", blocking=True, timeout=2.0) for _ in range(4)]
    assert all(m is not None for m in got) and [decode_team_start(m) for m in got] == [None] * 4
    with pytest.raises(ValueError, match="episode"):
        TeamStart(-1, 1_800_000_000.0)
    with pytest.raises(ValueError, match="UNIX seconds"):
        TeamStart(0, float("nan"))
    tx.close()
    rx.close()


def test_unix_clock_map_needs_unix_time_and_maps_by_the_latest_offset():
    m = UnixClockMap()
    assert not m.update(0, 5_000)  # ArduPilot before GPS time: no UNIX time
    with pytest.raises(RuntimeError, match="SYSTEM_TIME"):
        m.to_boot_s(1_800_000_000.0)
    assert m.update(1_800_000_010_000_000, 12_000)
    assert m.to_boot_s(1_800_000_013.5) == pytest.approx(15.5)


def _companion(port, sysid, key, got, stop):
    """A companion's swarm socket that acknowledges team starts (as the controller does)."""
    conn = mavlink2_connection(f"udpin:127.0.0.1:{port}", sysid, 192, key)
    while not stop.is_set():
        msg = conn.recv_match(type="COMMAND_INT", blocking=True, timeout=0.1)
        start = decode_team_start(msg) if msg is not None else None
        if start is not None:
            got.append(start)
            ack_team_start(conn, msg)
    conn.close()


def test_mav_sat_start_is_acknowledged_by_every_vehicle_and_says_who_is_missing(capsys, tmp_path):
    key_file = tmp_path / "k"
    key_file.write_text("ab" * 32)
    key = bytes.fromhex("ab" * 32)
    ports = [_free_port(), _free_port()]
    got: list[list[TeamStart]] = [[], []]
    stop = threading.Event()
    threads = [threading.Thread(target=_companion, args=(p, i + 1, key, got[i], stop)) for i, p in enumerate(ports)]
    for t in threads:
        t.start()
    try:
        time.sleep(0.2)
        at = time.time() + 2.0
        argv = ["start", "--at", f"{at:.6f}", "--episode", "3", "--vehicles", "2", "--timeout", "3",
                "--signing-key", str(key_file), "--json"]
        for p in ports:
            argv += ["--swarm", f"udpout:127.0.0.1:{p}"]
        assert main(argv) == 0
        out = json.loads(capsys.readouterr().out.strip())
        assert out["acknowledged"] == [1, 2] and out["missing"] == []
        for g in got:
            assert g and g[0].episode == 3 and abs(g[0].start_unix_s - at) < 2e-6
        # a team of 3 where vehicle 3 is not there: exit 1, and the line says who is missing
        argv[argv.index("--vehicles") + 1] = "3"
        argv[argv.index("--at") + 1] = "now"
        argv[argv.index("--timeout") + 1] = "1"
        assert main(argv) == 1
        assert json.loads(capsys.readouterr().out.strip())["missing"] == [3]
    finally:
        stop.set()
        for t in threads:
            t.join(timeout=5)


def test_mav_sat_start_refuses_bad_input_in_one_line(capsys):
    assert main(["start", "--swarm", "udpout:127.0.0.1:9", "--at", "soon"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "--at must be UNIX seconds, +S or now" in err
