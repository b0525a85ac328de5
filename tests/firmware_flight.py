"""Harness for flying ``mav-sat fly`` against real firmware: the controller as a child process in the
autopilot's namespace, and a test's ground station on the autopilot's other link that records
what the autopilot itself reports (positions, modes, arming) and who else sends HEARTBEATs.

Everything is bounded; the controller is stopped by its PID; nothing here asserts.
"""

from __future__ import annotations

import math
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mav_sat.experiments.harness.firmware import FirmwareInstance
from mav_sat.experiments.harness.netns import stop_process
from mav_sat.onboard.link.pymavlink_link import mavlink2_connection

REPO = Path(__file__).resolve().parents[1]
M_SET_MESSAGE_INTERVAL = 511
M_DO_SET_MODE = 176
M_NAV_LAND = 21
M_ARM_DISARM = 400
MAV_TYPE_ONBOARD_CONTROLLER = 18
#: Wait this long on the ground after a landing before the next flight (s).
REARM_PAUSE_S = 5.0
#: custom_mode numbers the tests use
PX4_HOLD = (4 << 16) | (3 << 24)
PX4_OFFBOARD = 6 << 16
APM_GUIDED, APM_LOITER, APM_LAND = 4, 5, 9


def checked_params(kind: str, layer_alt_m: float = 10.0, sysid: int = 1) -> dict[str, float]:
    """The autopilot parameters the controller's pre-flight checks ask for (a return on a lost
    companion; the RTL altitude at agent ``sysid - 1``'s layer ``layer_alt_m``), for a fixture to
    start the firmware with, as a mission does (``mav_sat.experiments.harness.mission.real.vehicle_params``)."""
    from mav_sat.onboard.controller.preflight import failsafe_params

    return failsafe_params("px4" if kind == "px4-sih" else "ardupilot", layer_alt_m, sysid)


@dataclass
class Seen:
    """What the ground station saw (wall times are time.monotonic())."""

    positions: list[tuple[float, int, int, float]] = field(default_factory=list)  # (wall, lat, lon, rel_alt_m)
    heartbeats: list[tuple[float, bool, int]] = field(default_factory=list)  # autopilot's (wall, armed, mode)
    companion_heartbeats: list[tuple[float, int, int, int]] = field(default_factory=list)  # (wall, comp, type, state)
    home: tuple[int, int, float] | None = None  # (lat, lon, amsl_m)
    landed_state: int = 0
    texts: list[str] = field(default_factory=list)

    def armed(self) -> bool:
        return bool(self.heartbeats) and self.heartbeats[-1][1]

    def mode(self) -> int | None:
        return self.heartbeats[-1][2] if self.heartbeats else None

    def arm_events(self) -> list[float]:
        """Wall times at which the autopilot went from disarmed to armed."""
        out, prev = [], False
        for t, armed, _ in self.heartbeats:
            if armed and not prev:
                out.append(t)
            prev = armed
        return out


class Gcs:
    """A ground station (sysid 245) on ``inst``'s ground-station link, in a thread of its own."""

    def __init__(self, inst: FirmwareInstance, timeout_s: float = 60.0) -> None:
        self.inst = inst
        self.seen = Seen()
        self._todo: queue.Queue[Callable[[Any], None]] = queue.Queue()
        self._stop = threading.Event()
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._timeout_s = timeout_s
        #: the system id whose companion HEARTBEAT (ONBOARD_CONTROLLER) this ground station plays, 1 Hz; 0: none
        self.companion_of = 0
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _connect(self) -> Any:
        deadline = time.monotonic() + self._timeout_s
        while not self._stop.is_set():
            try:
                with self.inst.netns.entered():
                    return mavlink2_connection(self.inst.gcs_url, 245, 190, None, autoreconnect=False)
            except OSError:  # ArduCopter opens SERIAL1 only once SERIAL0 has its client
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.3)
        return None

    def _run(self) -> None:
        try:
            conn = self._connect()
            if conn is None:
                return
            sysid = self.inst.sysid
            next_req = next_hb = 0.0
            while not self._stop.is_set():
                now = time.monotonic()
                if now >= next_req:  # ArduPilot streams nothing unasked; ask again until it does
                    for mid, hz in ((33, 4.0), (242, 0.5), (245, 2.0)):
                        conn.mav.command_long_send(sysid, 1, M_SET_MESSAGE_INTERVAL, 0, mid, 1e6 / hz, 0, 0, 0, 0, 0)
                    next_req = now + (10.0 if self.seen.positions else 2.0)
                while not self._todo.empty():
                    self._todo.get_nowait()(conn)
                if self.companion_of and now >= next_hb:  # a companion's HEARTBEAT, from its system
                    conn.mav.srcSystem, conn.mav.srcComponent = self.companion_of, 191
                    conn.mav.heartbeat_send(18, 8, 0, 0, 4)
                    conn.mav.srcSystem, conn.mav.srcComponent = 245, 190
                    next_hb = now + 1.0
                msg = conn.recv_match(blocking=True, timeout=0.1)
                if msg is None or msg.get_type() == "BAD_DATA" or msg.get_srcSystem() != sysid:
                    continue
                self._ready.set()
                self._take(msg, time.monotonic())
            conn.close()
        except BaseException as exc:  # noqa: BLE001 - handed to the test thread
            self._error = exc

    def _take(self, msg: Any, wall: float) -> None:
        t, s = msg.get_type(), self.seen
        comp = msg.get_srcComponent()
        if t == "HEARTBEAT":
            if comp == 1:
                s.heartbeats.append((wall, bool(msg.base_mode & 128), int(msg.custom_mode)))
            else:
                s.companion_heartbeats.append((wall, comp, int(msg.type), int(msg.system_status)))
        elif comp != 1:
            return
        elif t == "GLOBAL_POSITION_INT":
            if msg.lat == 0 and msg.lon == 0:  # ArduPilot's "no position yet"
                return
            s.positions.append((wall, int(msg.lat), int(msg.lon), msg.relative_alt / 1000.0))
        elif t == "HOME_POSITION":
            s.home = (int(msg.latitude), int(msg.longitude), msg.altitude / 1000.0)
        elif t == "EXTENDED_SYS_STATE":
            s.landed_state = int(msg.landed_state)
        elif t == "STATUSTEXT":
            s.texts.append(str(msg.text))

    def wait(self, pred: Callable[[Seen], bool], timeout_s: float, while_running: Fly | None = None) -> bool:
        """Whether ``pred`` became true within ``timeout_s`` (given up early once ``while_running`` exited)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self._error is not None:
                raise self._error
            if pred(self.seen):
                return True
            if while_running is not None and while_running.proc.poll() is not None:
                break
            time.sleep(0.05)
        return pred(self.seen)

    def set_mode(self, px4_main: int, px4_sub: int, apm_mode: int) -> None:
        sysid, px4 = self.inst.sysid, self.inst.kind == "px4-sih"
        self._todo.put(lambda c: c.mav.command_long_send(
            sysid, 1, M_DO_SET_MODE, 0, 1, px4_main if px4 else apm_mode, px4_sub if px4 else 0, 0, 0, 0, 0))

    def arm(self) -> None:
        """The pilot arms (MAV_CMD_COMPONENT_ARM_DISARM 1), on the ground."""
        sysid = self.inst.sysid
        self._todo.put(lambda c: c.mav.command_long_send(sysid, 1, M_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))

    def land(self) -> None:
        sysid = self.inst.sysid
        self._todo.put(lambda c: c.mav.command_long_send(sysid, 1, M_NAV_LAND, 0, 0, 0, 0, math.nan, 0, 0, 0))

    def land_and_wait_disarmed(self, timeout_s: float = 90.0) -> bool:
        """Leave the vehicle on the ground, disarmed (between tests that share one autopilot)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and self._error is None:
            if self.seen.heartbeats and not self.seen.armed():
                # PX4 refuses to arm (MAV_RESULT 1, temporarily) for a moment after it has landed:
                # a pilot does not relaunch within a second either
                time.sleep(REARM_PAUSE_S)
                return True
            self.land()
            self.wait(lambda s: bool(s.heartbeats) and not s.armed(), 3.0)
        return False

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)


def area_xy(seen: Seen, lat_e7: int, lon_e7: int, start_m: tuple[float, float]) -> tuple[float, float]:
    """Area-frame (x east, y north) of a reported position, the area placed so that home is ``start_m``."""
    assert seen.home is not None
    r = 6378137.0
    lat0, lon0 = seen.home[0] / 1e7, seen.home[1] / 1e7
    north = math.radians(lat_e7 / 1e7 - lat0) * r
    east = math.radians(lon_e7 / 1e7 - lon0) * r * math.cos(math.radians(lat0))
    return start_m[0] + east, start_m[1] + north


class Fly:
    """``mav-sat -v fly ...`` inside ``inst``'s namespace; stderr lines collected as they come."""

    def __init__(self, inst: FirmwareInstance, *args: str) -> None:
        env = {**os.environ, "PYTHONPATH": str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")}
        self.argv = [sys.executable, "-m", "mav_sat.cli", "-v", "fly", *args]
        self.proc = inst.netns.popen(self.argv, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True)
        self.lines: list[str] = []
        self.out_lines: list[str] = []
        self._threads = [threading.Thread(target=self._read, args=(self.proc.stderr, self.lines), daemon=True),
                         threading.Thread(target=self._read, args=(self.proc.stdout, self.out_lines), daemon=True)]
        for t in self._threads:
            t.start()

    @staticmethod
    def _read(stream: Any, into: list[str]) -> None:
        for line in stream:
            into.append(line.rstrip())

    @property
    def stdout(self) -> str:
        return "\n".join(self.out_lines)

    def said(self, text: str) -> bool:
        return any(text in ln for ln in self.lines)

    def wait_said(self, text: str, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and self.proc.poll() is None:
            if self.said(text):
                return True
            time.sleep(0.05)
        return self.said(text)

    def signal(self, sig: int = signal.SIGTERM) -> None:
        if self.proc.poll() is None:
            os.kill(self.proc.pid, sig)

    def wait(self, timeout_s: float) -> int | None:
        """Exit code, or None if it had to be killed after ``timeout_s``."""
        try:
            self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            stop_process(self.proc, 5.0)
            return None
        for t in self._threads:
            t.join(timeout=2.0)
        return self.proc.returncode

    def tail(self, n: int = 25) -> str:
        return "\n".join(self.lines[-n:])

    def stop(self) -> None:
        stop_process(self.proc, 5.0)


class Relay:
    """A byte relay between the controller and the autopilot's companion link, that a test can cut.

    PX4 (UDP): the relay takes PX4's datagrams on its companion port (``14540 + i``) and passes them
    to the controller on ``port`` (the controller listens with ``udpin:0.0.0.0:port``), and the
    controller's datagrams back to PX4. ArduCopter (TCP): the relay listens on ``port``
    (``tcp:127.0.0.1:port``) and pipes bytes to and from SERIAL0. ``cut()`` drops everything both
    ways (the link is lost; TCP stays open), ``mend()`` passes it again. Bytes only: nothing here
    parses MAVLink.
    """

    def __init__(self, inst: FirmwareInstance, port: int) -> None:
        import select
        import socket

        self._select, self.port, self.inst = select.select, port, inst
        self.cut_flag = threading.Event()
        self._stop = threading.Event()
        self.px4 = inst.kind == "px4-sih"
        with inst.netns.entered():
            if self.px4:
                self.a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # PX4 side
                # where PX4 sends its companion link (14540 + i; 14549 above instance 9)
                self.a.bind(("127.0.0.1", int(inst.companion_url.rsplit(":", 1)[1])))
                self.b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # controller side
                self.b.bind(("127.0.0.1", 0))
            else:
                self.server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
                self.server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                self.server.bind(("127.0.0.1", port))
                self.server.listen(1)
                deadline = time.monotonic() + 30.0
                while True:  # SERIAL0 listens a moment after the process starts
                    try:
                        self.upstream = socket.create_connection(("127.0.0.1", 5760 + 10 * inst.instance), timeout=5)
                        break
                    except OSError:
                        if time.monotonic() > deadline:
                            raise
                        time.sleep(0.2)
                self.upstream.settimeout(None)
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        return f"udpin:0.0.0.0:{self.port}" if self.px4 else f"tcp:127.0.0.1:{self.port}"

    def cut(self) -> None:
        self.cut_flag.set()

    def mend(self) -> None:
        self.cut_flag.clear()

    def _run(self) -> None:
        if self.px4:
            self._run_udp()
        else:
            self._run_tcp()

    def _run_udp(self) -> None:
        px4_addr = None
        while not self._stop.is_set():
            ready, _, _ = self._select([self.a, self.b], [], [], 0.1)
            for s in ready:
                data, addr = s.recvfrom(65536)
                if s is self.a:
                    px4_addr = addr
                    if not self.cut_flag.is_set():
                        self.b.sendto(data, ("127.0.0.1", self.port))
                elif px4_addr is not None and not self.cut_flag.is_set():
                    self.a.sendto(data, px4_addr)

    def _run_tcp(self) -> None:
        ready, _, _ = self._select([self.server], [], [], 60.0)
        if not ready:
            return
        client, _ = self.server.accept()
        while not self._stop.is_set():
            ready, _, _ = self._select([client, self.upstream], [], [], 0.1)
            for s in ready:
                data = s.recv(65536)
                if not data:
                    return
                if not self.cut_flag.is_set():
                    (self.upstream if s is client else client).sendall(data)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=3.0)
        for name in ("a", "b", "server", "upstream"):
            sock = getattr(self, name, None)
            if sock is not None:
                sock.close()
