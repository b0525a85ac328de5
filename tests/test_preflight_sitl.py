"""The checks before arming, through ``mav-sat fly`` against the sitl: each refusal is exit 5 with
one line on stderr, the JSON summary carries it, and the autopilot (an independent ground station
on its GCS port) was never armed; ``--set-failsafe-params`` sets what a refusal names and flies.
And what those parameters buy: ``kill -9`` of the controller in flight leaves the sitl's vehicle
returning and landing by itself, as real firmware does (PX4: offboard loss, COM_OBL_RC_ACT Return;
ArduCopter: the GCS failsafe on the companion's HEARTBEAT).
The checks one by one: tests/test_preflight.py; on real firmware: tests/test_firmware_preflight.py.

Real processes on loopback, every wait bounded, every process stopped by its PID.
"""

from __future__ import annotations

import json
import os
import re
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mav_sat.sitl.testing import MavClient, SitlProcess, port_block

ROOT = Path(__file__).resolve().parent.parent
N4 = str(ROOT / "policies" / "n4_d.npz")
#: The sitl's default area origin, and one 5 km north of it (a mistyped latitude).
ORIGIN = (47.397742, 8.545594, 488.0)
ORIGIN_5KM = (ORIGIN[0] + 5000.0 / 111200.0, ORIGIN[1], ORIGIN[2])

pytestmark = [pytest.mark.integration, pytest.mark.timeout(300)]


def fly_argv(persona: str, offboard_base: int, *extra: str) -> list[str]:
    """``mav-sat fly`` for a lone vehicle on the sitl, with the operator's go (the one place its flags
    are built)."""
    return [sys.executable, "-m", "mav_sat.cli", "fly", "--policy", N4, "--agent", "0", "--flavour", persona,
            "--offboard-port-base", str(offboard_base), "--swarm", "none", "--ranging", "none", "--start", "now",
            "--json", "--arm", *extra]


class _Bench:
    """One sitl vehicle and a ground station (sysid 245) on its GCS port that sets parameters
    and watches the HEARTBEAT's armed flag."""

    def __init__(self, tmp_path: Path, persona: str, first_port: int, speedup: float = 1.0) -> None:
        self.persona = persona
        self.ports = port_block(first=first_port)
        self.sitl = SitlProcess(["--vehicles", "1", "--persona", persona, "--speedup", str(speedup),
                                 "--no-start-when-ready", "--autostart-delay-s", "100000"],
                                ports=self.ports, log_path=tmp_path / "sitl.log")
        self.gcs = MavClient(self.ports.gcs)
        self.gcs.wait("HEARTBEAT", timeout_s=20, sysid=1)
        self.armed_seen = False

    def set_param(self, name: str, value: float, mav_type: int) -> None:
        wire = struct.unpack("<f", struct.pack("<i", int(value)))[0] if (
            self.persona == "px4" and mav_type != 9) else float(value)
        self.gcs.mav.param_set_send(1, 1, name.encode(), wire, mav_type)
        self.gcs.wait("PARAM_VALUE", lambda m: m.param_id == name and m.param_value == wire, 5, sysid=1)

    def read_param(self, name: str) -> float:
        self.gcs.mav.param_request_read_send(1, 1, name.encode(), -1)
        return float(self.gcs.wait("PARAM_VALUE", lambda m: m.param_id == name, 5, sysid=1).param_value)

    def fly(self, *extra: str, timeout_s: float = 120.0) -> tuple[int | None, str, dict]:
        """Run ``mav-sat fly`` to its end (bounded), watching the armed flag meanwhile."""
        proc = subprocess.Popen(fly_argv(self.persona, self.ports.offboard_base, *extra), cwd=ROOT,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                env={**os.environ, "PYTHONPATH": str(ROOT)})
        deadline = time.monotonic() + timeout_s
        while proc.poll() is None and time.monotonic() < deadline:
            m = self.gcs.conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.2)
            if m is not None and m.get_srcSystem() == 1 and m.get_srcComponent() == 1 and m.base_mode & 128:
                self.armed_seen = True
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
        out, err = proc.communicate(timeout=10)
        lines = [ln for ln in out.splitlines() if ln.startswith("{")]
        return proc.returncode, err, (json.loads(lines[-1]) if lines else {})

    def close(self) -> None:
        self.gcs.close()
        self.sitl.stop()


@pytest.fixture
def bench(tmp_path):
    made: list[_Bench] = []

    def make(persona: str, first_port: int, speedup: float = 1.0) -> _Bench:
        made.append(_Bench(tmp_path, persona, first_port, speedup))
        return made[-1]
    yield make
    for b in made:
        b.close()


def _refused(code, err, summary, bench, words):
    lines = [ln for ln in err.splitlines() if "pre-flight check refused" in ln]
    assert code == 5, (code, err[-1500:])
    assert len(lines) == 1 and words in lines[0], err[-1500:]
    assert summary.get("exit_code") == 5 and words in summary.get("error", ""), summary
    assert not bench.armed_seen, "the vehicle was armed"


@pytest.mark.parametrize("persona", ["px4", "ardupilot"])
def test_an_area_origin_5_km_from_home_is_refused_before_arming(bench, persona):
    b = bench(persona, 43000 if persona == "px4" else 43100)
    origin = ",".join(repr(v) for v in ORIGIN_5KM)
    code, err, summary = b.fly(f"--area-origin={origin}", "--steps", "2")
    _refused(code, err, summary, b, "m from the search area (max_home_distance_m 300 m)")
    assert 4900 <= int(re.search(r"home is (\d+) m from", err).group(1)) <= 5000, err


@pytest.mark.slow
def test_px4_holding_on_a_lost_companion_is_refused_naming_the_parameter(bench):
    b = bench("px4", 43200)
    b.set_param("COM_OBL_RC_ACT", 5, 6)  # Hold: hovers until the battery is gone
    code, err, summary = b.fly("--steps", "2")
    _refused(code, err, summary, b, "COM_OBL_RC_ACT is 5 (Hold)")
    assert "set COM_OF_LOSS_T 1, COM_OBL_RC_ACT 3" in err


@pytest.mark.slow
def test_arducopter_without_a_gcs_failsafe_is_refused_naming_the_parameters(bench):
    b = bench("ardupilot", 43300)
    b.set_param("FS_GCS_ENABLE", 0, 2)  # a stock ArduCopter's
    code, err, summary = b.fly("--steps", "2")
    _refused(code, err, summary, b, "FS_GCS_ENABLE is 0 (disabled)")
    assert "set FS_GCS_ENABLE 1, FS_GCS_TIMEOUT 5, SYSID_MYGCS 1" in err


@pytest.mark.slow
def test_an_rtl_altitude_off_the_layer_is_refused_and_set_on_request(bench):
    """The sitl's RTL altitude is its 10 m layer; a controller flying at 14 m would hand a failsafe
    return to another agent's layer: refused, then flown with --set-failsafe-params."""
    b = bench("px4", 43400)
    code, err, summary = b.fly("--altitude-m", "14", "--steps", "2")
    _refused(code, err, summary, b, "RTL_RETURN_ALT is 10 m, not this agent's layer 14 m")
    code, err, summary = b.fly("--altitude-m", "14", "--steps", "2", "--set-failsafe-params", timeout_s=180.0)
    assert code == 0 and summary["steps_flown"] == 2, (code, err[-1500:])
    assert b.armed_seen and b.read_param("RTL_RETURN_ALT") == 14.0


@pytest.mark.slow
@pytest.mark.parametrize("persona", ["px4", "ardupilot"])
def test_kill_9_in_flight_leaves_the_sitl_vehicle_returning_and_landing(bench, persona):
    b = bench(persona, 43500 if persona == "px4" else 43600, speedup=5.0)
    offboard, rtl = (6 << 16, (4 << 16) | (5 << 24)) if persona == "px4" else (4, 6)
    proc = subprocess.Popen(fly_argv(persona, b.ports.offboard_base, "--steps", "500"), cwd=ROOT,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            env={**os.environ, "PYTHONPATH": str(ROOT)})
    try:
        b.gcs.wait("HEARTBEAT", lambda m: m.base_mode & 128 and m.custom_mode == offboard, 120, sysid=1)
        time.sleep(3.0)
        assert proc.poll() is None, "the controller ended before the kill"
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
        # PX4 COM_OF_LOSS_T 1 s, ArduCopter FS_GCS_TIMEOUT 5 s (both clocks): then RTL, land, disarm
        b.gcs.wait("HEARTBEAT", lambda m: m.custom_mode == rtl, 30, sysid=1)
        b.gcs.wait("HEARTBEAT", lambda m: not m.base_mode & 128, 120, sysid=1)
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(10)
