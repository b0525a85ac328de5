"""Integration (issue 11): ``mav-sat fly`` against the sitl, as real PX4 / ArduCopter behave
where the controller must be careful: arming refused for the first seconds (PX4's pre-flight
checks: the sitl's ``--arm-refuse-s``), SIGTERM during the take-off and during the return.
The same behaviours on real firmware: tests/test_firmware_flight.py.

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

from mav_sat.sitl.testing import MavClient, SitlProcess, port_block

ROOT = Path(__file__).resolve().parent.parent
N4 = str(ROOT / "policies" / "n4_d.npz")

pytestmark = [pytest.mark.integration, pytest.mark.timeout(600)]


class _Flight:
    """One sitl vehicle (persona ``persona``), a ground station on its GCS port, one ``mav-sat fly``."""

    def __init__(self, tmp_path: Path, persona: str, sitl_extra: list[str], fly_extra: list[str],
                 first_port: int, speedup: float = 1.0) -> None:
        p = port_block(first=first_port)
        self.sitl: SitlProcess | None = None
        self.gcs = MavClient(p.gcs)
        self.log_path = tmp_path / "fly.log"
        self._err = open(self.log_path, "w")
        self.fly = subprocess.Popen(
            [sys.executable, "-m", "mav_sat.cli", "-v", "fly", "--policy", N4, "--agent", "0", "--flavour", persona,
             "--offboard-port-base", str(p.offboard_base), "--swarm", "none", "--ranging", "none", "--start", "now",
             "--json", "--arm", *fly_extra], cwd=ROOT, stdout=subprocess.PIPE, stderr=self._err, text=True)
        # the autopilot boots once the controller waits for it (its start-up time on a loaded
        # host then cannot eat the sitl's first seconds, when it refuses to arm)
        deadline = time.monotonic() + 120.0
        while time.monotonic() < deadline and "connecting to the autopilot" not in self.log() \
                and self.fly.poll() is None:
            time.sleep(0.1)
        streams = ["--apm-streams", "configured"] if persona == "ardupilot" else []  # positions from boot on
        self.sitl = SitlProcess(["--vehicles", "1", "--persona", persona, "--speedup", str(speedup),
                                 "--no-start-when-ready", "--autostart-delay-s", "100000", *streams, *sitl_extra],
                                ports=p, log_path=tmp_path / "sitl.log")
        self.alts: list[tuple[float, float]] = []  # (wall, relative_alt_m) as the autopilot reports them
        self.armed: list[tuple[float, bool]] = []

    def log(self) -> str:
        return self.log_path.read_text()

    def watch(self, until, timeout_s: float) -> bool:
        """Record the autopilot's altitude and arming until ``until(self)`` (bounded)."""
        deadline = time.monotonic() + timeout_s
        next_req = 0.0
        while time.monotonic() < deadline:
            if time.monotonic() >= next_req:  # the ArduPilot persona streams nothing unasked
                self.gcs.mav.command_long_send(1, 1, 511, 0, 33, 1e5, 0, 0, 0, 0, 0)
                next_req = time.monotonic() + 2.0
            m = self.gcs.conn.recv_match(type=["GLOBAL_POSITION_INT", "HEARTBEAT"], blocking=True, timeout=0.2)
            if m is not None and m.get_srcSystem() == 1 and m.get_srcComponent() == 1:
                if m.get_type() == "HEARTBEAT":
                    self.armed.append((time.monotonic(), bool(m.base_mode & 128)))
                else:
                    self.alts.append((time.monotonic(), m.relative_alt / 1000.0))
            if until(self):
                return True
            if self.fly.poll() is not None and not until(self):
                return until(self)
        return until(self)

    def arm_events(self) -> int:
        n, prev = 0, False
        for _, a in self.armed:
            n += a and not prev
            prev = a
        return n

    def finish(self, timeout_s: float = 90.0) -> tuple[int | None, dict]:
        try:
            out, _ = self.fly.communicate(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            os.kill(self.fly.pid, signal.SIGKILL)
            out, _ = self.fly.communicate(timeout=5)
        lines = [ln for ln in out.splitlines() if ln.startswith("{")]
        return self.fly.returncode, (json.loads(lines[-1]) if lines else {})

    def close(self) -> None:
        if self.fly.poll() is None:
            os.kill(self.fly.pid, signal.SIGKILL)
            self.fly.communicate(timeout=5)
        self._err.close()
        self.gcs.close()
        if self.sitl is not None:
            self.sitl.stop()


@pytest.fixture
def flight(tmp_path):
    made: list[_Flight] = []

    def make(*args, **kw):
        made.append(_Flight(tmp_path, *args, **kw))
        return made[-1]
    yield make
    for f in made:
        f.close()


@pytest.mark.slow
def test_arming_refused_after_boot_is_asked_again_and_the_flight_goes_on(flight):
    """The sitl refuses arming (MAV_RESULT 1) for its first 24 simulated s (6 s of wall time at x4,
    as at x1 before), as PX4 does while its pre-flight checks run: the controller asks again
    (bounded: 30 s of wall time) and then flies its steps. No timing is asserted, so x4."""
    f = flight("px4", ["--arm-refuse-s", "24"], ["--steps", "2"], 42000, speedup=4.0)
    code, s = f.finish(120.0)
    assert code == 0 and s["steps_flown"] == 2, (s, f.log()[-1500:])
    assert s["arm_refusals"] >= 1 and "asking again every" in f.log()


def test_arming_refused_longer_than_the_bound_gives_up_with_a_clear_message(flight):
    f = flight("px4", ["--arm-refuse-s", "1000"], ["--steps", "2", "--arm-retry-s", "4"], 42100)
    code, s = f.finish(60.0)
    assert code == 5 and "still refused after 4 s" in s["error"], (s, f.log()[-1500:])  # ExitCode.PREFLIGHT_REFUSED
    assert not any(a for _, a in f.armed)


@pytest.mark.slow
@pytest.mark.parametrize("persona", ["px4", "ardupilot"])
def test_sigterm_during_take_off_lands_without_finishing_the_climb(flight, persona):
    f = flight(persona, [], ["--steps", "30"], 42200 if persona == "px4" else 42300)
    assert f.watch(lambda g: bool(g.alts) and 1.0 < g.alts[-1][1] < 5.0, 90.0), f.log()[-1500:]
    t_sig = time.monotonic()
    os.kill(f.fly.pid, signal.SIGTERM)
    assert f.watch(lambda g: bool(g.armed) and g.armed[-1][0] > t_sig and not g.armed[-1][1], 60.0), \
        f"not disarmed after the SIGTERM landing:\n{f.log()[-1500:]}"
    code, s = f.finish(30.0)
    assert code == 0 and s["stopped_by"] == "SIGTERM" and s["steps_flown"] == 0, s
    top = max(a for t, a in f.alts if t > t_sig + 1.0)
    assert top < 9.0, f"climbed on to {top:.1f} m after SIGTERM"
    assert "during take-off: landing where it is" in f.log()


@pytest.mark.slow
def test_sigterm_during_the_return_still_lands(flight):
    # x4: no timing is asserted; the log shows that the signal came while the vehicle was returning
    f = flight("px4", [], ["--steps", "6"], 42400, speedup=4.0)
    deadline = time.monotonic() + 90.0
    while time.monotonic() < deadline and "returning and landing" not in f.log() and f.fly.poll() is None:
        f.watch(lambda g: False, 0.2)
    assert "returning and landing" in f.log(), f.log()[-1500:]
    os.kill(f.fly.pid, signal.SIGTERM)
    assert f.watch(lambda g: bool(g.armed) and not g.armed[-1][1] and bool(g.alts) and g.alts[-1][1] < 0.3, 60.0), \
        f"not landed and disarmed after SIGTERM in the return:\n{f.log()[-1500:]}"
    code, s = f.finish(30.0)
    assert code == 0 and s["steps_flown"] == 6, s
    assert "SIGTERM on the way home: landing here" in f.log(), f.log()[-1500:]
    assert f.arm_events() <= 1  # never re-armed (the first arming may predate the watch)
