"""Faults on demand (per link: loss, delay, duplication, corruption; heartbeat kill; sensor
blackout) and MAVLink 2 signing (a client without the key can neither arm nor move)."""

from __future__ import annotations

import json
import socket
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from mav_sat.sitl.link import signing_timestamp
from mav_sat.sitl.testing import MavClient, SitlProcess, port_block

pytestmark = pytest.mark.integration


def test_link_faults_heartbeat_kill_and_sensor_blackout(tmp_path):
    args = ["--vehicles", "3", "--persona", "px4", "--speedup", "10",
            "--fault", "offboard@0:delay_ms=2000,dup=1", "--fault", "offboard@1:loss=1",
            "--fault", "gcs:corrupt=1", "--fault", "swarm@2:loss=1", "--fault", "ranging@2:loss=1",
            "--kill-heartbeat", "2@3", "--sensor-blackout", "0@2-4", "--hub-positions"]
    # every client listens before the sitl starts: vehicle 2's heartbeats of t = 0..3 s (simulated)
    # last 0.3 s of wall time, however slowly the sitl's process starts on a busy host
    ports = port_block()
    c0 = MavClient(ports.offboard_base)
    c1 = MavClient(ports.offboard_base + 1)
    c2 = MavClient(ports.offboard_base + 2)
    gcs = MavClient(ports.gcs)
    sw0 = MavClient(ports.swarm_base)
    sw2 = MavClient(ports.swarm_base + 2)
    with SitlProcess(args, ports=ports, log_path=tmp_path / "sitl.log") as s:
        try:
            # vehicle 2: heartbeats stop at t = 3 s, the rest of its telemetry goes on
            c2.wait("HEARTBEAT", timeout_s=10, sysid=3)
            c2.wait("GLOBAL_POSITION_INT", lambda m: m.time_boot_ms > 3500, 5, sysid=3)
            c2.drain()
            with pytest.raises(TimeoutError):
                c2.wait("HEARTBEAT", timeout_s=0.5, sysid=3)
            c2.wait("GLOBAL_POSITION_INT", timeout_s=10, sysid=3)
            with pytest.raises(TimeoutError):  # ranging@2 loss = 1
                c2.wait("OBSTACLE_DISTANCE", timeout_s=0.5)
            # vehicle 0: everything arrives twice and 2 s (simulated) late. Vehicle 2's link has no
            # delay: its next message after a delayed one of vehicle 0 arrived was sent at a simulated
            # time >= that message's time + 2 s, whatever the host's load; a busy host can only add to
            # the lag, so the smallest of 5 is the delay (plus a tick or a telemetry period)
            lags = []
            for _ in range(5):
                c0.drain()
                t0 = c0.wait("GLOBAL_POSITION_INT", timeout_s=10, sysid=1).time_boot_ms
                c2.drain()
                t2 = c2.wait("GLOBAL_POSITION_INT", timeout_s=10, sysid=3).time_boot_ms
                lags.append(t2 - t0)
            assert 1990 <= min(lags) <= 2600, lags
            seqs = []
            while len(seqs) < 20:
                m = c0.wait("GLOBAL_POSITION_INT", timeout_s=10, sysid=1)
                seqs.append((m.get_seq(), m.time_boot_ms))
            assert len(set(seqs)) <= len(seqs) // 2 + 1  # duplicates
            # vehicle 0's sensor: a gap from 2 s to 4 s
            stamps = []
            deadline = time.monotonic() + 3
            while time.monotonic() < deadline:
                m = c0.conn.recv_match(type="OBSTACLE_DISTANCE", blocking=True, timeout=0.1)
                if m is not None:
                    stamps.append(m.time_usec)
            assert stamps and not any(2_000_000 <= t <= 4_000_000 for t in stamps)
            # vehicle 1: total loss
            c1.drain()
            with pytest.raises(TimeoutError):
                c1.wait(["HEARTBEAT", "GLOBAL_POSITION_INT"], timeout_s=0.5)
            # the ground station gets only corrupt frames
            with pytest.raises(TimeoutError):
                gcs.wait(["HEARTBEAT", "GLOBAL_POSITION_INT", "SYS_STATUS"], timeout_s=0.5)
            # swarm: companion 2 hears nothing, companion 0 hears vehicles 1 and 2
            seen = {sw0.wait("GLOBAL_POSITION_INT", timeout_s=10).get_srcSystem() for _ in range(10)}
            assert seen == {2, 3}
            with pytest.raises(TimeoutError):
                sw2.wait("GLOBAL_POSITION_INT", timeout_s=0.5)
        finally:
            for c in (c0, c1, c2, gcs, sw0, sw2):
                c.close()
        code, out = s.stop()
    assert code == 0
    links = json.loads(out)["links"]
    assert links["gcs"]["tx_corrupted"] > 0 and links["offboard[1]"]["tx_dropped_fault"] > 0
    assert links["offboard[0]"]["tx_duplicated"] > 0


def test_signing_rejects_clients_without_the_key(tmp_path):
    key = bytes(range(100, 132))
    key_file = tmp_path / "key.hex"
    key_file.write_text(key.hex())
    with SitlProcess(["--vehicles", "1", "--persona", "ardupilot", "--speedup", "10",
                      "--signing-key", str(key_file), "--ekf-origin-east-m", "3", "--ekf-origin-north-m", "-2"],
                     log_path=tmp_path / "sitl.log") as s:
        port = s.ports.offboard_base
        intruder = MavClient(port)
        try:
            hb = intruder.wait("HEARTBEAT", timeout_s=5, sysid=1)
            assert hb.get_header().incompat_flags & 1  # our telemetry is signed
            for cmd in [(176, 1, 4), (400, 1), (22, 0, 0, 0, 0, 0, 0, 10)]:
                with pytest.raises(TimeoutError):
                    intruder.command(1, *cmd, timeout_s=0.7)
            for _ in range(20):
                intruder.mav.set_position_target_local_ned_send(0, 1, 1, 1, 0x0DF8, 5, 5, -10, 0, 0, 0, 0, 0, 0, 0, 0)
            # a client with a wrong key is rejected too
            intruder.conn.setup_signing(bytes(32), sign_outgoing=True)
            with pytest.raises(TimeoutError):
                intruder.command(1, 400, 1, timeout_s=0.7)
        finally:
            intruder.close()
        owner = MavClient(port, signing_key=key)
        try:
            hb = owner.wait("HEARTBEAT", timeout_s=3, sysid=1)
            assert not hb.base_mode & 128 and hb.custom_mode == 0  # still disarmed, STABILIZE
            owner.request_streams(1, ids=(32,))  # a stock ArduCopter streams only HEARTBEAT
            p = owner.wait("LOCAL_POSITION_NED", timeout_s=3, sysid=1)
            # on the ground at home, 3 m west and 2 m north of the EKF origin
            assert (p.x, p.y, p.z) == (2.0, -3.0, 0.0)
            # one more unsigned message now that the owner listens: the next 10 s (simulated) report
            # comes to it, whenever the reports of the intruder's ones went out on this host
            raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                plain = mavlink2.MAVLink(None, 245, 190)
                raw.sendto(bytes(plain.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(plain)),
                           ("127.0.0.1", s.ports.autopilot_base))
            finally:
                raw.close()
            owner.wait("STATUSTEXT", lambda m: "Signing" in m.text and "rejected" in m.text, 30, sysid=1)
            assert owner.command(1, 176, 1, 4) == 0
            assert owner.command(1, 400, 1) == 0
            owner.wait("HEARTBEAT", lambda m: m.base_mode & 128, 3, sysid=1)
            # a captured, correctly signed DISARM is accepted once; replayed from another address,
            # refused (its signing timestamp is not newer)
            signer = mavlink2.MAVLink(None, 245, 190)
            signer.signing.secret_key, signer.signing.sign_outgoing = key, True
            signer.signing.link_id, signer.signing.timestamp = 7, signing_timestamp()
            disarm = bytes(signer.command_long_encode(1, 1, 400, 0, 0, 0, 0, 0, 0, 0, 0).pack(signer))
            arm = bytes(signer.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(signer))
            a, b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM), socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                target = ("127.0.0.1", s.ports.autopilot_base)
                a.sendto(disarm, target)
                owner.wait("HEARTBEAT", lambda m: not m.base_mode & 128, 3, sysid=1)
                a.sendto(arm, target)
                owner.wait("HEARTBEAT", lambda m: m.base_mode & 128, 3, sysid=1)
                b.sendto(disarm, target)  # the replay
                # an acknowledged request sent after it on the same socket: the replay was handled
                assert owner.command(1, 512, 242, timeout_s=10) == 0
                owner.drain()
                assert owner.wait("HEARTBEAT", timeout_s=10, sysid=1).base_mode & 128  # still armed
            finally:
                a.close()
                b.close()
        finally:
            owner.close()
        code, out = s.stop()
    assert code == 0
    summary = json.loads(out)
    assert summary["signature_rejected"] >= 3 + 20 + 1 + 1
    assert summary["links"]["offboard[0]"]["rx_signature_rejected"] == summary["signature_rejected"]
    assert summary["vehicles"][0]["accepted_setpoints"] == 0
