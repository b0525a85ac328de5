"""Fuzzing: 100,000 random and mutated MAVLink frames into every port of a running sitl
(each vehicle's autopilot port, the ground-station port, the swarm hub) change no vehicle
state and crash nothing; the vehicles keep flying their last valid setpoint. ArduPilot
persona with 100,000 frames per port; a lighter PX4 pass (25,000 per port) covers that
persona's own command paths. Those two are the slow tier's; the fast tier sends a small pass
(2,000 frames per port) through each persona, the same code with a smaller budget.

Frames are random bytes, valid frames mutated (bit flips, byte changes, truncation,
insertion, splicing, bad length, bad flags) and valid-CRC frames with hostile content
(NaN, infinite or absurd setpoints, unsupported frames and type masks, wrong target system
or component, out-of-range parameters and intervals). This is the only place where bytes
are built by hand; every base frame comes from pymavlink's generated encoders. Mutated
frames are re-parsed and dropped if a mutation happened to produce a valid message, so only
invalid input, or the hostile-but-valid frames below, reach the sitl.
"""

from __future__ import annotations

import json
import math
import socket
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from mav_sat.sitl.testing import MavClient, SitlProcess

pytestmark = pytest.mark.integration

#: Frames per port: the full 100,000 in the ArduPilot persona; a lighter pass over the PX4
#: persona's own command paths (both share the validation code) keeps CI time down.
FRAMES_PER_PORT = {"ardupilot": 100_000, "px4": 25_000}
#: Frames per port of the fast tier's pass through each persona.
SMOKE_FRAMES_PER_PORT = 2_000
N_VEHICLES = 2
SETPOINTS_NED = [(6.0, -4.0, -10.0), (-5.0, 3.0, -12.0)]
NAN, INF = float("nan"), float("inf")
LAT0, LON0 = 47.397742, 8.545594  # the sitl's default area origin
# WGS-84 meridional (R_M) and prime-vertical (R_N) radii at the origin latitude: the sitl's flat earth
_E2 = 6.69437999014e-3
_W = 1.0 - _E2 * math.sin(math.radians(47.397742)) ** 2
R_M, R_N = 6378137.0 * (1.0 - _E2) / _W**1.5, 6378137.0 / math.sqrt(_W)
START = (25.0, 25.0)  # every home: the scenario's agent start


def _hostile_valid(target: int) -> list[bytes]:
    """Valid-CRC frames with content the sitl must reject for vehicle ``target``."""
    mav = mavlink2.MAVLink(None, 200, 1)
    out = []

    def add(msg, v1: bool = False) -> None:
        out.append(bytes(msg.pack(mav, force_mavlink1=v1)))

    pos = 0x0DF8
    for x, y, z in [(NAN, 0, -10), (0, INF, -10), (0, 0, -INF), (1e7, 0, -10), (0, 0, 1e4), (0, 0, 5.0),
                    (0, -2e4, -10), (0, 0, -1e6)]:
        add(mav.set_position_target_local_ned_encode(0, target, 1, 1, pos, x, y, z, 0, 0, 0, 0, 0, 0, 0, 0))
    for frame, mask in [(2, pos), (10, pos), (255, pos), (1, 0x0FFF), (1, 0x0C3F), (1, 0x0DF9)]:
        add(mav.set_position_target_local_ned_encode(0, target, 1, frame, mask, 1, 1, -10, 0, 0, 0, 0, 0, 0, 0, 0))
    add(mav.set_position_target_local_ned_encode(0, target, 1, 1, 0x0DC7, 0, 0, 0, NAN, 0, 0, 0, 0, 0, 0, 0))
    add(mav.set_position_target_local_ned_encode(0, target, 1, 1, 0x0DC7, 0, 0, 0, 400, 0, 0, 0, 0, 0, 0, 0))
    add(mav.set_position_target_local_ned_encode(0, target, 1, 1, 0x09F8, 1, 1, -10, 0, 0, 0, 0, 0, 0, INF, 0))
    add(mav.set_position_target_local_ned_encode(0, target, 50, 1, pos, 1, 1, -10, 0, 0, 0, 0, 0, 0, 0, 0))
    add(mav.set_position_target_local_ned_encode(0, 77, 1, 1, pos, 1, 1, -10, 0, 0, 0, 0, 0, 0, 0, 0))
    for lat, lon, alt, frame in [(2_000_000_000, 0, 10, 6), (0, 0, NAN, 6), (473977420, 85455940, 10, 11),
                                 (473977420, 85455940, 1e6, 5), (473977420, 1_900_000_000, 10, 6)]:
        add(mav.set_position_target_global_int_encode(0, target, 1, frame, pos, lat, lon, alt,
                                                      0, 0, 0, 0, 0, 0, 0, 0))
    for cmd, p in [(400, (0.5,)), (400, (1, INF)), (176, (0, 4)), (176, (1, 300)), (176, (1, INF)),
                   (22, (0, 0, 0, 0, 0, 0, INF)), (39999, ()), (512, (99999,)), (511, (33, NAN)),
                   (511, (0, 1e6)), (511, (33, 5)), (511, (2 ** 25, 1e6)), (246, (1,)),
                   (176, (NAN, 4)), (176, (1, NAN)), (176, (-1, 4)), (176, (1e12, 4)), (400, (NAN,)),
                   (512, (NAN,)), (511, (NAN, 1000)), (22, (NAN, NAN, NAN, NAN, NAN, NAN, NAN)),
                   (192, (NAN, NAN, NAN, NAN, NAN, NAN, NAN))]:
        pp = list(p) + [0.0] * (7 - len(p))
        add(mav.command_long_encode(target, 1, cmd, 0, *pp))
        add(mav.command_long_encode(target, 1, cmd, 0, *pp), v1=True)
    for cmd, p in [(400, (1,)), (400, (0, 21196)), (21, ()), (176, (1, 9)), (20, ())]:
        pp = list(p) + [0.0] * (7 - len(p))
        add(mav.command_long_encode(77, 1, cmd, 0, *pp))       # another system
        add(mav.command_long_encode(target, 99, cmd, 0, *pp))  # another component
        add(mav.command_int_encode(77, 1, 0, cmd, 0, 0, *pp[:4], 0, 0, pp[6]))
    add(mav.command_int_encode(target, 1, 6, 192, 0, 0, -1, 0, 0, NAN, 2_000_000_000, 0, 10))
    add(mav.command_int_encode(target, 1, 6, 192, 0, 0, -1, 0, 0, NAN, 0, 0, INF))
    add(mav.set_mode_encode(77, 1, 4))
    add(mav.command_int_encode(target, 1, 6, 176, 0, 0, NAN, 4, 0, 0, 0, 0, 0))
    add(mav.command_int_encode(target, 1, 99, 192, 0, 0, -1, 0, 0, 0, 473977420, 85455940, 10))
    for name, value in [(b"FOO_BAR", 1.0), (b"MIS_TAKEOFF_ALT", NAN), (b"MIS_TAKEOFF_ALT", 1e9),
                        (b"MIS_TAKEOFF_ALT", -INF), (b"DISARM_DELAY", -5.0), (b"", 0.0)]:
        add(mav.param_set_encode(target, 1, name, value, 9))
    add(mav.param_request_read_encode(target, 1, b"", 9999))
    add(mav.param_request_read_encode(target, 1, b"\xff\xfe", -1))
    add(mav.heartbeat_encode(6, 8, 0, 0, 0, 3))
    add(mav.heartbeat_encode(2, 12, 255, 0xFFFFFFFF, 255, 3))
    add(mav.timesync_encode(5, 7))
    add(mav.global_position_int_encode(1, 2, 3, 4, 5, 6, 7, 8, 9))
    add(mav.adsb_vehicle_encode(1, 2, 3, 0, 4, 5, 6, 7, b"X", 1, 1, 1, 0))
    return out


def _mutate(rng: np.random.Generator, bases: list[bytes]) -> bytes:
    k = int(rng.integers(1, 4))
    buf = bytearray(b"".join(bases[int(i)] for i in rng.integers(0, len(bases), size=k)))
    op = int(rng.integers(0, 8))
    n = len(buf)
    if op == 0:  # bit flips
        for _ in range(int(rng.integers(1, 9))):
            j = int(rng.integers(n))
            buf[j] ^= 1 << int(rng.integers(8))
    elif op == 1:  # byte replacement
        for j in rng.integers(0, n, size=int(rng.integers(1, 6))):
            buf[int(j)] = int(rng.integers(256))
    elif op == 2:  # truncation
        buf = buf[: int(rng.integers(1, n))]
    elif op == 3:  # insertion
        j = int(rng.integers(n))
        buf[j:j] = rng.integers(0, 256, size=int(rng.integers(1, 20)), dtype=np.uint8).tobytes()
    elif op == 4:  # splice: a slice repeated elsewhere
        a, b = sorted(int(x) for x in rng.integers(0, n, size=2))
        j = int(rng.integers(n))
        buf[j:j] = buf[a:b + 1]
    elif op == 5:  # length byte
        buf[1] = int(rng.integers(256))
    elif op == 6:  # flags: claim a signature that is not there, or unknown incompat flags
        if buf[0] == 0xFD:
            buf[2] = int(rng.integers(1, 256))
        else:
            buf[int(rng.integers(n))] ^= 0xFF
    else:  # magic bytes sprinkled in
        for j in rng.integers(0, n, size=int(rng.integers(1, 5))):
            buf[int(j)] = 0xFD if rng.random() < 0.5 else 0xFE
    return bytes(buf)


def _valid_messages(data: bytes) -> list:
    p = mavlink2.MAVLink(None, 0, 0)
    p.robust_parsing = True
    try:
        msgs = p.parse_buffer(data) or []
    except Exception:  # noqa: BLE001 - the parser's own failure means "not valid"
        return []
    return [m for m in msgs if m.get_type() != "BAD_DATA" and not m.get_type().startswith("UNKNOWN")]


def _frame(rng: np.random.Generator, hostile: list[bytes]) -> bytes:
    """One fuzz frame: random bytes (25 %), hostile-but-valid (10 %) or mutated (65 %)."""
    r = rng.random()
    if r < 0.25:  # random bytes, sometimes behind a MAVLink magic
        d = rng.integers(0, 256, size=int(rng.integers(1, 300)), dtype=np.uint8).tobytes()
        return bytes([0xFD if rng.random() < 0.5 else 0xFE]) + d if rng.random() < 0.5 else d
    if r < 0.35:
        return hostile[int(rng.integers(len(hostile)))]
    return _mutate(rng, hostile)


def _datagrams(rng: np.random.Generator, hostile: list[bytes], n_frames: int) -> list[tuple[bytes, int]]:
    """Datagrams of 1..8 fuzz frames each, ``n_frames`` frames in all: ``(bytes, frames)``.

    A datagram is kept only if every valid message a parser finds in it is one of the
    hostile frames (a mutation that made a valid message by chance is dropped).
    """
    out: list[tuple[bytes, int]] = []
    hostile_set = set(hostile)
    total = 0
    while total < n_frames:
        k = min(int(rng.integers(1, 9)), n_frames - total)
        d = b"".join(_frame(rng, hostile) for _ in range(k))
        if all(bytes(m.get_msgbuf()) in hostile_set for m in _valid_messages(d)):
            out.append((d, k))
            total += k
    return out


def _state(c: MavClient, sysid: int) -> dict:
    c.drain()  # bounds below only stop a hung sitl: a busy host is slow, not wrong
    hb = c.wait("HEARTBEAT", timeout_s=30, sysid=sysid)
    ess = c.wait("EXTENDED_SYS_STATE", timeout_s=30, sysid=sysid)
    return {"base_mode": hb.base_mode, "custom_mode": hb.custom_mode, "landed": ess.landed_state,
            "params": _params(c, sysid)}


def _params(c: MavClient, sysid: int, bound_s: float = 90.0) -> dict:
    """Every parameter, asked for again while some are missing, as a ground station does: on a
    busy host the client may not keep up with a sped-up sitl's telemetry, and the burst of
    PARAM_VALUE replies that meets its full receive buffer is dropped by the kernel (a loaded
    fresh-clone run timed out here with the old single request)."""
    params: dict = {}
    count = None
    deadline = time.monotonic() + bound_s
    while count is None or len(params) < count:
        if time.monotonic() > deadline:
            raise TimeoutError(f"sysid {sysid}: {len(params)} of {count} parameters within {bound_s} s")
        c.drain()
        c.mav.param_request_list_send(sysid, 1)
        quiet_until = time.monotonic() + 3.0  # ask again after 3 s without a new one
        while time.monotonic() < quiet_until and (count is None or len(params) < count):
            m = c.conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.5)
            if m is None or m.get_srcSystem() != sysid:
                continue
            if m.param_id not in params:
                quiet_until = time.monotonic() + 3.0
            params[m.param_id] = m.param_value
            count = m.param_count
    return params


def _position_reached(c: MavClient, sysid: int, ned: tuple[float, float, float]) -> None:
    c.wait("LOCAL_POSITION_NED", lambda m: math.dist((m.x, m.y, m.z), ned) < 0.05, 30, sysid=sysid)


def _position(c: MavClient, sysid: int):
    c.drain()
    return c.wait("LOCAL_POSITION_NED", timeout_s=30, sysid=sysid)


class _Marker:
    """GET_HOME_POSITION (410) through the fuzzer's socket; its COMMAND_ACK comes back only after
    the sitl has read everything sent before it on that port. 410 is in no fuzz frame."""

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        self.mav = mavlink2.MAVLink(None, 201, 1)
        self.parser = mavlink2.MAVLink(None, 0, 0)
        self.parser.robust_parsing = True

    def round_trip(self, port: int, target: int, timeout_s: float = 20.0) -> None:
        self.sock.setblocking(False)
        while True:  # drop the telemetry that piled up (the fuzzer is a peer): a full buffer drops the ack
            try:
                self.sock.recv(65536)
            except BlockingIOError:
                break
        self.sock.setblocking(True)
        self.sock.sendto(bytes(self.mav.command_long_encode(target, 1, 410, 0, 0, 0, 0, 0, 0, 0, 0).pack(self.mav)),
                         ("127.0.0.1", port))
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.sock.settimeout(max(0.01, deadline - time.monotonic()))
            try:
                data = self.sock.recv(65536)
            except TimeoutError:
                break
            for m in self.parser.parse_buffer(data) or []:
                if m.get_type() == "COMMAND_ACK" and m.command == 410 and m.get_srcSystem() == target:
                    return
        raise TimeoutError(f"the sitl did not answer a marker on port {port} within {timeout_s} s")


def _go(c: MavClient, sysid: int, persona: str, ned: tuple[float, float, float]) -> None:
    """The last valid setpoint: GUIDED position target (ArduPilot), DO_REPOSITION in HOLD (PX4)."""
    n, e, d = ned
    if persona == "ardupilot":
        c.mav.set_position_target_local_ned_send(0, sysid, 1, 1, 0x0DF8, n, e, d, 0, 0, 0, 0, 0, 0, 0, 0)
        return
    lat = LAT0 + math.degrees((START[1] + n) / R_M)
    lon = LON0 + math.degrees((START[0] + e) / (R_N * math.cos(math.radians(LAT0))))
    c.mav.command_int_send(sysid, 1, 6, 192, 0, 0, -1, 1, 0, NAN, int(round(lat * 1e7)), int(round(lon * 1e7)), -d)


def _take_off(c: MavClient, sysid: int, persona: str) -> None:
    c.wait("HEARTBEAT", timeout_s=30, sysid=sysid)
    if persona == "ardupilot":
        c.request_streams(sysid)  # a stock ArduCopter streams only HEARTBEAT
        assert c.command(sysid, 176, 1, 4) == 0
        assert c.command(sysid, 400, 1) == 0
        assert c.command(sysid, 22, 0, 0, 0, 0, 0, 0, 10) == 0
    else:
        c.mav.param_set_send(sysid, 1, b"MIS_TAKEOFF_ALT", 10.0, 9)
        c.wait("PARAM_VALUE", lambda m: m.param_value == 10.0, 30, sysid=sysid)
        assert c.command(sysid, 400, 1) == 0
        assert c.command(sysid, 22, 0, 0, 0, 0, NAN, NAN, NAN) == 0


@pytest.mark.parametrize("persona, n_frames", [
    ("ardupilot", SMOKE_FRAMES_PER_PORT), ("px4", SMOKE_FRAMES_PER_PORT),
    *(pytest.param(p, n, marks=pytest.mark.slow, id=f"{p}-full") for p, n in FRAMES_PER_PORT.items())])
def test_fuzzing_every_port_changes_no_state(persona, n_frames, tmp_path):
    # EKF origin at home: this test is about hostile input, not frames (test_sitl_units pins those)
    with SitlProcess(["--vehicles", str(N_VEHICLES), "--persona", persona, "--speedup", "10",
                      "--ekf-origin-east-m", "0", "--ekf-origin-north-m", "0"],
                     log_path=tmp_path / "sitl.log") as s:
        clients = [MavClient(s.ports.offboard_base + i) for i in range(N_VEHICLES)]
        fuzzer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        fuzzer.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        try:
            for i, c in enumerate(clients):
                _take_off(c, i + 1, persona)
            for i, c in enumerate(clients):
                c.wait("EXTENDED_SYS_STATE", lambda m: m.landed_state == 2, 30, sysid=i + 1)
                _go(c, i + 1, persona, SETPOINTS_NED[i])
            for i, c in enumerate(clients):
                _position_reached(c, i + 1, SETPOINTS_NED[i])
            before = [_state(c, i + 1) for i, c in enumerate(clients)]
            ports = [s.ports.autopilot_base + i for i in range(N_VEHICLES)] + [s.ports.gcs_local,
                                                                                s.ports.swarm_hub]
            rng = np.random.default_rng(20240607)
            sent = {p: 0 for p in ports}
            grams_sent = {p: 0 for p in ports}
            hostile = {}
            for p_idx, port in enumerate(ports):
                target = p_idx + 1 if p_idx < N_VEHICLES else 1 + p_idx % N_VEHICLES
                hostile[port] = _hostile_valid(target) + (_hostile_valid(2) if port == s.ports.gcs_local else [])
            t0 = time.monotonic()
            chunk = 500
            marker = _Marker(fuzzer)
            while min(sent.values()) < n_frames:
                for port in ports:  # round robin
                    for d, k in _datagrams(rng, hostile[port], min(chunk, n_frames - sent[port])):
                        fuzzer.sendto(d, ("127.0.0.1", port))
                        sent[port] += k
                        grams_sent[port] += 1
                # flow control: each command socket answers a marker once it has read all before it,
                # so a busy host cannot make the kernel drop fuzz datagrams unseen
                for p_idx, port in enumerate(ports[:-1]):
                    marker.round_trip(port, target=p_idx + 1 if p_idx < N_VEHICLES else 1)
                    grams_sent[port] += 1
                assert s.alive(), "sitl died while fuzzing"
            fuzz_wall = time.monotonic() - t0
            time.sleep(0.5)
            after = [_state(c, i + 1) for i, c in enumerate(clients)]
            assert after == before
            for i, c in enumerate(clients):
                p = _position(c, i + 1)
                assert math.dist((p.x, p.y, p.z), SETPOINTS_NED[i]) < 0.05, (i, p)
            # still responsive to valid commands after the storm
            _go(clients[0], 1, persona, SETPOINTS_NED[1])
            _position_reached(clients[0], 1, SETPOINTS_NED[1])
        finally:
            fuzzer.close()
            for c in clients:
                c.close()
        assert s.alive()
        code, out = s.stop()
    assert code == 0
    summary = json.loads(out)
    links = summary["links"]
    names = [f"offboard[{i}]" for i in range(N_VEHICLES)] + ["gcs", "swarm"]
    received = {name: links[name]["rx_datagrams"] for name in names}
    print(f"fuzz: frames sent {sent}, datagrams sent {grams_sent} in {fuzz_wall:.1f} s; "
          f"datagrams received {received}")
    assert all(v >= n_frames for v in sent.values())
    for name, port in zip(names, ports, strict=True):
        # every datagram reached the sitl (the few extra are the clients' own traffic)
        assert received[name] >= grams_sent[port], f"{name}: {received[name]} of {grams_sent[port]} arrived"
    rejected = sum(sum(v["rejected"].values()) for v in summary["vehicles"])
    assert rejected > 1000
    assert summary["handler_exceptions"] == 0
