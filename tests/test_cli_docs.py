"""Every command line of the project, checked against the code and against each other.

docs/cli.md is what tools/cli_docs.py generates from the parsers (so it cannot drift); every
tool answers ``--help`` with exit 0; every option has a help text that reads alone, without
reStructuredText markup, with its default shown once (none on a required option) and its
choices listed; and one option name means one thing across every command and tool.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import re
import runpy
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

import pytest

from mav_sat.devtools import cli_docs as cli_docs_module

ROOT = Path(__file__).resolve().parent.parent
cli_docs = vars(cli_docs_module)  # tools/cli_docs.py is its shim
TOOLS = cli_docs["tool_paths"]()

#: Options whose values are a fixed set wherever they appear: their help must list them.
CHOICE_OPTIONS = ("--failsafe", "--backend", "--flavour", "--start", "--on-recovery", "--reward", "--method",
                  "--target-entry", "--apm-streams", "--persona", "--firmware", "--executor", "--solver",
                  "--pattern")
#: Names that are knowingly not one signature everywhere, and why.
ALLOWED = {
    "--only": "each tool's --only picks among that tool's own runs",
    "--reward": "train takes one reward, sweep a comma-separated list of them",
}


@pytest.fixture(scope="module")
def programs():
    return cli_docs["programs"]()


def _options(programs):
    """(program, option string, action) for every option of every program (help excluded)."""
    for prog in programs:
        for action in prog.parser._actions:
            if isinstance(action, (argparse._HelpAction, argparse._VersionAction, argparse._SubParsersAction)):
                continue
            for opt in action.option_strings:
                yield prog.name, opt, action


def _kind(action: argparse.Action) -> str:
    """flag or value (a repeatable option takes values too: --swarm once in fly, repeated in start)."""
    return "flag" if action.nargs == 0 else "value"


def _help(prog, action: argparse.Action) -> str:
    """The option's help as --help prints it (defaults expanded, markup gone), on one line."""
    fmt = prog.parser._get_formatter()
    return " ".join(fmt._expand_help(action).split()) if action.help else ""


def test_docs_cli_md_is_current(programs):
    want = cli_docs["render"](programs)
    have = (ROOT / "docs" / "cli.md").read_text(encoding="utf-8")
    assert have == want, "docs/cli.md is stale: run python tools/cli_docs.py --write"
    assert str(ROOT) not in want, "a help text shows this machine's absolute path: show it relative to the repository"


def test_docs_cli_md_lists_every_command_and_tool(programs):
    from mav_sat.cli import COMMANDS

    names = {p.name for p in programs}
    assert {f"mav-sat {c}" for c in COMMANDS} <= names
    assert {f"python tools/{p.name}" for p in TOOLS} <= names
    assert {"python -m mav_sat.sitl", "python -m mav_sat.sitl.realworld"} <= names


@pytest.mark.parametrize("tool", TOOLS, ids=lambda p: p.name)
def test_every_tool_answers_help_with_exit_0(tool, monkeypatch):
    module = runpy.run_path(str(tool), run_name=f"help_of_{tool.stem}")
    monkeypatch.setattr(sys, "argv", [str(tool), "--help"])  # a main() that reads sys.argv
    out = io.StringIO()
    with contextlib.redirect_stdout(out), pytest.raises(SystemExit) as exc:
        main = module["main"]
        main(["--help"]) if main.__code__.co_argcount else main()
    assert exc.value.code == 0, out.getvalue()
    assert out.getvalue().startswith("usage:")


@pytest.mark.parametrize("tool", TOOLS, ids=lambda p: p.name)
def test_every_tool_answers_help_as_a_script(tool):  # 0.5-2 s each
    res = subprocess.run([sys.executable, str(tool), "--help"], cwd=ROOT, capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 0 and res.stdout.startswith("usage:"), res.stderr[-2000:]


def test_every_option_has_a_help_that_reads_alone(programs):
    bad = []
    for prog in programs:
        for action in prog.parser._actions:
            if not action.option_strings or isinstance(action, (argparse._HelpAction, argparse._VersionAction)):
                continue
            name, text = "/".join(action.option_strings), _help(prog, action)
            why = []
            if not text:
                why.append("no help")
            if re.search(r"``|:(class|func|mod|meth|attr|data):`", text):
                why.append("reStructuredText markup")
            if text.startswith("...") or text.endswith("..."):
                why.append("a fragment that needs its neighbour")
            if "(default: '')" in text or "(default: None)" in text:
                why.append("an empty default shown")
            if text.count("(default") > 1 or ("(default:" in text and re.search(r"by default|\(default\)", text)):
                why.append("the default shown twice")
            if action.required and "(default:" in text:
                why.append("a default on a required option")
            if why:
                bad.append(f"{prog.name} {name}: {', '.join(why)}: {text!r}")
    assert not bad, "\n".join(bad)


def test_options_of_a_fixed_set_list_their_choices(programs):
    bad = [f"{p} {opt}" for p, opt, action in _options(programs)
           if opt in CHOICE_OPTIONS and not action.choices and not (p == "mav-sat sweep" and opt == "--reward")]
    assert not bad, f"options without their choices: {bad}"


def test_a_unit_in_the_help_is_in_the_name(programs):
    units = {"s": r"\s\((?:wall )?s\)", "m": r"\s\(m\)"}
    bad = []
    for prog, opt, action in _options(programs):
        text = _help(next(p for p in programs if p.name == prog), action)
        for unit, pattern in units.items():
            if _kind(action) != "flag" and re.search(pattern, text) and not re.search(rf"-{unit}(-|$)", opt):
                bad.append(f"{prog} {opt} ({unit}): {text[:90]!r}")
    assert not bad, "\n".join(bad)


def test_one_option_name_means_one_thing_everywhere(programs):
    """Same name -> same kind (flag or value) and the same set of values where there is one (a
    command may take only part of it: each set a subset of the largest), except the explained ALLOWED."""
    seen = defaultdict(list)
    for prog, opt, action in _options(programs):
        seen[opt].append((prog, _kind(action), tuple(action.choices) if action.choices else None))
    bad = []
    for opt, uses in sorted(seen.items()):
        if opt in ALLOWED or len(uses) < 2:
            continue
        kinds = {k for _, k, _ in uses}
        if len(kinds) > 1:
            bad.append(f"{opt}: {kinds} in {[(p, k) for p, k, _ in uses]}")
        sets = [(p, set(c) if c else None) for p, _, c in uses]
        free = [p for p, c in sets if c is None]
        if free and len(free) < len(sets):
            bad.append(f"{opt}: any value in {free}, a fixed set in {[p for p, c in sets if c is not None]}")
        elif not free:
            largest = max((c for _, c in sets), key=len)
            bad += [f"{opt}: {p} {sorted(c)} is not part of {sorted(largest)}" for p, c in sets if not c <= largest]
    assert not bad, "one name, two meanings:\n" + "\n".join(bad)


def test_the_issue_23_names(programs):
    """--autopilot is a connection string everywhere; the persona / firmware have their own names;
    one speed-up name; units in the names."""
    opts = defaultdict(list)
    for prog, opt, action in _options(programs):
        opts[opt].append((prog, action))
    assert all(not a.choices for _, a in opts["--autopilot"]), "--autopilot is a connection string, not a choice"
    for gone in ("--speed-factor", "--stack", "--sysid", "--altitude", "--timeout", "--resend", "--connect",
                 "--time-limit", "--p1-time-limit", "--homes"):
        assert gone not in opts, f"{gone} is still an option of {[p for p, _ in opts[gone]]}"
    assert {p for p, _ in opts["--persona"]} >= {"python -m mav_sat.sitl"}
    assert {p for p, _ in opts["--firmware"]} >= {"mav-sat mission", "python -m mav_sat.sitl.realworld"}
    assert {p for p, a in opts["--source-system"]} == {"mav-sat start", "mav-sat signing-setup"}
    assert len({a.default for _, a in opts["--source-system"]}) == 1, "one default for our own system id"
    assert "--rerun-connect" in opts and "--connect-timeout-s" in opts


def test_demo_help_shows_no_absolute_path(capsys):
    from mav_sat.cli import main

    with pytest.raises(SystemExit):
        main(["demo", "--help"])
    out = capsys.readouterr().out
    assert str(ROOT) not in out and "policies/n4_d.npz" in out
