"""The ``mav-sat`` command line itself: user errors against bugs, help text, signed values,
``--version``.

A user error (:class:`mav_sat.errors.UserError`) is one line on stderr and exit 2, with the
traceback only under ``-v``; any other exception is a bug: traceback always, exit 1.
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

import mav_sat.sitl.__main__ as sitl_main
from mav_sat import __version__
from mav_sat._util.cli_options import attach_negative_values
from mav_sat.cli import COMMANDS, main, parse_args
from mav_sat.commands.fly import config_from_args

ROOT = Path(__file__).resolve().parents[1]
POLICY = ROOT / "policies" / "n2_d.npz"


# -- user errors and bugs --------------------------------------------------------------------
def test_user_error_is_one_line_and_exit_2(capsys):
    rc = main(["evaluate", "--policy", str(POLICY), "--episodes", "0"])
    out, err = capsys.readouterr()
    assert rc == 2 and out == ""
    assert err.strip().splitlines() == ["mav-sat evaluate: error: --episodes must be >= 1, got 0"]


def test_user_error_with_verbose_shows_its_traceback_too(capsys):
    rc = main(["-v", "evaluate", "--policy", str(POLICY), "--episodes", "0"])
    _, err = capsys.readouterr()
    assert rc == 2
    assert err.startswith("Traceback (most recent call last):"), err
    assert "mav_sat.errors.UsageError: --episodes must be >= 1" in err
    assert err.strip().splitlines()[-1] == "mav-sat evaluate: error: --episodes must be >= 1, got 0"


def test_bad_episodes_file_is_a_user_error(tmp_path, capsys):
    bad = tmp_path / "episodes.json"
    bad.write_text("{not json")
    rc = main(["evaluate", "--policy", str(POLICY), "--episodes-file", str(bad)])
    _, err = capsys.readouterr()
    assert rc == 2 and len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    assert str(bad) in err


def test_bad_scenario_value_is_a_user_error(tmp_path, capsys):
    rc = main(["train", "--agents", "0", "--out", str(tmp_path / "p.npz")])
    _, err = capsys.readouterr()
    assert rc == 2 and len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    assert "n_agents" in err


@pytest.mark.parametrize(("argv", "message"), [
    (["mission", "--policy", str(POLICY), "--vehicles", "2", "--episodes", "0"], "--episodes must be >= 1, got 0"),
    (["mission", "--policy", str(POLICY), "--vehicles", "2", "--faults", "bogus=1"], "--faults: unknown key 'bogus'"),
    (["demo", "--speedup", "0"], "--speedup must be > 0, got 0.0"),
    (["fly"], "no policy: give --policy FILE"),
    (["fly", "--policy", str(POLICY), "--altitude-m", "-5"], "altitude_m must be a finite number >= 0, got -5.0"),
    (["fly", "--policy", str(POLICY), "--report-copies", "0"], "report_copies must be an integer in 1..10, got 0"),
    (["fly", "--policy", str(POLICY), "--signing-key", "/nonexistent.key"], "cannot read --signing-key"),
    (["fly", "--config", "/nonexistent.toml"], "/nonexistent.toml"),
    (["train", "--out", "policy.txt"], "--out must end in .npz"),
    (["evaluate", "--policy", str(POLICY), "--episodes-file", "e.json", "--seed", "1"],
     "give either --episodes-file or --episodes/--seed, not both"),
])
def test_bad_values_of_each_command_are_one_line_user_errors(argv, message, capsys):
    rc = main(argv)
    out, err = capsys.readouterr()
    assert rc == 2 and out == "", err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"mav-sat {argv[0]}: error: ") and message in lines[0], err


@pytest.mark.parametrize("exc", [ValueError("operands could not be broadcast"), KeyError("uav_9"),
                                 ZeroDivisionError("float division by zero")])
def test_a_bug_prints_its_traceback_and_exits_1(monkeypatch, capsys, exc):
    """A ValueError from inside the code is a bug like any other, not a user error."""
    import mav_sat.learning.training as training

    def broken(*_args, **_kwargs):
        raise exc

    monkeypatch.setattr(training, "evaluate_policy", broken)
    rc = main(["evaluate", "--policy", str(POLICY), "--episodes", "2"])
    _, err = capsys.readouterr()
    assert rc == 1
    assert err.startswith("Traceback (most recent call last):"), err
    assert "in broken" in err
    last = err.strip().splitlines()[-1]
    assert last.startswith("mav-sat evaluate: internal error (a bug, not your input") and type(exc).__name__ in last


def test_both_paths_through_the_real_command(tmp_path):
    """In its own process: a user error exits 2 in one line; an internal error (evaluation
    patched to raise a ValueError) exits 1 with its traceback."""
    res = subprocess.run([sys.executable, "-m", "mav_sat.cli", "evaluate", "--policy", str(POLICY),
                          "--episodes", "-3"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert res.returncode == 2, res.stderr
    assert res.stderr.strip().splitlines() == ["mav-sat evaluate: error: --episodes must be >= 1, got -3"]
    code = ("import sys, mav_sat.learning.training as t\n"
            "def broken(*a, **k): raise ValueError('an internal shape mismatch')\n"
            "t.evaluate_policy = broken\n"
            "from mav_sat.cli import main\n"
            f"sys.exit(main(['evaluate', '--policy', {str(POLICY)!r}, '--episodes', '2']))\n")
    res = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert res.returncode == 1, res.stderr
    assert "Traceback (most recent call last):" in res.stderr
    assert res.stderr.strip().splitlines()[-1].startswith("mav-sat evaluate: internal error")


# -- help: each default once -----------------------------------------------------------------
def help_text(argv: list[str], capsys) -> str:
    """What ``ARGV --help`` prints, with the line wrapping undone."""
    with pytest.raises(SystemExit) as info:
        if argv[0] == "mav-sat-sitl":
            sitl_main.main(["--help"])
        else:
            parse_args([*argv[1:], "--help"])
    assert info.value.code == 0
    return " ".join(capsys.readouterr().out.split())


HELPS = [["mav-sat", name] for name in COMMANDS] + [["mav-sat-sitl"]]


@pytest.mark.parametrize("argv", HELPS, ids=" ".join)
def test_help_shows_each_default_once(argv, capsys):
    text = help_text(argv, capsys)
    assert "(default: None)" not in text
    assert not re.search(r"\(default: [^()]*\) \(default:", text), text
    assert "(default: " in text


def test_help_of_generated_options_shows_the_dataclass_default(capsys):
    text = help_text(["mav-sat", "fly"], capsys)
    assert re.search(r"--altitude-m ALTITUDE_M Flight altitude above home of agent 0 \(m\).*\(default: 10\.0\)",
                     text), text
    assert "--area-origin LAT LON ALT Geodetic position" in text
    text = help_text(["mav-sat", "train"], capsys)
    assert "--checkpoint-every EPISODES" in text and "(default: 10000)" in text


# -- signed values ---------------------------------------------------------------------------
FIELD = "-35.3634863,149.1649546,584"  # ArduPilot's default home, a southern-hemisphere field


@pytest.mark.parametrize("argv", [
    ["--area-origin", FIELD],
    [f"--area-origin={FIELD}"],
    ["--area-origin", "-35.3634863", "149.1649546", "584"],
])
def test_fly_area_origin_takes_negative_coordinates(argv):
    args = parse_args(["fly", "--policy", str(POLICY), *argv])
    assert args.area_origin == "-35.3634863,149.1649546,584.0"
    assert config_from_args(args).area_origin == "-35.3634863,149.1649546,584.0"


@pytest.mark.parametrize("argv", [
    ["--area-origin", FIELD],
    ["--area-origin", "-35.3634863", "149.1649546", "584"],
])
def test_sitl_area_origin_takes_negative_coordinates(argv):
    parser = sitl_main.build_parser()
    args = parser.parse_args(attach_negative_values(argv))
    assert args.area_origin == "-35.3634863,149.1649546,584.0"
    assert sitl_main.config_from_args(args).area_origin == args.area_origin


@pytest.mark.parametrize("value", ["-35.36,149.16", "-35.36 149.16", "a,b,c", "-35.36,149.16,584,1", "nan,1,2"])
def test_area_origin_refuses_anything_but_three_finite_numbers(value, capsys):
    with pytest.raises(SystemExit) as info:
        parse_args(["fly", "--area-origin", *value.split(" ")])
    assert info.value.code == 2
    assert "--area-origin: expected three numbers LAT LON ALT" in capsys.readouterr().err


def test_area_origin_out_of_range_is_a_user_error(capsys):
    rc = main(["fly", "--policy", str(POLICY), "--area-origin", "-95", "149", "584"])
    _, err = capsys.readouterr()
    assert rc == 2 and len(err.strip().splitlines()) == 1, err
    assert "invalid controller configuration" in err and "lat_deg must be within" in err


@pytest.mark.parametrize(("argv", "dest", "value"), [
    (["train", "--out", "p.npz", "--q-init", "-1e-3"], "q_init", -1e-3),
    (["train", "--out", "p.npz", "--q-init", "-0.5"], "q_init", -0.5),
    (["train", "--out", "p.npz", "--seed", "-7"], "seed", -7),
    (["train", "--out", "p.npz", "--hash-seed=-2"], "hash_seed", -2),
    (["fly", "--alt-min-m", "-2.5e1"], "alt_min_m", -25.0),
    (["evaluate", "--policy", "p.npz", "--seed", "-1"], "seed", -1),
])
def test_every_signed_option_takes_a_negative_value(argv, dest, value):
    assert getattr(parse_args(argv), dest) == value


def test_negative_values_are_joined_only_after_long_options():
    assert attach_negative_values(["fly", "--area-origin", FIELD, "-v"]) == ["fly", f"--area-origin={FIELD}", "-v"]
    assert attach_negative_values(["--seed", "-5", "--q-init", "-1e-3"]) == ["--seed", "-5", "--q-init=-1e-3"]
    assert attach_negative_values(["--x=1", "-1e-3"]) == ["--x=1", "-1e-3"]  # value already given
    assert attach_negative_values(["--", "--x", "-1e-3"]) == ["--", "--x", "-1e-3"]
    assert attach_negative_values(["--x", "-v"]) == ["--x", "-v"]  # an option stays an option


def test_sitl_command_line_takes_a_southern_field(tmp_path):
    """``mav-sat-sitl --area-origin -35.36,149.16,584`` parses (no "expected one argument"): the
    run gets as far as the check of ``--vehicles 0``."""
    res = subprocess.run([sys.executable, "-m", "mav_sat.sitl", "--area-origin", FIELD, "--vehicles", "0"],
                         cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert "expected" not in res.stderr, res.stderr
    assert res.returncode == 2 and "--vehicles" in res.stderr, res.stderr


def test_a_command_builds_only_its_own_options():
    """``mav-sat evaluate`` never imports the controller (``fly``'s options): each process of
    the bad-file corpus would otherwise pay for filterpy and scipy."""
    code = ("import sys\n"
            "from mav_sat.cli import parse_args\n"
            "args = parse_args(['-v', 'evaluate', '--policy', 'p.npz', '--seed', '-1'])\n"
            "assert args.command == 'evaluate' and args.seed == -1 and args.verbose == 1, args\n"
            "heavy = ('mav_sat.onboard', 'filterpy', 'scipy.stats', 'scipy.optimize')\n"
            "heavy = sorted(m for m in sys.modules if m.startswith(heavy))\n"
            "assert not heavy, heavy\n")
    res = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr


# -- version ---------------------------------------------------------------------------------
def test_version(capsys):
    with pytest.raises(SystemExit) as info:
        main(["--version"])
    assert info.value.code == 0
    assert capsys.readouterr().out.strip() == f"mav-sat {__version__}"


def test_version_of_the_real_command():
    res = subprocess.run([sys.executable, "-m", "mav_sat.cli", "--version"], cwd=ROOT,
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0 and res.stdout.strip() == f"mav-sat {__version__}", res.stderr
