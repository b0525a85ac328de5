"""``mav-sat reproduce`` end to end on a tiny configuration: files, JSON schema, resume."""

from __future__ import annotations

import contextlib
import json
import os
import select
import shutil
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from mav_sat.experiments.harness.sweep import LocalBackend, parse_overrides
from mav_sat.experiments.studies.reproduce import ReproduceConfig, reproduce

TINY_SET = ["chunk_episodes=250", "eval_every=250", "eval_episodes=40"]
TINY = ReproduceConfig(runs=2, episodes=1000, eval_episodes=60, base_seed=3, filter_size=3,
                       overrides=parse_overrides(TINY_SET))
ROW_KEYS = {"agents", "method", "mean_f", "std_f", "pct_of_p1", "paper_mean_f", "paper_std_f", "runs",
            "per_run_f", "within_paper_spread_or_better"}


def _stable(table: dict) -> dict:
    """What must not change between a fresh and a resumed reproduction."""
    return {"rows": table["rows"], "checks": table["checks"], "config": table["config"]}


@pytest.fixture(scope="module")
def fresh(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    base = tmp_path_factory.mktemp("fresh")
    table = reproduce(TINY, base / "runs", base / "results", LocalBackend(2), progress=False)
    return base, table


def test_reproduce_writes_table_and_figures(fresh: tuple[Path, dict]) -> None:
    base, table = fresh
    out = base / "results"
    names = sorted(p.name for p in out.iterdir())
    assert names == ["fig2_n2.png", "fig2_n4.png", "fig3_n4_d.png", "fig4_n4.png", "table1.json", "table1.md"]
    for n in names:
        if n.endswith(".png"):
            assert (out / n).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    on_disk = json.loads((out / "table1.json").read_text())
    assert on_disk == json.loads(json.dumps(table))
    rows = on_disk["rows"]
    assert [(r["agents"], r["method"]) for r in rows] == [(n, m) for n in (2, 4) for m in ("G", "D", "P1")]
    for r in rows:
        assert ROW_KEYS <= set(r)
        assert isinstance(r["mean_f"], float) and isinstance(r["std_f"], float) and r["runs"] == 2
        assert 0.0 <= r["mean_f"] <= 60.0 and len(r["per_run_f"]) == 2
    p1 = {r["agents"]: r for r in rows if r["method"] == "P1"}
    assert p1[2]["pct_of_p1"] == 100.0 and p1[2]["paper_mean_f"] == 46.67 and p1[4]["paper_std_f"] == 0.44
    for r in rows:  # the greedy team never beats the optimum on the same episodes
        assert r["mean_f"] <= p1[r["agents"]]["mean_f"] + 1e-9
    assert set(on_disk["checks"]["d_above_g"]) == {"2", "4"}
    tm = on_disk["timing"]
    assert tm["wall_s"] > 0 and tm["tasks_run"] == 2 * 2 * 2 + 2 * 3 and tm["tasks_resumed"] == 0
    assert tm["complete_run_in_this_call"] is True
    md = (out / "table1.md").read_text()
    assert "| 4 | D |" in md and "Wall time" in md and "CPU time" in md


#: The child of the interrupt test: ``mav-sat reproduce`` whose driver, once it has stored its
#: second task result, says so on the pipe whose descriptor is argv[1] and waits there. The
#: test's Ctrl-C lands in that wait, so the run cannot finish before the signal however busy
#: the host is (no timing involved), and exactly two results are stored when it stops.
GATED_REPRODUCE = textwrap.dedent("""
    import os, signal, sys, time
    # Ctrl-C as in a terminal: a test run started in the background by a shell without job
    # control (``make test &``) inherits SIGINT ignored, and the child would sleep through it
    signal.signal(signal.SIGINT, signal.default_int_handler)
    from mav_sat.cli import main
    from mav_sat.experiments.harness.sweep import engine
    stored = []
    write_result = engine.write_result

    def write_then_wait(*args, **kwargs):
        result = write_result(*args, **kwargs)
        stored.append(result)
        if len(stored) == 2:
            os.write(GATE_FD, b"stored 2\\n")
            time.sleep(600)  # the Ctrl-C arrives here
        return result

    GATE_FD = int(sys.argv[1])
    engine.write_result = write_then_wait
    sys.exit(main(sys.argv[2:]))
""")


def _read_pipe(fd: int, timeout_s: float) -> bytes:
    """What a child wrote to a pipe, or b"" if nothing came within the (generous) bound."""
    ready, _, _ = select.select([fd], [], [], timeout_s)
    return os.read(fd, 100) if ready else b""


@pytest.mark.slow
def test_interrupted_reproduction_resumes_to_the_same_table(fresh: tuple[Path, dict], tmp_path: Path) -> None:
    _, table = fresh
    runs, out = tmp_path / "runs", tmp_path / "results"
    gate_r, gate_w = os.pipe()
    cmd = [sys.executable, "-c", GATED_REPRODUCE, str(gate_w), "reproduce", "--runs", "2", "--episodes", "1000",
           "--eval-episodes", "60", "--seed", "3", "--filter-size", "3", "--run-dir", str(runs),
           "--out", str(out), "--workers", "2", "--no-progress", "--allow-dirty"]
    for s in TINY_SET:
        cmd += ["--set", s]
    with open(tmp_path / "stderr.txt", "wb") as err:
        proc = subprocess.Popen(cmd, start_new_session=True, stdout=err, stderr=err, pass_fds=(gate_w,))
    os.close(gate_w)
    try:
        line = _read_pipe(gate_r, 300.0)  # bounded; a busy host only makes the wait longer
        assert line == b"stored 2\n", (line, (tmp_path / "stderr.txt").read_text())
        os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C: the whole process group, as a terminal does
        proc.communicate(timeout=300)
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)  # nothing of the group outlives the test
        os.close(gate_r)
    stderr = (tmp_path / "stderr.txt").read_text()
    assert proc.returncode == 130, stderr
    assert stderr.strip().splitlines()[-1] == "mav-sat reproduce: interrupted", stderr
    assert not (out / "table1.json").exists()
    done = len(list(runs.glob("*/*/*.json")))
    assert done == 2  # exactly the results stored before the interrupt
    resumed = reproduce(TINY, runs, out, LocalBackend(2), progress=False)
    assert resumed["timing"]["tasks_resumed"] == done
    assert resumed["timing"]["tasks_run"] == 14 - done
    assert resumed["timing"]["complete_run_in_this_call"] is False
    assert _stable(resumed) == _stable(json.loads(json.dumps(table)))


ROOT = Path(__file__).resolve().parent.parent


def _git(cwd: Path, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True, timeout=60)


def test_reproduce_refuses_a_dirty_source_tree(tmp_path: Path) -> None:
    """A table names the commit it was made on, so uncommitted code is refused before any task runs."""
    try:
        if _git(ROOT, "rev-parse", "--git-dir").returncode != 0:
            pytest.skip("not a git checkout")
    except OSError:
        pytest.skip("no git")
    clone = tmp_path / "clone"
    assert _git(tmp_path, "clone", "--quiet", "--local", "--shared", str(ROOT), str(clone)).returncode == 0
    # the clone runs this tree's package as committed code, then gets one uncommitted change
    shutil.copytree(ROOT / "mav_sat", clone / "mav_sat", dirs_exist_ok=True,
                    ignore=shutil.ignore_patterns("__pycache__"))
    assert _git(clone, "add", "-A", "mav_sat").returncode == 0
    assert _git(clone, "-c", "user.name=test", "-c", "user.email=test@localhost", "commit", "--quiet",
                "--allow-empty", "-m", "this tree's package").returncode == 0
    assert _git(clone, "status", "--porcelain").stdout == ""
    code = clone / "mav_sat" / "experiments" / "studies" / "reproduce.py"
    code.write_text(code.read_text(encoding="utf-8") + "\n# an uncommitted change\n", encoding="utf-8")
    out, runs = tmp_path / "out", tmp_path / "runs"
    cmd = [sys.executable, "-m", "mav_sat.cli", "reproduce", "--runs", "1", "--episodes", "1000",
           "--run-dir", str(runs), "--out", str(out), "--workers", "1", "--no-progress"]
    env = {**os.environ, "PYTHONPATH": str(clone)}
    proc = subprocess.run(cmd, cwd=clone, env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "mav_sat/experiments/studies/reproduce.py" in lines[0] and "--allow-dirty" in lines[0]
    assert not runs.exists() and not out.exists()


def test_reproduce_writes_into_runs_unless_told_results():
    """Issue 23: a plain ``mav-sat reproduce`` must not overwrite the shipped results/."""
    from mav_sat.cli import parse_args

    args = parse_args(["reproduce"])
    assert args.out.parts[0] == "runs" and args.run_dir.parts[0] == "runs"
    assert parse_args(["reproduce", "--out", "results"]).out == Path("results")
