"""Every stored result's .md is what the writer makes of its .json (issue 23), and says no
``None`` where a figure belongs and no float printed to its last binary digit.

Runs no benchmark: tools/render_results.py renders from the stored files.
"""

from __future__ import annotations

import importlib.util
import json
import re
from pathlib import Path

import pytest

from mav_sat.devtools import render_results as render  # tools/render_results.py is its shim
from mav_sat.experiments.harness import provenance

ROOT = Path(__file__).resolve().parent.parent


def _tool(name: str):
    spec = importlib.util.spec_from_file_location(f"_test_tool_{name}", ROOT / "tools" / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


STORED = render.stored_results(ROOT)


def test_the_stored_results_are_found():
    names = {p.name for p in STORED}
    assert {"bench_train.json", "mission_firmware.json", "search_ceiling.json"} <= names


@pytest.mark.parametrize("path", STORED, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_each_md_is_what_the_writer_makes_of_its_json(path):
    doc, md = render.rendered(path)
    stored = json.loads(path.read_text())
    assert stored.get("summary") == doc["summary"], \
        f"{path.name}: its summary is not what its tool makes of it; run `python tools/render_results.py --write`"
    assert path.with_suffix(".md").read_text() == md, \
        f"{path.with_suffix('.md').name} differs from its .json; run `python tools/render_results.py --write`"


_NONE = re.compile(r"(?<=[\s(\[,/:=])None\b")  # a figure printed as None (not the English word that opens a sentence)
_LONG_FLOAT = re.compile(r"\d\.\d{7,}")


@pytest.mark.parametrize("path", sorted((ROOT / "results").rglob("*.md")), ids=lambda p: p.name)
def test_no_md_prints_none_or_an_unrounded_float(path):
    for i, line in enumerate(path.read_text().splitlines(), 1):
        assert not _NONE.search(line), f"{path.name}:{i} prints None where a figure belongs: {line[:120]}"
        assert not _LONG_FLOAT.search(line), f"{path.name}:{i} prints an unrounded number: {line[:120]}"


def test_table_lines_of_a_summary_render_as_a_table_not_bullets():
    doc = {"name": "x", "dirty": False, "commit": "c", "command": "python tools/x.py", "started_utc": "t",
           "wall_s": 1.0, "host": {"cores": 2, "cpus_available": 2, "load_avg_start": [0, 0, 0],
                                   "load_avg_end": [0, 0, 0]},
           "summary": ["a sentence", "", "| a | b |", "|---|---|", "| 1 | 2 |", "another"]}
    md = provenance.render_markdown(doc)
    assert "- a sentence\n\n| a | b |\n|---|---|\n| 1 | 2 |\n\n- another\n" in md


def test_a_fixed_formatter_reaches_the_stored_md(tmp_path):
    # the mission runner's summary from figures: no None, F rounded
    mf = _tool("mission_firmware")
    doc = json.loads((ROOT / "results" / "mission_firmware.json").read_text())
    doc["figures"]["runs"]["px4-sih"]["sitl_mean_f"] = 43.833333333333336
    doc["figures"]["runs"]["px4-sih"]["min_separation_m"] = None
    line = next(x for x in mf.summary_lines(doc) if x.startswith("px4-sih:"))
    assert "flight F 43.83 " in line and "min separation not measured" in line
