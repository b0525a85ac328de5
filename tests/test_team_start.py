"""``mav-sat start``: a ground station's team command (mav_sat.onboard.start) reaches companions over
real pymavlink sockets on loopback UDP, and their acknowledgements say who has it."""

from __future__ import annotations

import json
import threading
import time

from mav_sat.cli import main
from mav_sat.onboard.link.pymavlink_link import mavlink2_connection
from mav_sat.onboard.start import END, START, TeamCommand, ack_team_command, parse_team_command
from mav_sat.sitl.testing import free_udp_port


def _companion(port: int, sysid: int, key: bytes, got: list[TeamCommand], stop: threading.Event) -> None:
    """A companion's swarm socket that acknowledges team commands (as the controller does)."""
    conn = mavlink2_connection(f"udpin:127.0.0.1:{port}", sysid, 192, key)
    while not stop.is_set():
        msg = conn.recv_match(type="COMMAND_INT", blocking=True, timeout=0.1)
        cmd = parse_team_command(msg, sysid) if msg is not None else None
        if isinstance(cmd, TeamCommand):
            got.append(cmd)
            ack_team_command(conn.mav, cmd, True)
    conn.close()


def test_mav_sat_start_is_acknowledged_by_every_vehicle_and_says_who_is_missing(capsys, tmp_path):
    key_file = tmp_path / "k"
    key_file.write_text("ab" * 32)
    key = bytes.fromhex("ab" * 32)
    ports = [free_udp_port(), free_udp_port()]
    got: list[list[TeamCommand]] = [[], []]
    stop = threading.Event()
    threads = [threading.Thread(target=_companion, args=(p, i + 1, key, got[i], stop)) for i, p in enumerate(ports)]
    for t in threads:
        t.start()
    try:
        time.sleep(0.2)
        at = time.time() + 2.0
        # --timeout-s is a hang bound: the command returns as soon as both have acknowledged
        argv = ["start", "--at", f"{at:.6f}", "--episode", "3", "--vehicles", "2", "--timeout-s", "60",
                "--signing-key", str(key_file), "--json"]
        for p in ports:
            argv += ["--swarm", f"udpout:127.0.0.1:{p}"]
        assert main(argv) == 0
        out = json.loads(capsys.readouterr().out.strip())
        assert out["acknowledged"] == [1, 2] and out["missing"] == []
        for g in got:  # signed with the key, or the companions would not have taken it
            assert g and g[0].kind == START and g[0].episode == 3 and abs(g[0].start_unix_s - at) < 2e-6
        # a team of 3 where vehicle 3 is not there: exit 4, and the line says who is missing
        argv[argv.index("--vehicles") + 1] = "3"
        argv[argv.index("--at") + 1] = "now"
        argv[argv.index("--timeout-s") + 1] = "5"  # waited in full: vehicle 3 never answers
        assert main(argv) == 4  # ExitCode.NO_VEHICLE
        assert json.loads(capsys.readouterr().out.strip())["missing"] == [3]
        # END of the episode, to no one in particular: sent a few times, the companions take it
        argv = ["start", "--end", "--episode", "3", "--signing-key", str(key_file), "--json", "--resend-s", "0.2",
                "--swarm", f"udpout:127.0.0.1:{ports[0]}"]
        assert main(argv) == 0
        # (how many copies fit in its 0.5 s depends on how busy the host is: not asserted)
        assert json.loads(capsys.readouterr().out.strip())["sends"] >= 1
        deadline = time.monotonic() + 30  # bounded wait for the companion's thread
        while time.monotonic() < deadline and not any(c.kind == END for c in got[0]):
            time.sleep(0.05)
        assert any(c.kind == END and c.episode == 3 for c in got[0])
    finally:
        stop.set()
        for t in threads:
            t.join(timeout=5)


def test_mav_sat_start_refuses_bad_input_in_one_line(capsys):
    assert main(["start", "--swarm", "udpout:127.0.0.1:9", "--at", "soon"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "--at must be UNIX seconds, +S or now" in err
    assert main(["start", "--swarm", "udpout:127.0.0.1:9", "--at", "1000"]) == 2  # 1970: not a set clock
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "UNIX seconds" in err
    assert main(["start", "--swarm", "udpout:127.0.0.1:9", "--end", "--arm"]) == 2  # END never arms
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "--arm goes with a START only" in err


def test_mav_sat_start_arm_carries_the_arm_order_signed(capsys, tmp_path):
    """``mav-sat start --arm``: the companion (signed swarm link) gets the START with its arm order."""
    key_file = tmp_path / "k"
    key_file.write_text("cd" * 32)
    port = free_udp_port()
    got: list[TeamCommand] = []
    stop = threading.Event()
    t = threading.Thread(target=_companion, args=(port, 1, bytes.fromhex("cd" * 32), got, stop))
    t.start()
    try:
        time.sleep(0.2)
        argv = ["start", "--arm", "--at", "+1", "--vehicles", "1", "--timeout-s", "60", "--signing-key", str(key_file),
                "--json", "--swarm", f"udpout:127.0.0.1:{port}"]
        assert main(argv) == 0
        out = json.loads(capsys.readouterr().out.strip())
        assert out["acknowledged"] == [1] and out["arm"] is True
        assert got and got[0].kind == START and got[0].arm
    finally:
        stop.set()
        t.join(timeout=5)
