"""The scaling study (mav_sat.experiments.studies.scaling) on a tiny configuration, on the sweep engine."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

pytest.importorskip("numba")
pytest.importorskip("highspy")

from mav_sat.experiments.studies import (
    scaling,
    scaling_report,  # noqa: E402  (after the skips)
)


def test_tiny_study(tmp_path: Path) -> None:
    cfg = scaling.Config("tiny_n3_m3", 3, 3, episodes=500, seeds=(1,), eval_episodes=20, time_limit_s=1.0)
    assert cfg.scenario().target_entry == "all_sides"
    assert scaling.Config.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
    tasks = scaling.tasks_for([cfg], cost_ns=(3,), cost_ms=(3,), batch=16, train_episodes=20)
    keys = sorted(t.key for t in tasks)
    assert keys == ["cost/3/3", "p1/tiny_n3_m3", "train/tiny_n3_m3/D/1"]
    assert all(t.code_version.startswith("mav_sat ") for t in tasks)
    recs = scaling.run_study(tasks, tmp_path, jobs=1, progress=False)
    assert sorted(recs) == keys
    for k in keys:
        assert json.loads((tmp_path / f"{k}.json").read_text())["code_version"] \
            == next(t.code_version for t in tasks if t.key == k)
    # resumable: a second call runs nothing and returns the same records
    mtimes = {k: (tmp_path / f"{k}.json").stat().st_mtime_ns for k in keys}
    again = scaling.run_study(tasks, tmp_path, jobs=1, progress=False)
    assert json.dumps(again, sort_keys=True) == json.dumps(recs, sort_keys=True)
    assert {k: (tmp_path / f"{k}.json").stat().st_mtime_ns for k in keys} == mtimes
    rows = scaling.summarise([cfg], recs)
    assert len(rows) == 1
    r = rows[0]
    for key in ("n", "m", "reward", "f_mean", "f_seeds", "p1_mean", "gap_mean", "ratio", "max_f",
                "train_wall_s", "train_cpu_s", "weights_bytes_per_agent", "p1_ge_f_all"):
        assert key in r
    assert (r["n"], r["m"], r["entry"], r["eval_episodes"]) == (3, 3, "all_sides", 20)
    assert r["p1_ge_f_all"] and r["p1_mean"] >= r["f_mean"] and r["p1_mean"] <= r["max_f"]
    assert r["weights_bytes_per_agent"] == 64 * 2**6 * 9 * 4
    cost = recs["cost/3/3"]
    assert cost["env_step_s_per_agent_step"] > 0 and cost["train_step_s_per_agent_step"] > 0
    scaling_report.write_md(rows, [cost], tmp_path / "s.md", {"command": "x", "commit": "c", "eval_seed": 12345,
                                                             "wall_s": 1.0, "cpu_s": 1.0, "jobs": 1, "work": tmp_path,
                                                             "notes": []})
    md = (tmp_path / "s.md").read_text()
    assert "| 3 | 3 |" in md and "load average not recorded" in md
