"""The README's results table says what the stored results say (mav_sat.experiments.harness.results_table).

Reads README.md, results/*.json and the shipped policies' metadata; runs no benchmark. Every
stored result and shipped policy names a clean commit of this branch's history.
"""

from __future__ import annotations

import json
import re
import subprocess
from pathlib import Path

import pytest

from mav_sat.experiments.harness.provenance import FORMAT
from mav_sat.experiments.harness.results_table import (
    Source,
    load_source,
    measured_text,
    results_rows,
    rewrite_measured,
    source_commit,
    verdict_text,
)
from mav_sat.policy import load_policy

ROOT = Path(__file__).resolve().parent.parent
README = (ROOT / "README.md").read_text(encoding="utf-8")
#: The benchmarks whose stored result the README must cite (issue 13).
BENCHMARKS = ("bench_train", "bench_latency", "bench_sitl", "bench_sweep", "bench_optimal", "mission_check")


def test_every_row_of_the_results_table_cites_a_stored_file():
    rows = results_rows(README)
    assert len(rows) >= 10
    for row in rows:
        assert row.source is not None, f"results row {row.cells['what']!r} cites no results/ or policies/ file"
        assert (ROOT / row.source.path).is_file(), f"{row.source.path} (cited by {row.cells['what']!r}) is missing"


@pytest.mark.parametrize("row", results_rows(README), ids=lambda r: r.cells["what"][:40])
def test_the_readme_figures_are_the_stored_ones(row):
    assert row.source is not None
    want = measured_text(row.source, load_source(ROOT, row.source))
    assert row.cells["measured"] == want, (
        f"README says {row.cells['measured']!r} but {row.source.path} says {want!r}; "
        "run `python tools/readme_results.py --write`")


@pytest.mark.parametrize("row", results_rows(README), ids=lambda r: r.cells["what"][:40])
def test_the_readme_verdicts_are_the_stored_ones(row):
    """Issue 23: each row says whether its targets are met, as its file says."""
    assert row.source is not None
    want = verdict_text(row.source, load_source(ROOT, row.source))
    assert row.cells["met"] == want, (
        f"README says {row.cells['met']!r} for {row.cells['what']!r} but {row.source.path} gives {want!r}; "
        "run `python tools/readme_results.py --write`")
    targets = [t for t in row.cells["target"].split("; ") if t]
    assert len(want.split("; ")) == len(targets), f"one verdict per target of {row.cells['target']!r}"
    assert all(("(paper" in t) or ("(ours)" in t) for t in targets), \
        f"each target of {row.cells['what']!r} must say whose it is, (paper) or (ours): {row.cells['target']!r}"


_COUNT_WORDS = {"no": 0, "one": 1, "two": 2, "three": 3, "four": 4, "five": 5, "six": 6, "seven": 7, "eight": 8}


def test_the_text_under_the_table_counts_the_missed_rows_right():
    missed = sum("missed" in r.cells["met"] for r in results_rows(README))
    m = re.search(r"\b(?P<n>\w+) rows? miss(?:es)? (?:its|their|a) targets?", README)
    assert m, "the README's results section does not say how many rows miss their targets"
    assert _COUNT_WORDS.get(m.group("n").lower()) == missed, \
        f"README says {m.group(0)!r} but {missed} rows of the table are missed"


def test_a_changed_figure_is_caught_and_rewritten_back():
    row = next(r for r in results_rows(README) if r.source and r.source.name == "bench_train")
    cell = row.cells["measured"]
    digit = next(i for i, ch in enumerate(cell) if ch.isdigit())
    tampered_cell = cell[:digit] + str((int(cell[digit]) + 1) % 10) + cell[digit + 1:]
    tampered = README.replace(f"| {cell} |", f"| {tampered_cell} |", 1)
    assert tampered != README
    bad = next(r for r in results_rows(tampered) if r.source and r.source.name == "bench_train")
    assert bad.source is not None and bad.cells["measured"] != measured_text(bad.source, load_source(ROOT, bad.source))
    assert rewrite_measured(tampered, ROOT) == README


def test_an_unknown_view_is_refused():
    with pytest.raises(KeyError, match="no README view 'nope'"):
        measured_text(Source("results/bench_train.json", "nope"), {})


@pytest.mark.parametrize("name", BENCHMARKS)
def test_each_benchmark_has_a_cited_result_with_its_provenance(name):
    assert any(r.source and r.source.path == f"results/{name}.json" for r in results_rows(README)), \
        f"the README's results table does not cite results/{name}.json"
    doc = json.loads((ROOT / "results" / f"{name}.json").read_text())
    assert doc["format"] == FORMAT and doc["name"] == name
    assert doc["command"].startswith(f"python tools/{name}.py")
    assert doc["host"]["cores"] >= 1 and len(doc["host"]["load_avg_start"]) == 3
    assert (ROOT / "results" / f"{name}.md").is_file()


def _git(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True, timeout=30)


#: Stored results that must come from a clean commit of this history: every results/*.json (the
#: benchmarks', Table 1's from ``mav-sat reproduce``, ...), the scaling study's (``tools/scaling.py``,
#: whose commit is in its .md) and every shipped policy (its metadata's commit).
CLEAN_RESULTS = (*sorted(f"results/{p.name}" for p in (ROOT / "results").glob("*.json")), "results/scaling.md",
                 *sorted(p.relative_to(ROOT).as_posix() for p in (ROOT / "policies").rglob("*.npz")))
_SCALING_COMMIT = re.compile(
    r"^Command: `python tools/scaling\.py[^`]*` \(commit (?P<commit>[0-9a-f]{40}(?:\+dirty)?|unknown)\)", flags=re.M)


def test_the_clean_commit_check_covers_the_benchmarks_table1_and_the_policies():
    assert {f"results/{n}.json" for n in (*BENCHMARKS, "table1", "bench_decision_hook")} <= set(CLEAN_RESULTS)
    assert {"policies/n2_d.npz", "policies/n4_d.npz", "policies/n8_m4_d.npz"} <= set(CLEAN_RESULTS)


def _stored_commit(name: str) -> tuple[str, bool]:
    if name == "results/scaling.md":
        m = _SCALING_COMMIT.search((ROOT / name).read_text(encoding="utf-8"))
        assert m, "results/scaling.md names no commit in its Command line"
        return source_commit({"commit": m.group("commit")})
    if name.endswith(".npz"):
        return source_commit({"commit": load_policy(ROOT / name).commit})
    return source_commit(json.loads((ROOT / name).read_text()))


@pytest.mark.parametrize("name", CLEAN_RESULTS)
def test_each_stored_result_comes_from_a_clean_commit_of_this_history(name):
    sha, dirty = _stored_commit(name)
    assert not dirty, f"{name} was made on a dirty tree ({sha})"
    try:
        if _git("rev-parse", "--git-dir").returncode != 0:
            pytest.skip("not a git checkout: the commit cannot be looked up")
    except OSError:
        pytest.skip("no git")
    if _git("rev-parse", "--is-shallow-repository").stdout.strip() == "true" and \
            _git("cat-file", "-e", f"{sha}^{{commit}}").returncode != 0:
        pytest.skip("shallow clone: the measured commit is not here")
    assert _git("merge-base", "--is-ancestor", sha, "HEAD").returncode == 0, \
        f"{name} was made on {sha}, which is not in this branch's history"
