"""The sweep: grid, seeds, --set overrides, atomic results, resume, retries, local vs Ray."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from mav_sat.cli import main
from mav_sat.experiments.harness.sweep import (
    Grid,
    LocalBackend,
    SweepMismatchError,
    Task,
    TaskOutput,
    file_path,
    parse_overrides,
    result_path,
    run_tasks,
)
from mav_sat.experiments.harness.sweep.backends import exited
from mav_sat.policy import load_policy

TINY = ["--set", "chunk_episodes=100", "--set", "eval_every=100", "--set", "eval_episodes=20"]


def tiny_grid(**kw: Any) -> Grid:
    base = dict(agents=(2,), rewards=("G", "D"), runs=2, episodes=200, final_eval_episodes=20,
                overrides=parse_overrides(["chunk_episodes=100", "eval_every=100", "eval_episodes=20"]))
    base.update(kw)
    return Grid(**base)


def flaky(payload: dict[str, Any]) -> TaskOutput:
    """Fails on its first call for a given marker file, succeeds afterwards."""
    marker = Path(payload["marker"])
    if not marker.exists():
        marker.write_text("failed once")
        raise RuntimeError("simulated failure")
    return TaskOutput(metrics={"value": payload["value"]}, files={"data.bin": b"x" * payload["value"]})


def dies_once(payload: dict[str, Any]) -> TaskOutput:
    """Kills its worker process on the first call (a segfault or OOM kill, say)."""
    marker = Path(payload["marker"])
    if not marker.exists():
        marker.write_text("died once")
        os._exit(1)
    return TaskOutput(metrics={"value": payload["value"]})


def always_fails(payload: dict[str, Any]) -> TaskOutput:
    raise RuntimeError(f"broken task {payload['value']}")


def square(payload: dict[str, Any]) -> TaskOutput:
    return TaskOutput(metrics={"value": payload["value"] ** 2})


def sleeps(payload: dict[str, Any]) -> TaskOutput:
    Path(payload["started"]).touch()
    time.sleep(payload["s"])
    return TaskOutput(metrics={"value": 0})


def test_an_interrupt_stops_the_local_workers_and_their_tasks(tmp_path: Path) -> None:
    """Ctrl-C in the driver (or an error) ends the tasks in flight: the workers are terminated,
    not left running (the interpreter's exit then waited for them: a Ctrl-C'd reproduce once
    hung past the test's 300 s bound). The tasks here would sleep 10 minutes."""
    backend = LocalBackend(2)
    procs: list[Any] = []
    try:
        with pytest.raises(KeyboardInterrupt), backend:
            marks = [tmp_path / f"started{i}" for i in range(2)]
            futs = [backend.submit(sleeps, {"s": 600, "started": str(m)}) for m in marks]
            deadline = time.monotonic() + 300  # hang bound: the workers start, however busy the host
            while time.monotonic() < deadline and not all(m.exists() for m in marks):
                time.sleep(0.05)
            assert all(m.exists() for m in marks)
            procs = list(backend._pool._processes.values())  # type: ignore[union-attr]
            raise KeyboardInterrupt
        assert len(procs) == 2 and all(exited(p, 30.0) for p in procs)  # stopped: at once, not in 10 minutes
        assert all(f.done() for f in futs)
    finally:
        for p in procs:
            if not exited(p, 0.0):
                p.kill()


# -- seeds and overrides ---------------------------------------------------------------------
def test_seeds_are_derived_and_recorded() -> None:
    g = tiny_grid(base_seed=7, agents=(2, 4))
    tasks = g.train_tasks()
    assert len(tasks) == 2 * 2 * 2
    for t in tasks:
        p = t.payload
        assert p["seed"] == 7 + p["run"] == p["train_config"]["seed"]
        assert p["final_eval"]["seed"] == 1_000_000 + 7 + p["run"]
    assert len({t.key for t in tasks}) == len(tasks)


def test_set_overrides_parse_by_field_type() -> None:
    ov = parse_overrides(["gamma=0.95", "detection_radius_m=6", "coder.n_tilings=32", "agent_start_m=10,20",
                          "share_detections=false"])
    assert ov.train == {"gamma": 0.95}
    assert ov.scenario == {"detection_radius_m": 6.0, "agent_start_m": (10.0, 20.0), "share_detections": False}
    assert ov.coder == {"n_tilings": 32}
    g = Grid(agents=(2,), rewards=("D",), runs=1, episodes=10, overrides=ov)
    assert g.scenario(2).detection_radius_m == 6.0 and g.train_config("D", 0).gamma == 0.95


@pytest.mark.parametrize("item, message", [
    ("gama=0.9", "unknown field 'gama'"),
    ("gamma", "expects key=value"),
    ("gamma=abc", "expected a number"),
    ("seed=3", "use --seed"),
    ("n_agents=3", "use --agents"),
    ("bogus.gamma=0.9", "unknown group"),
    ("scenario.gamma=0.9", "unknown field"),
])
def test_set_rejects_bad_items(item: str, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        parse_overrides([item])


def test_set_value_is_validated_by_the_config() -> None:
    with pytest.raises(ValueError, match="gamma must be in"):
        Grid(agents=(2,), rewards=("D",), runs=1, episodes=10, overrides=parse_overrides(["gamma=1.5"]))


def test_cli_reports_unknown_key(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sweep", "--runs", "1", "--episodes", "10", "--out", str(tmp_path), "--set", "foo=1"]) == 2
    assert "unknown field 'foo'" in capsys.readouterr().err


# -- engine: results, resume, retries ----------------------------------------------------------
def test_failed_task_is_retried_and_stored(tmp_path: Path) -> None:
    tasks = [Task(f"t/{i}", flaky, {"marker": str(tmp_path / f"m{i}"), "value": i + 1}) for i in range(3)]
    rep = run_tasks(tasks, tmp_path / "out", LocalBackend(2), retries=1, progress=False)
    assert rep.ok and sorted(rep.ran) == ["t/0", "t/1", "t/2"]
    for i, t in enumerate(tasks):
        r = json.loads(result_path(tmp_path / "out", t.key).read_text())
        assert r["run"]["attempts"] == 2 and r["metrics"] == {"value": i + 1}
        assert file_path(tmp_path / "out", t.key, "data.bin").read_bytes() == b"x" * (i + 1)


def test_worker_that_dies_is_replaced_and_its_task_retried(tmp_path: Path) -> None:
    tasks = [Task("dies", dies_once, {"marker": str(tmp_path / "m"), "value": 5}),
             Task("fine", square, {"value": 4})]
    rep = run_tasks(tasks, tmp_path / "out", LocalBackend(1), retries=2, progress=False)
    assert rep.ok and rep.results["dies"]["metrics"] == {"value": 5}
    assert rep.results["dies"]["run"]["attempts"] == 2 and rep.results["fine"]["metrics"] == {"value": 16}


def test_task_that_keeps_failing_is_reported_not_lost(tmp_path: Path) -> None:
    tasks = [Task("good", square, {"value": 3}), Task("bad", always_fails, {"value": 1})]
    rep = run_tasks(tasks, tmp_path, LocalBackend(1), retries=1, progress=False)
    assert not rep.ok and set(rep.failed) == {"bad"} and "broken task 1" in rep.failed["bad"]
    assert json.loads((tmp_path / "failed.json").read_text()) == rep.failed
    assert rep.results["good"]["metrics"] == {"value": 9}
    # fixed on the next call: only the failed task runs, and failed.json goes away
    rep2 = run_tasks([tasks[0], Task("bad", square, {"value": 1})], tmp_path, LocalBackend(1), progress=False)
    assert rep2.ok and rep2.ran == ["bad"] and rep2.skipped == ["good"]
    assert not (tmp_path / "failed.json").exists()


def test_resume_skips_valid_results_and_reruns_damaged_ones(tmp_path: Path) -> None:
    tasks = [Task(f"t/{i}", flaky, {"marker": str(tmp_path / "never-fails"), "value": i + 1}) for i in range(4)]
    (tmp_path / "never-fails").write_text("")
    run_tasks(tasks, tmp_path / "o", LocalBackend(2), progress=False)
    file_path(tmp_path / "o", "t/1", "data.bin").write_bytes(b"corrupt")   # file no longer matches sha256
    result_path(tmp_path / "o", "t/2").write_text("{not json")             # unreadable result
    result_path(tmp_path / "o", "t/3").unlink()                            # never finished
    rep = run_tasks(tasks, tmp_path / "o", LocalBackend(2), progress=False)
    assert sorted(rep.ran) == ["t/1", "t/2", "t/3"] and rep.skipped == ["t/0"]
    assert file_path(tmp_path / "o", "t/1", "data.bin").read_bytes() == b"xx"


def test_result_of_another_sweep_is_refused(tmp_path: Path) -> None:
    run_tasks([Task("a", square, {"value": 2})], tmp_path, LocalBackend(1), progress=False)
    with pytest.raises(SweepMismatchError, match="different sweep"):
        run_tasks([Task("a", square, {"value": 3})], tmp_path, LocalBackend(1), progress=False)


# -- training sweeps -------------------------------------------------------------------------
def _weights(out: Path, grid: Grid) -> dict[str, np.ndarray]:
    return {t.key: load_policy(file_path(out, t.key, "policy.npz")).weights for t in grid.train_tasks()}


def test_sweep_command_trains_every_cell_and_resumes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["sweep", "--agents", "2,4", "--reward", "G,D", "--runs", "2", "--episodes", "200", "--seed", "5",
            "--eval-episodes", "20", "--out", str(tmp_path), "--no-progress", "--json", *TINY]
    assert main(argv) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["ran"] == 8 and s["skipped"] == 0 and not s["failed"] and len(s["cells"]) == 4
    r = json.loads((tmp_path / "train" / "N4_D" / "run001.json").read_text())
    assert r["payload"]["seed"] == 6 and r["metrics"]["seed"] == 6
    pol = load_policy(tmp_path / "train" / "N4_D" / "run001.policy.npz")
    assert pol.seed == 6 and pol.reward == "D" and pol.n_agents == 4
    assert pol.evaluation["mean_f"] == r["metrics"]["mean_f"]
    assert json.loads((tmp_path / "sweep.json").read_text())["grid"]["base_seed"] == 5
    assert main(argv) == 0
    s2 = json.loads(capsys.readouterr().out)
    assert s2["ran"] == 0 and s2["skipped"] == 8 and s2["cells"] == s["cells"]


def test_node_check_names_every_difference_in_one_line() -> None:
    from mav_sat.experiments.harness.sweep import nodecheck

    driver = nodecheck.environment()
    assert driver["mav_sat"] is not None and driver["packages"]["numpy"] == np.__version__
    assert nodecheck.mismatches(driver, driver) == []
    node = {**driver, "python": "3.10.0", "packages": {**driver["packages"], "numpy": "1.26.4", "numba": None},
            "mav_sat": None, "node_ip": "10.0.0.2", "node_id": "abcdef0123456789"}
    problems = nodecheck.mismatches(driver, node)
    assert problems == [f"python 3.10.0 (driver {driver['python']})", f"numpy 1.26.4 (driver {np.__version__})",
                        f"numba missing (driver {driver['packages']['numba']})", "mav_sat cannot be imported"]
    line = nodecheck.describe(node, problems)
    assert line.startswith("node 10.0.0.2 (id abcdef01): python 3.10.0") and "\n" not in line
    other = {**driver, "mav_sat": {"path": "/srv/old/mav_sat", "source_sha256": "0" * 64}}
    assert nodecheck.mismatches(driver, other) == [
        f"mav_sat at /srv/old/mav_sat has other source (sha256 000000000000, driver "
        f"{driver['mav_sat']['source_sha256'][:12]})"]
