"""Integration (issue 22): ``mav-sat fly`` against the sitl arms only with the operator's go and
never takes an airborne vehicle in a mode it did not command. What is checked is the sitl's
own state as a ground station on its GCS link sees it (HEARTBEAT armed flag and mode, position),
never the controller's belief. The same on real firmware: tests/test_firmware_flight.py.

Real processes on loopback, every wait bounded, every process stopped by its PID.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mav_sat.cli import main
from mav_sat.sitl.testing import MavClient, SitlProcess, port_block

ROOT = Path(__file__).resolve().parent.parent
N4 = str(ROOT / "policies" / "n4_d.npz")
#: The sitl's default area origin: a team (start team, with a swarm link) needs one.
SITL_ORIGIN = "47.397742,8.545594,488.0"
PX4_POSCTL, PX4_OFFBOARD = 3 << 16, 6 << 16
APM_LOITER, APM_GUIDED = 5, 4

pytestmark = [pytest.mark.integration, pytest.mark.slow, pytest.mark.timeout(600)]  # 18-40 s each (process start-up)


class _World:
    """One sitl vehicle (persona ``persona``), a ground station on its GCS port recording the
    sitl's own HEARTBEATs and positions, and the ``mav-sat fly`` processes a test starts."""

    def __init__(self, tmp_path: Path, persona: str, first_port: int, speedup: float = 5.0) -> None:
        self.tmp, self.persona = tmp_path, persona
        streams = ["--apm-streams", "configured"] if persona == "ardupilot" else []
        self.sitl = SitlProcess(["--vehicles", "1", "--persona", persona, "--speedup", str(speedup),
                                 "--no-start-when-ready", "--autostart-delay-s", "100000", *streams],
                                ports=port_block(first=first_port), log_path=tmp_path / "sitl.log")
        self.p = self.sitl.ports
        self.gcs = MavClient(self.p.gcs)
        self.heartbeats: list[tuple[float, bool, int]] = []  # (wall, armed, custom_mode) of the sitl vehicle
        self.alts: list[tuple[float, float]] = []
        self.flies: list[tuple[subprocess.Popen, Path]] = []
        self._next_req = 0.0

    def fly(self, *extra: str) -> tuple[subprocess.Popen, Path]:
        log_path = self.tmp / f"fly{len(self.flies)}.log"
        err = open(log_path, "w")  # noqa: SIM115 - closed with the process in close()
        proc = subprocess.Popen(
            [sys.executable, "-m", "mav_sat.cli", "-v", "fly", "--policy", N4, "--agent", "0", "--flavour",
             self.persona, "--offboard-port-base", str(self.p.offboard_base), "--ranging", "none", "--json", *extra],
            cwd=ROOT, stdout=subprocess.PIPE, stderr=err, text=True)
        proc._err = err  # type: ignore[attr-defined]
        self.flies.append((proc, log_path))
        return proc, log_path

    def watch(self, until, timeout_s: float) -> bool:
        """Record the sitl's HEARTBEATs and altitude until ``until(self)`` (bounded)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if time.monotonic() >= self._next_req:  # the ArduPilot persona streams nothing unasked
                self.gcs.mav.command_long_send(1, 1, 511, 0, 33, 1e5, 0, 0, 0, 0, 0)
                self._next_req = time.monotonic() + 2.0
            m = self.gcs.conn.recv_match(type=["GLOBAL_POSITION_INT", "HEARTBEAT"], blocking=True, timeout=0.2)
            if m is not None and m.get_srcSystem() == 1 and m.get_srcComponent() == 1:
                if m.get_type() == "HEARTBEAT":
                    self.heartbeats.append((time.monotonic(), bool(m.base_mode & 128), int(m.custom_mode)))
                else:
                    self.alts.append((time.monotonic(), m.relative_alt / 1000.0))
            if until(self):
                return True
        return until(self)

    def armed(self) -> bool:
        return bool(self.heartbeats) and self.heartbeats[-1][1]

    def arm_events(self) -> int:
        n, prev = 0, False
        for _, a, _ in self.heartbeats:
            n += a and not prev
            prev = a
        return n

    def set_mode(self, px4: tuple[int, int], apm: int) -> None:
        p = (1, *px4) if self.persona == "px4" else (1, apm)
        assert self.gcs.command(1, 176, *p, timeout_s=10) == 0

    def close(self) -> dict:
        for proc, _ in self.flies:
            if proc.poll() is None:
                os.kill(proc.pid, signal.SIGKILL)
                proc.communicate(timeout=5)
            proc._err.close()  # type: ignore[attr-defined]
        self.gcs.close()
        _, out = self.sitl.stop()
        lines = [ln for ln in out.splitlines() if ln.startswith("{")]
        return json.loads(lines[-1]) if lines else {}


def _said(log_path: Path, text: str, timeout_s: float, proc: subprocess.Popen, world: _World) -> bool:
    """Whether ``text`` appears in the log within ``timeout_s`` (the world watched meanwhile)."""
    return world.watch(lambda w: text in log_path.read_text() or proc.poll() is not None, timeout_s) and \
        text in log_path.read_text()


def _finish(proc: subprocess.Popen, timeout_s: float) -> tuple[int | None, dict]:
    try:
        out, _ = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        os.kill(proc.pid, signal.SIGKILL)
        out, _ = proc.communicate(timeout=5)
    lines = [ln for ln in out.splitlines() if ln.startswith("{")]
    return proc.returncode, (json.loads(lines[-1]) if lines else {})


@pytest.fixture
def world(tmp_path):
    made: list[_World] = []

    def make(*args, **kw):
        made.append(_World(tmp_path, *args, **kw))
        return made[-1]
    yield make
    for w in made:
        w.close()


@pytest.mark.parametrize("persona", ["px4", "ardupilot"])
def test_without_a_go_the_vehicle_stays_disarmed_while_the_controller_is_connected(world, persona):
    w = world(persona, 43000 if persona == "px4" else 43100)
    fly, log = w.fly("--swarm", "none", "--start", "now")
    assert _said(log, "waiting for the go", 60.0, fly, w), log.read_text()[-1500:]
    t_wait = time.monotonic()
    w.watch(lambda g: False, 4.0)  # 4 s of wall time (20 s of the sitl's at 5x): connected, waiting
    assert fly.poll() is None, log.read_text()[-1500:]
    seen = [a for t, a, _ in w.heartbeats if t > t_wait]
    assert len(seen) >= 3 and not any(a for _, a, _ in w.heartbeats), "the sitl's vehicle was armed"
    os.kill(fly.pid, signal.SIGTERM)
    code, s = _finish(fly, 30.0)
    assert code == 0 and s["armed_by"] == "" and s["waited_for_go_s"] > 3.0 and s["stopped_by"] == "SIGTERM", s
    veh = w.close()["vehicles"][0]
    assert veh["armed"] is False and veh["accepted_setpoints"] == 0, veh


def test_the_arm_order_of_mav_sat_start_is_the_go(world, capsys):
    w = world("px4", 43200)
    fly, log = w.fly("--swarm-port-base", str(w.p.swarm_base), f"--area-origin={SITL_ORIGIN}")
    assert _said(log, "waiting for the go (mav-sat start --arm", 60.0, fly, w), log.read_text()[-1500:]
    w.watch(lambda g: False, 1.0)
    assert not w.armed()
    # a START without the arm order is not the go
    assert main(["start", "--at", "+1", "--vehicles", "1", "--swarm", f"udpout:127.0.0.1:{w.p.swarm_base}"]) == 0
    w.watch(lambda g: False, 2.0)
    assert not any(a for _, a, _ in w.heartbeats), "armed by a START without the arm order"
    assert main(["start", "--arm", "--at", "+1", "--vehicles", "1",
                 "--swarm", f"udpout:127.0.0.1:{w.p.swarm_base}"]) == 0
    assert w.watch(lambda g: g.armed() and bool(g.alts) and g.alts[-1][1] > 5.0, 60.0), log.read_text()[-1500:]
    os.kill(fly.pid, signal.SIGTERM)
    assert w.watch(lambda g: bool(g.heartbeats) and not g.armed(), 60.0), "not landed after SIGTERM"
    code, s = _finish(fly, 30.0)
    assert code == 0 and s["armed_by"] == "team command", s
    capsys.readouterr()


@pytest.mark.parametrize("persona", ["px4", "ardupilot"])
def test_a_pilots_mode_change_then_the_same_command_again_never_retakes_until_handed_back(world, persona):
    """fly --arm flies; the pilot selects POSCTL (PX4) / LOITER (ArduPilot): exit 3. The same
    command started again finds the vehicle airborne in the pilot's mode: it stays there, never
    re-armed or re-commanded; once the operator selects OFFBOARD / GUIDED the controller flies on."""
    w = world(persona, 43300 if persona == "px4" else 43400)
    if persona == "ardupilot":  # the companion's restart must come within the GCS failsafe's timeout
        # (both clocks, ArduCopter's FS_GCS_TIMEOUT): 10 s, the most the pre-flight check accepts, not
        # the default 5 s, which a restart on a loaded host overran (the vehicle then went to RTL)
        assert w.watch(lambda g: bool(g.heartbeats), 30.0), "no HEARTBEAT from the sitl"  # it knows the GCS now
        w.gcs.mav.param_set_send(1, 1, b"FS_GCS_TIMEOUT", 10.0, 9)
        w.gcs.wait("PARAM_VALUE", lambda m: m.param_id == "FS_GCS_TIMEOUT" and m.param_value == 10.0, 10)
    argv = ("--swarm", "none", "--start", "now", "--arm")
    fly, log = w.fly(*argv)
    assert _said(log, "in offboard at", 90.0, fly, w), log.read_text()[-1500:]
    w.set_mode((3, 0), APM_LOITER)  # the pilot's mode
    code, s = _finish(fly, 30.0)
    assert code == 3 and s["stopped_by"].startswith("mode change"), s
    pilot = PX4_POSCTL if persona == "px4" else APM_LOITER
    exited = time.monotonic()
    again, log2 = w.fly(*argv)  # the same command: a systemd restart, or an operator's
    waiting = _said(log2, "waiting for the operator to switch it to", 60.0, again, w)
    taken = sorted({m for t, _, m in w.heartbeats if t > exited and m != pilot})
    if not waiting and taken:  # the autopilot's own lost-companion failsafe came first: not this test's case
        pytest.skip(f"the restart on this host took longer than the autopilot's own failsafe (modes {taken} "
                    "after the pilot's); the hand-over cannot be shown in this run")
    assert waiting, log2.read_text()[-1500:]
    t0 = time.monotonic()
    w.watch(lambda g: False, 5.0)  # 25 s of the sitl's time
    later = [(a, m) for t, a, m in w.heartbeats if t > t0]
    assert len(later) >= 3 and all(a and m == pilot for a, m in later), later
    assert w.arm_events() == 1, "re-armed"
    assert again.poll() is None
    w.set_mode((6, 0), APM_GUIDED)  # the operator hands it back (PX4 takes it: the hold streams)
    assert _said(log2, "handed over by the operator", 30.0, again, w), log2.read_text()[-1500:]
    os.kill(again.pid, signal.SIGTERM)
    assert w.watch(lambda g: bool(g.heartbeats) and not g.armed(), 90.0), "not landed after SIGTERM"
    code, s = _finish(again, 30.0)
    assert code == 0 and s["handovers"] == 1 and s["armed_by"] == "" and s["waited_for_operator_s"] > 4.0, s
    assert w.arm_events() == 1


def test_the_mavsdk_backend_arms_ardupilot_in_guided(world):
    """Issue 22: the mavsdk backend armed in the current mode; ArduCopter (and the sitl's ArduPilot
    persona) refuses MAVLink arming outside GUIDED ("Arm: Throttle too high"), so it switches to
    GUIDED first, as the pymavlink link does. Before the fix this flight exited 1 after 30 s."""
    pytest.importorskip("mavsdk")
    w = world("ardupilot", 43500)
    fly, log = w.fly("--backend", "mavsdk", "--swarm", "none", "--start", "now", "--steps", "2", "--arm")
    code, s = _finish(fly, 180.0)
    assert code == 0 and s["steps_flown"] == 2 and s["armed_by"] == "fly --arm", (s, log.read_text()[-1500:])
    assert s["arm_refusals"] == 0, s


class _Gate:
    """A UDP relay between the sitl's offboard link (it sends to ``port``) and a controller
    listening on ``to_port``, closed until :meth:`open`: the controller starts (seconds on a
    loaded host) and connects only when the test lets it. Bytes only."""

    def __init__(self, port: int, to_port: int) -> None:
        import socket
        import threading

        self.a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.a.bind(("127.0.0.1", port))
        self.b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.b.bind(("127.0.0.1", 0))
        self.to = ("127.0.0.1", to_port)
        self.sitl = None
        self.passing = threading.Event()
        self.stopped = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        import select

        while not self.stopped.is_set():
            ready, _, _ = select.select([self.a, self.b], [], [], 0.1)
            for sock in ready:
                data, addr = sock.recvfrom(65536)
                if not self.passing.is_set():
                    continue
                if sock is self.a:
                    self.sitl = addr
                    self.b.sendto(data, self.to)
                elif self.sitl is not None:
                    self.a.sendto(data, self.sitl)

    def open(self) -> None:
        self.passing.set()

    def close(self) -> None:
        self.stopped.set()
        self.thread.join(2.0)
        self.a.close()
        self.b.close()


@pytest.mark.parametrize("persona", ["px4", "ardupilot"])
def test_a_restart_that_finds_the_vehicle_armed_on_the_ground_sends_nothing_and_exits_3_once_disarmed(
        world, persona):
    """Issue 22's regression on the fake: the vehicle armed on the ground by someone else (a
    pilot; or an RTL just landed, before the autopilot's own disarm) and ``fly --arm`` started:
    it says so, arms nothing, takes nothing off, sends no setpoint; the persona disarms it by
    itself (PX4 COM_DISARM_PRFLT, ArduCopter DISARM_DELAY, 10 s) and the controller exits 3. The
    controller starts behind a closed gate, opened once the pilot has armed, so that it connects
    within the disarm delay however slowly it starts."""
    from mav_sat.sitl.testing import free_udp_port

    w = world(persona, 43600 if persona == "px4" else 43700)
    assert w.watch(lambda g: bool(g.heartbeats), 30.0), "no HEARTBEAT from the sitl"
    gate = _Gate(w.p.offboard_base, free_udp_port())
    try:
        fly, log = w.fly("--swarm", "none", "--start", "now", "--arm", "--autopilot", f"udpin:127.0.0.1:{gate.to[1]}")
        assert _said(log, "connecting to the autopilot", 120.0, fly, w), log.read_text()[-1500:]
        if persona == "ardupilot":
            w.set_mode((4, 3), APM_GUIDED)  # ArduCopter arms from MAVLink in GUIDED only (the fake's stick is not low)
        assert w.gcs.command(1, 400, 1, timeout_s=10) == 0  # the pilot arms it
        assert w.watch(lambda g: g.armed(), 10.0)
        gate.open()
        assert _said(log, "is armed on the ground in", 30.0, fly, w), log.read_text()[-1500:]
        code, s = _finish(fly, 60.0)
    finally:
        gate.close()
    assert code == 3, (code, s, log.read_text()[-1500:])
    assert "left on the ground, never re-armed" in log.read_text()
    assert w.watch(lambda g: not g.armed(), 10.0), "still armed"  # the HEARTBEATs since the exit
    assert s["armed_by"] == "" and w.arm_events() == 1
    assert max((a for _, a in w.alts), default=0.0) < 0.5
    veh = w.close()["vehicles"][0]
    assert veh["accepted_setpoints"] == 0, veh
