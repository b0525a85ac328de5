"""Stored benchmark results (mav_sat.experiments.harness.provenance): a dirty tree is refused or loudly
marked, outputs under results/ do not make a tree dirty, the files carry command, commit and load."""

from __future__ import annotations

import argparse
import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

from mav_sat.experiments.harness import provenance
from mav_sat.experiments.harness.provenance import DirtyTreeError, start, start_cli, tree_state, write_result


def _git(root: Path, *args: str) -> str:
    env = {**os.environ, "GIT_AUTHOR_NAME": "t", "GIT_AUTHOR_EMAIL": "t@example.org",
           "GIT_COMMITTER_NAME": "t", "GIT_COMMITTER_EMAIL": "t@example.org"}
    return subprocess.run(["git", *args], cwd=root, env=env, capture_output=True, text=True, check=True,
                          timeout=30).stdout.strip()


@pytest.fixture
def repo(tmp_path: Path) -> Path:
    root = tmp_path / "tree"
    (root / "pkg").mkdir(parents=True)
    (root / "results").mkdir()
    (root / "pkg" / "code.py").write_text("x = 1\n")
    (root / "results" / "old.json").write_text("{}\n")
    _git(root, "init", "-q")
    _git(root, "add", ".")
    _git(root, "commit", "-q", "-m", "first")
    return root


def test_a_clean_tree_gives_its_commit(repo: Path):
    st = tree_state(repo)
    assert st.commit == _git(repo, "rev-parse", "HEAD") and len(st.commit) == 40
    assert st.dirty_paths == () and not st.dirty


def test_a_changed_or_untracked_source_file_makes_the_tree_dirty(repo: Path):
    (repo / "pkg" / "code.py").write_text("x = 2\n")
    assert tree_state(repo).dirty_paths == ("pkg/code.py",)
    _git(repo, "checkout", "--", "pkg/code.py")
    (repo / "pkg" / "new.py").write_text("y = 1\n")  # an untracked module can change what runs
    assert tree_state(repo).dirty_paths == ("pkg/new.py",)


def test_outputs_under_results_do_not_make_the_tree_dirty(repo: Path):
    (repo / "results" / "old.json").write_text('{"new": 1}\n')
    (repo / "results" / "bench_x.json").write_text("{}\n")
    assert not tree_state(repo).dirty


def test_not_a_checkout_counts_as_dirty(tmp_path: Path):
    st = tree_state(tmp_path)
    assert st.commit == "unknown" and st.dirty
    with pytest.raises(DirtyTreeError, match="not a git checkout"):
        start("bench_x", [], root=tmp_path)


def test_a_dirty_tree_is_refused_unless_allowed_and_then_marked(repo: Path, tmp_path: Path):
    (repo / "pkg" / "code.py").write_text("x = 3\n")
    with pytest.raises(DirtyTreeError, match=r"pkg/code\.py.*--allow-dirty"):
        start("bench_x", ["--n", "3"], root=repo)
    run = start("bench_x", ["--n", "3"], allow_dirty=True, script="python tools/bench_x.py", root=repo)
    out = tmp_path / "out"
    path = write_result(run, {"rate": np.float64(2.5), "per": np.array([1, 2])}, ["rate 2.5 per s"], out,
                        {"n": 3})
    doc = json.loads(path.read_text())
    assert doc["dirty"] is True and doc["dirty_paths"] == ["pkg/code.py"]
    assert doc["command"] == "python tools/bench_x.py --n 3"
    assert doc["figures"] == {"rate": 2.5, "per": [1, 2]} and doc["config"] == {"n": 3}
    md = (out / "bench_x.md").read_text()
    assert md.startswith("**DIRTY TREE") and "rate 2.5 per s" in md


def test_a_clean_result_carries_commit_host_and_load(repo: Path, tmp_path: Path):
    run = start("bench_y", [], script="python tools/bench_y.py", root=repo)
    path = write_result(run, {"ratio": 3.0, "bad": float("nan")}, ["ratio 3.0"], tmp_path)
    doc = json.loads(path.read_text())
    assert doc["format"] == provenance.FORMAT and doc["name"] == "bench_y"
    assert doc["commit"] == _git(repo, "rev-parse", "HEAD") and doc["dirty"] is False
    assert doc["host"]["cores"] == os.cpu_count() and len(doc["host"]["load_avg_start"]) == 3
    assert doc["figures"] == {"ratio": 3.0, "bad": None}  # JSON has no NaN
    md = (tmp_path / "bench_y.md").read_text()
    assert "DIRTY" not in md and doc["commit"] in md


def test_the_cli_refusal_is_one_line_and_exit_2(capsys, repo: Path):
    (repo / "pkg" / "code.py").write_text("x = 4\n")
    with pytest.raises(SystemExit) as exc:
        start_cli("bench_z", argparse.Namespace(allow_dirty=False), [], root=repo)
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: bench_z: refusing") and "\n" not in err
