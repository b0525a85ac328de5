"""Helpers to run a sitl as a child process on free loopback ports (tests, benchmarks).

:func:`port_block` finds a block of free UDP ports so parallel or consecutive runs never
collide; :class:`SitlProcess` starts ``python -m mav_sat.sitl`` on it, and stops it by its own PID
with a bounded wait. Nothing here is used by the sitl itself.

Imports: the standard library and ``mav_sat._util.udp_ports``.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import IO

from mav_sat._util.udp_ports import wait_udp_bound

#: Longest wait for a started sitl to bind its sockets (a loaded host imports slowly).
STARTUP_TIMEOUT_S = 120.0
_next_block = [0]


@dataclass(frozen=True)
class Ports:
    """One block of ports: see ``mav_sat.sitl.config.SitlConfig`` for what each is."""

    offboard_base: int
    autopilot_base: int
    gcs: int
    gcs_local: int
    swarm_hub: int
    swarm_base: int

    def args(self) -> list[str]:
        return ["--offboard-port-base", str(self.offboard_base), "--autopilot-port-base", str(self.autopilot_base),
                "--gcs-port", str(self.gcs), "--gcs-local-port", str(self.gcs_local),
                "--swarm-hub-port", str(self.swarm_hub), "--swarm-port-base", str(self.swarm_base)]


def _free(port: int) -> bool:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind(("127.0.0.1", port))
        return True
    except OSError:
        return False
    finally:
        s.close()



def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that the kernel just handed out (free now; bind it soon)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port

def port_block(first: int = 24000, size: int = 50, tries: int = 200) -> Ports:
    """A block of ``size`` consecutive free UDP ports at or above ``first``.

    Layout in the block (base b): offboard b..b+9, autopilot b+10..b+19, gcs b+20,
    gcs-local b+21, swarm hub b+29, swarm b+30..b+39.
    """
    start = first + (os.getpid() % 50) * size * 4
    for _ in range(tries):
        b = start + _next_block[0] * size
        _next_block[0] += 1
        if b + size > 65000:
            _next_block[0] = 0
            continue
        if all(_free(p) for p in range(b, b + 40)):
            return Ports(b, b + 10, b + 20, b + 21, b + 29, b + 30)
    raise RuntimeError(f"no free block of {size} UDP ports found from {first}")


class SitlProcess:
    """``python -m mav_sat.sitl`` as a child process, up when the constructor returns.

    The constructor waits (bounded, ``STARTUP_TIMEOUT_S``) until the sitl has bound its
    sockets or exited, so a test's first wait for telemetry does not also have to cover the
    start of a Python process on a busy host.

    Args:
        args: Extra command-line arguments.
        ports: Port block (default: a fresh free one).
        log_path: Where stderr goes (default: a pipe is not used, to never block).
    """

    def __init__(self, args: list[str], ports: Ports | None = None, log_path: str | os.PathLike[str] | None = None,
                 json_summary: bool = True) -> None:
        self.ports = ports or port_block()
        self.cmd = [sys.executable, "-m", "mav_sat.sitl", *self.ports.args(), *args,
                    *(["--json"] if json_summary else [])]
        root = Path(__file__).resolve().parents[2]  # the checkout (mav_sat/sitl/testing.py)
        self._log: IO[str] | None = open(log_path, "w") if log_path else None  # closed in stop()
        self.proc = subprocess.Popen(self.cmd, cwd=root, stdout=subprocess.PIPE,
                                     stderr=self._log if self._log is not None else subprocess.DEVNULL, text=True)
        # the vehicles' sockets are bound last: 0's is up once the others are
        wait_udp_bound(self.ports.autopilot_base, STARTUP_TIMEOUT_S, give_up=lambda: not self.alive())

    @property
    def pid(self) -> int:
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self, timeout_s: float = 10.0) -> tuple[int, str]:
        """SIGTERM, bounded wait, SIGKILL if needed; returns (exit code, stdout)."""
        if self.proc.poll() is None:
            os.kill(self.proc.pid, signal.SIGTERM)
        try:
            out, _ = self.proc.communicate(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            os.kill(self.proc.pid, signal.SIGKILL)
            out, _ = self.proc.communicate(timeout=5)
        if self._log is not None:
            self._log.close()
        return self.proc.returncode, out or ""

    def wait(self, timeout_s: float) -> tuple[int, str]:
        """Wait for the process to exit by itself (bounded); stop it if it does not."""
        deadline_wall_s = time.monotonic() + timeout_s
        while time.monotonic() < deadline_wall_s and self.proc.poll() is None:
            time.sleep(0.05)
        return self.stop()

    def __enter__(self) -> SitlProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


class MavClient:
    """A pymavlink client (``udpin`` on ``port``) with bounded waits, for tests.

    Args:
        port: Local UDP port to listen on (the sitl sends there).
        sysid, compid: This client's own ids (245/190 like a ground station by default).
        signing_key: Sign outgoing messages with this key when given.
    """

    def __init__(self, port: int, sysid: int = 245, compid: int = 190, signing_key: bytes | None = None) -> None:
        from pymavlink import mavutil

        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=sysid,
                                               source_component=compid, dialect="ardupilotmega")
        self.mav = self.conn.mav
        # a sped-up sitl sends thousands of datagrams a second: a small buffer drops replies
        self.conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        if signing_key is not None:
            self.conn.setup_signing(signing_key, sign_outgoing=True)

    def wait(self, mtype: str | list[str], cond=None, timeout_s: float = 5.0, sysid: int | None = None):
        """The first message of ``mtype`` (from ``sysid``) satisfying ``cond``; raises TimeoutError."""
        deadline_wall_s = time.monotonic() + timeout_s
        while True:
            left_wall_s = deadline_wall_s - time.monotonic()
            if left_wall_s <= 0:
                raise TimeoutError(f"no {mtype} matching the condition within {timeout_s} s")
            m = self.conn.recv_match(type=mtype, blocking=True, timeout=min(left_wall_s, 0.5))
            if m is None:
                continue
            if sysid is not None and m.get_srcSystem() != sysid:
                continue
            if cond is None or cond(m):
                return m

    def drain(self, seconds: float = 0.0) -> None:
        """Discard what has arrived (and what arrives within ``seconds``)."""
        deadline_wall_s = time.monotonic() + seconds
        while True:
            m = self.conn.recv_match(blocking=seconds > 0, timeout=max(0.01, deadline_wall_s - time.monotonic()))
            if m is None and time.monotonic() >= deadline_wall_s:
                return
            if time.monotonic() > deadline_wall_s + 1.0:  # a flood: stop discarding, bounded
                return

    def command(self, target: int, cmd: int, *params: float, timeout_s: float = 10.0) -> int:
        """COMMAND_LONG to ``target``; returns the MAV_RESULT of its COMMAND_ACK (the default
        bound only stops a hung test; a test that expects no answer passes a short one)."""
        p = list(params) + [0.0] * (7 - len(params))
        self.drain()  # a full receive buffer would drop the acknowledgement
        self.mav.command_long_send(target, 1, cmd, 0, *p)
        ack = self.wait("COMMAND_ACK", lambda m: m.command == cmd, timeout_s, sysid=target)
        return int(ack.result)

    def request_streams(self, target: int, hz: float = 10.0,
                        ids: tuple[int, ...] = (1, 2, 30, 32, 33, 242, 245)) -> None:
        """SET_MESSAGE_INTERVAL for each message id (default SYS_STATUS, SYSTEM_TIME, ATTITUDE,
        LOCAL_POSITION_NED, GLOBAL_POSITION_INT, HOME_POSITION, EXTENDED_SYS_STATE) at ``hz``:
        an ArduCopter (and the sitl's ArduPilot persona) streams only HEARTBEAT until asked."""
        for mid in ids:
            if self.command(target, 511, mid, 1e6 / hz) != 0:
                raise RuntimeError(f"SET_MESSAGE_INTERVAL {mid} refused by system {target}")

    def close(self) -> None:
        self.conn.close()
