"""The code version in sweep tasks: a result made by other code runs again, never reused."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from mav_sat.experiments.harness.sweep import LocalBackend, Task, TaskOutput, codeversion, result_path, run_tasks
from mav_sat.experiments.harness.sweep.grid import Grid, p1_task, train_task


def cube(payload: dict[str, Any]) -> TaskOutput:
    return TaskOutput(metrics={"value": payload["value"] ** 3})


def test_changed_code_version_reruns_and_unchanged_resumes(tmp_path: Path) -> None:
    first = run_tasks([Task("a", cube, {"value": 2}, code_version="v1")], tmp_path, LocalBackend(1),
                      progress=False)
    assert first.ran == ["a"]
    stored = json.loads(result_path(tmp_path, "a").read_text())
    assert stored["code_version"] == "v1"
    same = run_tasks([Task("a", cube, {"value": 2}, code_version="v1")], tmp_path, LocalBackend(1),
                     progress=False)
    assert same.ran == [] and same.skipped == ["a"]
    changed = run_tasks([Task("a", cube, {"value": 2}, code_version="v2")], tmp_path, LocalBackend(1),
                        progress=False)
    assert changed.ran == ["a"] and changed.skipped == []
    assert json.loads(result_path(tmp_path, "a").read_text())["code_version"] == "v2"


def test_result_without_code_version_is_not_reused(tmp_path: Path) -> None:
    """Results stored before the code version existed name no code: they run again."""
    run_tasks([Task("a", cube, {"value": 2})], tmp_path, LocalBackend(1), progress=False)
    rec = json.loads(result_path(tmp_path, "a").read_text())
    del rec["code_version"]
    result_path(tmp_path, "a").write_text(json.dumps(rec))
    rep = run_tasks([Task("a", cube, {"value": 2}, code_version=codeversion.code_version(cube))], tmp_path,
                    LocalBackend(1), progress=False)
    assert rep.ran == ["a"]


def test_source_hash_follows_the_bytes_of_the_files(tmp_path: Path) -> None:
    f = tmp_path / "mod.py"
    f.write_text("X = 1\n")
    h1 = codeversion.source_hash([f])
    assert codeversion.source_hash([f]) == h1
    f.write_text("X = 2\n")
    assert codeversion.source_hash([f]) != h1


def test_code_version_covers_the_result_sources_and_the_task_file() -> None:
    files = codeversion.source_files()
    names = {p.relative_to(Path(codeversion.__file__).resolve().parents[4]).as_posix() for p in files}
    assert {"mav_sat/policy.py", "mav_sat/learning/qlearning.py", "mav_sat/learning/training.py",
            "mav_sat/optimal/dp.py"} <= names
    assert not any(n.startswith("mav_sat/onboard/") for n in names)
    v = codeversion.code_version(train_task)
    assert v.startswith("mav_sat ") and "numba " in v and "src " in v
    assert v != codeversion.code_version(cube)  # the task function's own file is part of it
    assert codeversion.code_version(p1_task) == v  # same file, same sources


def test_grid_tasks_carry_the_code_version() -> None:
    g = Grid(agents=(2,), rewards=("D",), runs=1, episodes=10, final_eval_episodes=5)
    tasks = g.train_tasks() + g.p1_tasks()
    assert {t.code_version for t in tasks} == {codeversion.code_version(train_task)}
