"""``mav-sat reproduce`` end to end on a tiny configuration: files, JSON schema, resume."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mav_sat.experiments.reproduce import ReproduceConfig, reproduce
from mav_sat.experiments.sweep import LocalBackend, parse_overrides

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


def test_interrupted_reproduction_resumes_to_the_same_table(fresh: tuple[Path, dict], tmp_path: Path) -> None:
    _, table = fresh
    runs, out = tmp_path / "runs", tmp_path / "results"
    cmd = [sys.executable, "-m", "mav_sat.cli", "reproduce", "--runs", "2", "--episodes", "1000",
           "--eval-episodes", "60", "--seed", "3", "--filter-size", "3", "--run-dir", str(runs),
           "--out", str(out), "--workers", "2", "--no-progress"]
    for s in TINY_SET:
        cmd += ["--set", s]
    proc = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 300  # bounded; a busy host only makes the wait longer
    while time.monotonic() < deadline and len(list(runs.glob("train/*/*.json"))) < 2:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C: the whole process group, as a terminal does
    proc.communicate(timeout=300)
    done = len(list(runs.glob("*/*/*.json")))
    assert proc.returncode != 0 and not (out / "table1.json").exists()
    assert 2 <= done < 14
    resumed = reproduce(TINY, runs, out, LocalBackend(2), progress=False)
    assert resumed["timing"]["tasks_resumed"] == done
    assert resumed["timing"]["tasks_run"] == 14 - done
    assert resumed["timing"]["complete_run_in_this_call"] is False
    assert _stable(resumed) == _stable(json.loads(json.dumps(table)))
