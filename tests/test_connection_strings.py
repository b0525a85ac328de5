"""Connection strings as the field writes them (issue 23): every pymavlink / MAVProxy form and
every mavsdk URL, flown by ``mav-sat fly`` against the fake sitl with both backends, and the
malformed ones refused in one line with exit 2 before anything is opened.

The sitl speaks UDP only (it sends to the offboard port, and answers whoever sends to its
autopilot socket), so the TCP and serial forms go through a relay that this test runs: a TCP
server or client, or a pseudo-terminal (``/dev/pts/N``, a serial device to both libraries),
whose bytes it forwards to and from the sitl's autopilot socket. Each flight: connect, arm,
take off, one decision, return and land; exit 0 with one decision flown.
Real processes on loopback, every wait bounded, every process stopped by its PID.
"""

from __future__ import annotations

import json
import os
import select
import signal
import socket
import subprocess
import sys
import threading
import time
import tty
from pathlib import Path

import pytest

from mav_sat.cli import main
from mav_sat.onboard.link.validate import connection_for, parse_connection
from mav_sat.sitl.testing import SitlProcess, port_block

ROOT = Path(__file__).resolve().parent.parent
N4 = str(ROOT / "policies" / "n4_d.npz")
SPEEDUP = "10"


#: ``mav-sat fly --arm``: the operator's go, without which the controller never arms.
ARM = ["--arm"]


# -- refused before anything starts ---------------------------------------------------------
BAD = ["bogus:xyz", "udpin:0.0.0.0", "udpin://0.0.0.0:99999", "serial:///tmp/notadevice:921600",
       "tcp://:5760", "/dev/ttyACM0,fast", "ftp://host:21", "udpout:host name:14550"]


@pytest.mark.parametrize("backend", ["pymavlink", "mavsdk"])
@pytest.mark.parametrize("url", BAD)
def test_a_malformed_connection_string_is_one_line_and_exit_2(url, backend, capsys):
    rc = main(["fly", "--policy", N4, "--autopilot", url, "--backend", backend, "--start", "now", "--swarm", "none"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert url in err and "expected" in err, err


@pytest.mark.parametrize("argv", [
    ["fly", "--policy", N4, "--start", "now", "--swarm", "udpin:127.0.0.1"],
    ["fly", "--policy", N4, "--start", "now", "--swarm", "none", "--ranging", "serial://ttyS0"],
    ["start", "--swarm", "udpout:127.0.0.1:14699", "--swarm", "bogus:xyz", "--at", "now"],
    ["signing-setup", "--key", "/nonexistent.key", "--autopilot", "tcp:127.0.0.1"],
])
def test_every_command_refuses_a_malformed_link_in_one_line(argv, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "connection string" in err, err


@pytest.mark.parametrize(("url", "pymavlink", "mavsdk"), [
    ("udpin:0.0.0.0:14540", "udpin:0.0.0.0:14540", "udpin://0.0.0.0:14540"),
    ("udp:127.0.0.1:14540", "udpin:127.0.0.1:14540", "udpin://127.0.0.1:14540"),
    ("udpout:10.0.0.2:14550", "udpout:10.0.0.2:14550", "udpout://10.0.0.2:14550"),
    ("tcp:127.0.0.1:5760", "tcp:127.0.0.1:5760", "tcpout://127.0.0.1:5760"),
    ("tcpin:0.0.0.0:5760", "tcpin:0.0.0.0:5760", "tcpin://0.0.0.0:5760"),
    ("/dev/ttyACM0,921600", "/dev/ttyACM0,921600", "serial:///dev/ttyACM0:921600"),
    ("/dev/ttyACM0", "/dev/ttyACM0", "serial:///dev/ttyACM0"),
    ("udpin://0.0.0.0:14540", "udpin:0.0.0.0:14540", "udpin://0.0.0.0:14540"),
    ("udp://:14540", "udpin:0.0.0.0:14540", "udpin://0.0.0.0:14540"),
    ("udpout://10.0.0.2:14550", "udpout:10.0.0.2:14550", "udpout://10.0.0.2:14550"),
    ("tcp://127.0.0.1:5760", "tcp:127.0.0.1:5760", "tcpout://127.0.0.1:5760"),
    ("tcpout://127.0.0.1:5760", "tcp:127.0.0.1:5760", "tcpout://127.0.0.1:5760"),
    ("tcpin://:5760", "tcpin:0.0.0.0:5760", "tcpin://0.0.0.0:5760"),
    ("serial:///dev/ttyAMA0:921600", "/dev/ttyAMA0,921600", "serial:///dev/ttyAMA0:921600"),
])
def test_each_form_is_written_as_each_backend_needs_it(url, pymavlink, mavsdk):
    assert connection_for("pymavlink", url) == pymavlink
    assert connection_for("mavsdk", url) == mavsdk
    assert parse_connection(pymavlink) == parse_connection(mavsdk).__class__(**{
        **parse_connection(mavsdk).__dict__, "text": pymavlink})  # the same link, whichever way written


# -- flown against the fake --------------------------------------------------------------------
def _hello() -> bytes:
    from pymavlink.dialects.v20 import common as mavlink2

    mav = mavlink2.MAVLink(None, srcSystem=250, srcComponent=190)
    return bytes(mav.heartbeat_encode(6, 8, 0, 0, 4).pack(mav))  # MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID


HELLO = _hello()


class Relay(threading.Thread):
    """Bytes between one stream (a TCP connection, or a pseudo-terminal) and the sitl's
    autopilot UDP socket, both ways, until ``stop()``.

    ``kind``: ``tcp-server`` (the controller connects: tcp:, tcp://, tcpout://), ``tcp-client``
    (the controller listens: tcpin:, tcpin://; connected again until it does) or ``pty`` (the
    controller opens ``self.device``, a serial device).
    """

    def __init__(self, kind: str, autopilot_port: int) -> None:
        super().__init__(daemon=True, name=f"relay-{kind}")
        self.kind, self.stop_event = kind, threading.Event()
        self.udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.udp.bind(("127.0.0.1", 0))
        self.udp.connect(("127.0.0.1", autopilot_port))
        self.forwarded = {"to_sitl": 0, "to_controller": 0}
        self.connections = 0
        self.port, self.device, self._listen, self._master = 0, "", None, -1
        if kind == "tcp-server":
            self._listen = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            self._listen.bind(("127.0.0.1", 0))
            self._listen.listen(1)
            self.port = self._listen.getsockname()[1]
        elif kind == "tcp-client":
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            s.bind(("127.0.0.1", 0))
            self.port = s.getsockname()[1]  # free now: the controller listens on it
            s.close()
        else:
            self._master, slave = os.openpty()
            tty.setraw(self._master)
            tty.setraw(slave)
            self.device = os.ttyname(slave)
            self._slave = slave  # kept open: the pty stays up between the controller's opens

    def _stream(self):
        """The stream end once there is one (None when stopped first)."""
        while not self.stop_event.is_set():
            if self.kind == "pty":
                return self._master
            if self.kind == "tcp-server":
                r, _, _ = select.select([self._listen], [], [], 0.1)
                if r:
                    conn, _ = self._listen.accept()
                    return conn
            else:
                try:
                    return socket.create_connection(("127.0.0.1", self.port), timeout=0.2)
                except OSError:
                    time.sleep(0.1)
        return None

    def run(self) -> None:
        while not self.stop_event.is_set():  # a new connection after the controller closed one
            stream = self._stream()
            if stream is None:
                return
            self.connections += 1
            self._forward(stream if isinstance(stream, int) else stream.fileno())
            if not isinstance(stream, int):
                stream.close()

    def _forward(self, fd: int) -> None:
        next_hello = 0.0
        while not self.stop_event.is_set():
            if not self.forwarded["to_controller"] and time.monotonic() >= next_hello:
                # a serial port or TCP server streams without being asked; the sitl's UDP socket
                # answers whoever sent it valid MAVLink: a ground station's HEARTBEAT makes us known
                try:
                    self.udp.send(HELLO)
                except OSError:
                    pass
                next_hello = time.monotonic() + 0.5
            r, _, _ = select.select([fd, self.udp], [], [], 0.1)
            try:
                if fd in r:
                    data = os.read(fd, 65536)
                    if not data:
                        return  # the controller closed the connection
                    self.udp.send(data)
                    self.forwarded["to_sitl"] += len(data)
                if self.udp in r:
                    data = self.udp.recv(65536)
                    os.write(fd, data)
                    self.forwarded["to_controller"] += len(data)
            except OSError:  # ECONNREFUSED before the sitl's socket is up; EIO while a pty side is closed
                time.sleep(0.05)

    def stop(self) -> None:
        self.stop_event.set()
        self.join(timeout=5)
        for s in (self.udp, self._listen):
            if s is not None:
                s.close()
        if self._master >= 0:
            os.close(self._master)
            os.close(self._slave)


#: (form as typed, with {off} the sitl's offboard port, {ap} its autopilot socket, {tcp} the
#: relay's TCP port, {dev} the relay's serial device; the relay it needs, or None)
FORMS = [
    ("udpin:127.0.0.1:{off}", None), ("udp:127.0.0.1:{off}", None), ("udpout:127.0.0.1:{ap}", None),
    ("tcp:127.0.0.1:{tcp}", "tcp-server"), ("tcpin:127.0.0.1:{tcp}", "tcp-client"), ("{dev},921600", "pty"),
    ("udpin://127.0.0.1:{off}", None), ("udp://:{off}", None), ("udpout://127.0.0.1:{ap}", None),
    ("tcp://127.0.0.1:{tcp}", "tcp-server"), ("tcpout://127.0.0.1:{tcp}", "tcp-server"),
    ("tcpin://127.0.0.1:{tcp}", "tcp-client"), ("serial://{dev}:921600", "pty"),
]
#: The form of the issue's report (a mavsdk URL to the default backend failed "Name or service
#: not known"): flown in the fast tier; the others are slow.
FAST = ("udpin://127.0.0.1:{off}", "pymavlink")


def _cases():
    for backend in ("pymavlink", "mavsdk"):
        for form, relay in FORMS:
            marks = [] if (form, backend) == FAST else [pytest.mark.slow]
            if backend == "mavsdk":
                marks.append(pytest.mark.skipif(not _have("mavsdk"), reason="the mavsdk extra is not installed"))
            yield pytest.param(form, relay, backend, marks=marks, id=f"{backend}-{form.split('{')[0] or 'dev'}")


def _have(module: str) -> bool:
    import importlib.util

    return importlib.util.find_spec(module) is not None


@pytest.mark.integration
@pytest.mark.timeout(300)
@pytest.mark.parametrize(("form", "relay_kind", "backend"), list(_cases()))
def test_each_form_flies_against_the_fake(form, relay_kind, backend, tmp_path):
    ports = port_block(first=43000)
    relay = Relay(relay_kind, ports.autopilot_base) if relay_kind else None
    url = form.format(off=ports.offboard_base, ap=ports.autopilot_base, tcp=relay.port if relay else 0,
                      dev=relay.device if relay else "")
    log = tmp_path / "fly.log"
    sitl = fly = None
    try:
        sitl = SitlProcess(["--vehicles", "1", "--persona", "px4", "--speedup", SPEEDUP, "--no-start-when-ready",
                            "--autostart-delay-s", "100000"], ports=ports, log_path=tmp_path / "sitl.log")
        if relay is not None:
            relay.start()
        with open(log, "w") as err:
            fly = subprocess.Popen(
                [sys.executable, "-m", "mav_sat.cli", "-v", "fly", "--policy", N4, "--agent", "0", "--autopilot", url,
                 "--backend", backend, "--flavour", "px4", "--swarm", "none", "--ranging", "none", "--start", "now",
                 "--steps", "1", "--altitude-m", "4", "--set-failsafe-params", "--connect-timeout-s", "60", "--json",
                 *ARM],
                cwd=ROOT, stdout=subprocess.PIPE, stderr=err, text=True)
            try:
                out, _ = fly.communicate(timeout=240)
            except subprocess.TimeoutExpired:
                os.kill(fly.pid, signal.SIGKILL)
                out, _ = fly.communicate(timeout=10)
        lines = [ln for ln in out.splitlines() if ln.startswith("{")]
        summary = json.loads(lines[-1]) if lines else {}
        assert fly.returncode == 0 and summary.get("steps_flown") == 1, (url, summary, log.read_text()[-2500:])
        assert summary["backend"] == backend and summary["autopilot_sysid"] == 1
        if relay is not None:  # the flight went through the relay, both ways
            assert relay.forwarded["to_sitl"] > 0 and relay.forwarded["to_controller"] > 0, relay.forwarded
    finally:
        if fly is not None and fly.poll() is None:
            os.kill(fly.pid, signal.SIGKILL)
            fly.communicate(timeout=10)
        if relay is not None:
            relay.stop()
        if sitl is not None:
            sitl.stop()
