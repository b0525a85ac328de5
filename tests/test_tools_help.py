"""Every tool in tools/ starts as a user starts it (``python tools/NAME.py --help``, its own
process, from the checkout): it imports, builds its options and exits 0 with its usage. A move or
rename in the package that a tool was not told about fails here, by the tool's name."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
TOOLS = sorted(p.name for p in (ROOT / "tools").glob("*.py"))


def test_there_are_tools():
    assert len(TOOLS) >= 20, TOOLS


@pytest.mark.parametrize("tool", TOOLS)
def test_help_runs(tool: str):
    res = subprocess.run([sys.executable, str(ROOT / "tools" / tool), "--help"], cwd=ROOT, capture_output=True,
                         text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    assert res.stdout.startswith("usage: "), res.stdout[:500]
    assert "Traceback" not in res.stderr, res.stderr[-3000:]


@pytest.mark.parametrize("tool", TOOLS)
def test_no_tool_edits_sys_path(tool: str):
    """A tool imports the installed package (``make`` installs the checkout, editable) like any
    other program; a ``sys.path`` edit would hide a broken install or run another tree's code."""
    source = (ROOT / "tools" / tool).read_text(encoding="utf-8")
    assert "sys.path.insert" not in source and "sys.path.append" not in source, tool


@pytest.mark.parametrize(("module", "prog"), [("mav_sat.sitl", "mav-sat-sitl"),
                                             ("mav_sat.sitl.realworld", "python -m mav_sat.sitl.realworld")])
def test_the_sitl_commands_start_as_modules(module: str, prog: str):
    """``python -m`` of both sitl commands (the mission runner starts them this way)."""
    res = subprocess.run([sys.executable, "-m", module, "--help"], cwd=ROOT, capture_output=True, text=True,
                         timeout=300)
    assert res.returncode == 0 and res.stdout.startswith("usage: " + prog), res.stderr[-3000:]
