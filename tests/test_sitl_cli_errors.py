"""``python -m mav_sat.sitl`` (``mav-sat-sitl``): a user error is one line and exit 2; a bug is a traceback and exit 1.

The same rule as ``mav-sat`` (tests/test_cli.py): errors a user can fix have their own types
(:mod:`mav_sat.errors`), and a ``ValueError`` raised by the code itself is a bug, not a user error.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

import mav_sat.sitl.__main__ as sitl_main

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.parametrize("argv, message", [
    (["--vehicles", "0"], "--vehicles must be in 1..250, got 0"),
    (["--fault", "radio:loss=1"], "--fault kind must be one of"),
    (["--area-origin", "91,0,0"], "--area-origin"),
    (["--dt-s", "0"], "dt_s"),  # the scenario's own check
    (["--physics-dt-s", "0.03"], "--physics-dt-s 0.03 must divide the scenario's dt_s"),  # checked in Sitl()
    (["--episodes", "3", "--episodes-file", "x.json"], "give either --episodes-file or --episodes/--seed"),
    (["--episodes-file", "/nonexistent/e.json"], "cannot read"),
    (["--truth", "/nonexistent/dir/truth.jsonl"], "No such file or directory"),
    (["--signing-key", "/nonexistent/key"], "cannot read --signing-key"),
])
def test_a_user_error_is_one_line_and_exit_2(argv, message, capsys):
    assert sitl_main.main(argv) == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("mav-sat-sitl: error: ") and message in lines[0], err


def test_a_user_error_with_verbose_shows_its_traceback_too(capsys):
    assert sitl_main.main(["-v", "--vehicles", "0"]) == 2
    err = capsys.readouterr().err
    assert "Traceback (most recent call last):" in err and "ConfigError" in err
    assert err.strip().splitlines()[-1] == "mav-sat-sitl: error: --vehicles must be in 1..250, got 0"


@pytest.mark.parametrize("exc", [ValueError("operands could not be broadcast"), KeyError("uav_9")])
def test_a_bug_prints_its_traceback_and_exits_1(monkeypatch, capsys, exc):
    """A ValueError from inside the code (here: the episode sampler) is a bug like any other."""
    def broken(*_args, **_kwargs):
        raise exc

    monkeypatch.setattr(sitl_main, "sample_episodes", broken)
    assert sitl_main.main(["--vehicles", "1"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("Traceback (most recent call last):") and "in broken" in err, err
    last = err.strip().splitlines()[-1]
    assert last.startswith("mav-sat-sitl: internal error (a bug, not your input") and type(exc).__name__ in last


def test_both_paths_through_the_real_command():
    """In its own process: a user error exits 2 in one line, no traceback; an internal
    ValueError (the sampler patched to raise one) exits 1 with its traceback."""
    res = subprocess.run([sys.executable, "-m", "mav_sat.sitl", "--vehicles", "0"], cwd=ROOT, capture_output=True,
                         text=True, timeout=300)
    assert res.returncode == 2, res.stderr
    assert res.stderr.strip().splitlines() == ["mav-sat-sitl: error: --vehicles must be in 1..250, got 0"]
    code = ("import sys, mav_sat.sitl.__main__ as m\n"
            "def broken(*a, **k): raise ValueError('an internal shape mismatch')\n"
            "m.sample_episodes = broken\n"
            "sys.exit(m.main(['--vehicles', '1']))\n")
    res = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert res.returncode == 1, res.stderr
    assert "Traceback (most recent call last):" in res.stderr
    assert res.stderr.strip().splitlines()[-1] == ("mav-sat-sitl: internal error (a bug, not your input; please "
                                                   "report it with the traceback above): ValueError: an internal "
                                                   "shape mismatch")


def test_a_valid_run_still_exits_0(capsys):
    from mav_sat.sitl.testing import port_block

    code = sitl_main.main([*port_block().args(), "--vehicles", "1", "--speedup", "max", "--duration-s", "1",
                           "--json"])
    assert code == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["end_reason"] == "duration reached"
