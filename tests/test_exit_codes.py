"""The exit codes of mav_sat.errors.ExitCode, one test (at least) per code, at the command line.

0 done, 1 a bug (traceback), 2 bad input (one line), 3 someone else took the vehicle, 4 no
vehicle or the link lost, 5 a pre-flight check refused, 6 ran but the result is incomplete or
missed its check, 130 Ctrl-C. Fast where no vehicle is
needed (4 needs none); the fake sitl where one is (slow). Code 3 at the command line is
tests/test_mission.py's pilot override (a mode switch on the fake; exit 3), and in the
controller tests/test_controller.py's uncommanded-mode test.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mav_sat.cli import main
from mav_sat.errors import ExitCode
from mav_sat.sitl.testing import SitlProcess, port_block

ROOT = Path(__file__).resolve().parent.parent
N4 = str(ROOT / "policies" / "n4_d.npz")


def _free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def _arm() -> list[str]:
    return ["--arm"]  # the operator's go, without which the controller never arms


def test_the_table():
    assert [int(c) for c in ExitCode] == [0, 1, 2, 3, 4, 5, 6, 130]
    table = (ROOT / "docs" / "deploy.md").read_text(encoding="utf-8")
    for code in ExitCode:
        assert f"\n| {int(code)} | " in table, f"docs/deploy.md's exit-code table lacks {int(code)}"


def test_0_done_as_asked():
    port = _free_udp_port()
    assert main(["start", "--swarm", f"udpout:127.0.0.1:{port}", "--at", "now", "--resend-s", "0.2"]) == 0


def test_1_a_bug_prints_its_traceback(monkeypatch, capsys):
    import mav_sat.commands.evaluate as evaluate

    def bug(_args):
        raise RuntimeError("a bug in mav_sat")

    monkeypatch.setattr(evaluate, "run", bug)
    assert main(["evaluate", "--policy", N4]) == 1
    err = capsys.readouterr().err
    assert "Traceback" in err and "internal error (a bug" in err


@pytest.mark.parametrize("argv", [
    ["fly", "--policy", N4, "--autopilot", "bogus:xyz", "--start", "now", "--swarm", "none"],
    ["fly", "--policy", "/nonexistent.npz", "--start", "now", "--swarm", "none"],
    ["start", "--swarm", "udpout:127.0.0.1:9", "--at", "soon"],
    ["signing-setup", "--key", "/nonexistent.key", "--autopilot", "udpin:127.0.0.1:9"],
])
def test_2_bad_input_is_one_line(argv, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err


def test_2_a_tool_refuses_an_unknown_option():
    res = subprocess.run([sys.executable, str(ROOT / "tools" / "cli_docs.py"), "--bogus"], capture_output=True,
                         text=True, timeout=120)
    assert res.returncode == 2 and "unrecognized arguments: --bogus" in res.stderr


def test_2_a_tool_refuses_a_bad_file_in_one_line():
    """A tool's own main runs through mav_sat.errors.run_command: a UserError is one line, exit 2."""
    res = subprocess.run([sys.executable, str(ROOT / "tools" / "bench_decision.py"), "--policy", "/nonexistent.npz",
                          "--decisions", "1", "--allow-dirty"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1, res.stderr[-2000:]
    assert "Traceback" not in res.stderr and "does not exist" in res.stderr


@pytest.mark.parametrize("backend", ["pymavlink", "mavsdk"])
def test_4_no_vehicle_no_heartbeat(backend, capsys):
    if backend == "mavsdk":
        pytest.importorskip("mavsdk")
    port = _free_udp_port()
    rc = main(["fly", "--policy", N4, "--autopilot", f"udpin://127.0.0.1:{port}", "--backend", backend,
               "--start", "now", "--swarm", "none", "--connect-timeout-s", "1", "--json"])
    out = capsys.readouterr().out
    summary = json.loads(out.strip().splitlines()[-1])
    assert rc == 4 and summary["exit_code"] == 4 and "no" in summary["error"].lower(), summary


def test_4_an_unacknowledged_team_start():
    port = _free_udp_port()
    assert main(["start", "--swarm", f"udpout:127.0.0.1:{port}", "--at", "now", "--vehicles", "1",
                 "--timeout-s", "0.5", "--resend-s", "0.2"]) == 4


def test_4_signing_setup_with_no_autopilot(tmp_path, capsys):
    key = tmp_path / "k.key"
    key.write_bytes(bytes(range(32)))
    port = _free_udp_port()
    assert main(["signing-setup", "--key", str(key), "--autopilot", f"udpin:127.0.0.1:{port}", "--timeout-s", "1"]) == 4
    assert "no HEARTBEAT" in capsys.readouterr().err


def test_130_ctrl_c(monkeypatch, capsys):
    import mav_sat.commands.evaluate as evaluate

    def interrupted(_args):
        raise KeyboardInterrupt

    monkeypatch.setattr(evaluate, "run", interrupted)
    assert main(["evaluate", "--policy", N4]) == 130
    assert "interrupted" in capsys.readouterr().err


# -- with a vehicle: the fake sitl ------------------------------------------------------------
def _fly(tmp_path: Path, ports, extra: list[str]) -> tuple[subprocess.Popen, Path]:
    log = tmp_path / "fly.log"
    fly = subprocess.Popen(
        [sys.executable, "-m", "mav_sat.cli", "-v", "fly", "--policy", N4, "--agent", "0", "--flavour", "px4",
         "--offboard-port-base", str(ports.offboard_base), "--swarm", "none", "--ranging", "none", "--start", "now",
         "--json", *_arm(), *extra], cwd=ROOT, stdout=subprocess.PIPE, stderr=open(log, "w"), text=True)
    return fly, log


def _finish(fly: subprocess.Popen, timeout_s: float) -> tuple[int | None, dict]:
    try:
        out, _ = fly.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        os.kill(fly.pid, signal.SIGKILL)
        out, _ = fly.communicate(timeout=10)
    lines = [ln for ln in out.splitlines() if ln.startswith("{")]
    return fly.returncode, (json.loads(lines[-1]) if lines else {})


@pytest.mark.slow
@pytest.mark.integration
@pytest.mark.timeout(300)
def test_5_arming_refused_by_the_autopilot(tmp_path):
    ports = port_block(first=44000)
    with SitlProcess(["--vehicles", "1", "--persona", "px4", "--speedup", "5", "--no-start-when-ready",
                      "--autostart-delay-s", "100000", "--arm-refuse-s", "100000"], ports=ports,
                     log_path=tmp_path / "sitl.log"):
        fly, log = _fly(tmp_path, ports, ["--steps", "1", "--arm-retry-s", "0"])
        code, s = _finish(fly, 180.0)
    assert code == 5 and "arming" in s.get("error", ""), (s, log.read_text()[-1500:])


@pytest.mark.slow
@pytest.mark.integration
@pytest.mark.timeout(400)
def test_4_the_link_lost_mid_flight(tmp_path):
    """The autopilot's HEARTBEAT stops mid-episode (sitl --kill-heartbeat): hold, RTL, and a
    controller stopped while the link is still lost exits 4."""
    ports = port_block(first=44100)
    with SitlProcess(["--vehicles", "1", "--persona", "px4", "--speedup", "2", "--no-start-when-ready",
                      "--autostart-delay-s", "100000", "--kill-heartbeat", "0@60"], ports=ports,
                     log_path=tmp_path / "sitl.log"):
        fly, log = _fly(tmp_path, ports, ["--steps", "0", "--heartbeat-timeout-s", "3", "--failsafe-delay-s", "1"])
        deadline = time.monotonic() + 240.0
        while time.monotonic() < deadline and "failsafe_rtl" not in log.read_text() and fly.poll() is None:
            time.sleep(0.2)
        assert "failsafe_rtl" in log.read_text(), log.read_text()[-2000:]
        os.kill(fly.pid, signal.SIGTERM)
        code, s = _finish(fly, 120.0)
    assert code == 4 and s["failsafe_events"].get("heartbeat_lost") == 1 and s["steps_flown"] > 0, \
        (s, log.read_text()[-1500:])


def test_6_a_check_that_ran_and_failed_is_not_a_bug(tmp_path):
    """tools/coverage_check.py on coverage data of a run that imported one module only: it runs
    to its end, names the files no line of which ran, and exits 6 (not 1: nothing crashed)."""
    data, script = tmp_path / ".coverage", tmp_path / "one_module.py"
    script.write_text("import mav_sat.errors\n")
    # run from tmp_path: not this repository's pyproject.toml, whose parallel mode suffixes the file
    subprocess.run([sys.executable, "-m", "coverage", "run", f"--data-file={data}", "--source=mav_sat", str(script)],
                   cwd=tmp_path, check=True, capture_output=True, timeout=300)
    res = subprocess.run([sys.executable, str(ROOT / "tools" / "coverage_check.py"), "--data", str(data), "--quiet"],
                         cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert res.returncode == ExitCode.INCOMPLETE == 6, res.stdout[-2000:] + res.stderr[-2000:]
    assert "Traceback" not in res.stderr
    assert "NOT RUN by the fast tier: mav_sat/sitl/sim.py" in res.stdout
    assert "NOT RUN by the fast tier: mav_sat/errors.py" not in res.stdout
