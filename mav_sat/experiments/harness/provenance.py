"""Stored benchmark results: the figures, and where they came from.

Every benchmark under ``tools/`` calls :func:`start` before it measures and
:func:`write_result` after, which writes ``results/<name>.json`` and a short
``results/<name>.md`` (both atomically, :mod:`mav_sat._util.fileio`). The provenance block
says what a reader needs to judge the figures:

* ``command``: the exact command line; ``source_tree``: where ``mav_sat`` was imported from;
* ``commit``: the commit of the source tree the code was imported from (the tree of the
  ``mav_sat`` package that ran, not the current directory), and ``dirty``: whether that tree
  had uncommitted changes. :func:`start` refuses a dirty tree unless ``allow_dirty``; a result
  made anyway says ``"dirty": true``, lists the changed paths and its .md starts with a
  warning. Changes under ``results/`` and ``runs/`` do not count (they are outputs, and one
  benchmark's output must not stop the next one); untracked files elsewhere do (an untracked
  module can change what runs);
* ``host``: core count, the CPUs this process may use, and the 1/5/15-minute load averages at
  start and end (``os.getloadavg``), so a slow figure from a busy host can be recognised;
* ``started_utc`` and ``wall_s`` of the whole benchmark;
* ``summary``: the .md's lines, so that the .md is made from the .json alone
  (:func:`render_markdown`; ``python tools/render_results.py`` re-renders every stored result).

Never imports MAVLink code or the learning kernel: a result file is plain JSON data.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import shlex
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import mav_sat
from mav_sat._util.fileio import atomic_write_text
from mav_sat.errors import UserError

__all__ = ["DirtyTreeError", "TreeState", "BenchmarkRun", "tree_state", "start", "start_cli", "write_result",
           "add_result_options", "render_markdown", "REPO_ROOT", "RESULTS_DIR", "OUTPUT_DIRS"]

#: The source tree the running ``mav_sat`` package was imported from.
REPO_ROOT = Path(mav_sat.__file__).resolve().parent.parent
#: Where results go by default.
RESULTS_DIR = REPO_ROOT / "results"
#: Top-level directories whose changes do not make a tree dirty: outputs, not code.
OUTPUT_DIRS = ("results", "runs")
#: Schema of the result files.
FORMAT = "mav_sat.result/1"


class DirtyTreeError(UserError, RuntimeError):
    """The source tree has uncommitted changes (or is no git checkout) and dirt was not allowed
    (a :class:`~mav_sat.errors.UserError`: ``mav-sat`` prints it as one line and exits 2)."""


@dataclass(frozen=True)
class TreeState:
    """Attributes:
        commit: full sha of ``HEAD``, or ``"unknown"`` outside a git checkout.
        dirty_paths: paths (relative to the tree) with uncommitted changes, outputs excluded.
    """

    commit: str
    dirty_paths: tuple[str, ...]

    @property
    def dirty(self) -> bool:
        return bool(self.dirty_paths) or self.commit == "unknown"


def tree_state(root: Path = REPO_ROOT) -> TreeState:
    """The commit of ``root`` and its changed paths (tracked or untracked, outputs excluded)."""
    try:
        sha = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True,
                             timeout=10, check=True).stdout.strip()
        excludes = [f":(exclude){d}" for d in OUTPUT_DIRS]
        status = subprocess.run(["git", "status", "--porcelain=v1", "-z", "--untracked-files=all", "--", ".",
                                 *excludes], cwd=root, capture_output=True, text=True, timeout=30,
                                check=True).stdout
    except (OSError, subprocess.SubprocessError):
        return TreeState("unknown", ())
    paths = []
    entries = iter(status.split("\0"))
    for entry in entries:
        if not entry:
            continue
        code, path = entry[:2], entry[3:]
        if code[0] in "RC":  # a rename or copy: the source path follows as its own entry
            next(entries, None)
        paths.append(path)
    return TreeState(sha, tuple(sorted(paths)))


@dataclass
class BenchmarkRun:
    """One benchmark run between :func:`start` and :func:`write_result`."""

    name: str
    command: str
    tree: TreeState
    started_utc: str
    load_start: tuple[float, float, float]
    start_wall_s: float = field(default_factory=time.perf_counter)


def start(name: str, argv: Sequence[str] | None = None, *, allow_dirty: bool = False,
          script: str | None = None, root: Path = REPO_ROOT) -> BenchmarkRun:
    """Check the tree and note the command, the time and the host's load before measuring.

    Args:
        name: the result's name: files ``<name>.json`` and ``<name>.md``.
        argv: the benchmark's arguments (default ``sys.argv[1:]``).
        allow_dirty: measure on a dirty tree; the result is marked dirty.
        script: how the benchmark is invoked (default ``python <sys.argv[0] relative to root>``).
        root: the source tree to check.

    Raises:
        DirtyTreeError: the tree is dirty (or no git checkout) and ``allow_dirty`` is false.
    """
    tree = tree_state(root)
    if tree.dirty and not allow_dirty:
        what = ("it is not a git checkout" if tree.commit == "unknown" else
                f"{len(tree.dirty_paths)} changed path(s): {', '.join(tree.dirty_paths[:5])}"
                + (", ..." if len(tree.dirty_paths) > 5 else ""))
        raise DirtyTreeError(f"{name}: refusing to measure on {root}: {what}; commit first, or pass "
                             "--allow-dirty to store a result marked dirty")
    if script is None:
        prog = Path(sys.argv[0]).resolve()
        script = f"python {prog.relative_to(root) if prog.is_relative_to(root) else prog}"
    args = list(sys.argv[1:] if argv is None else argv)
    return BenchmarkRun(name=name, command=" ".join([script, shlex.join(args)]).strip(), tree=tree,
                        started_utc=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                        load_start=os.getloadavg())


def start_cli(name: str, args: argparse.Namespace, argv: Sequence[str] | None = None,
              root: Path = REPO_ROOT) -> BenchmarkRun:
    """:func:`start` for a benchmark's ``main``: ``args.allow_dirty`` from
    :func:`add_result_options`; a refusal exits with its one-line message (status 2)."""
    try:
        return start(name, argv, allow_dirty=args.allow_dirty, root=root)
    except DirtyTreeError as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None


def _clean(value: Any) -> Any:
    """JSON-safe: tuples to lists, numpy scalars to Python numbers, non-finite floats to None."""
    if isinstance(value, Mapping):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    if hasattr(value, "tolist"):  # numpy arrays and scalars
        return _clean(value.tolist())
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def write_result(run: BenchmarkRun, figures: Mapping[str, Any], summary: Sequence[str],
                 results_dir: Path = RESULTS_DIR, config: Mapping[str, Any] | None = None) -> Path:
    """Write ``<results_dir>/<name>.json`` and ``<name>.md``; returns the .json path.

    Args:
        run: from :func:`start`.
        figures: the measured figures (JSON-able; numpy values are converted).
        summary: lines of the .md's figures section, each a sentence with its numbers (a line
            starting with ``|`` is a row of a markdown table and is kept as it is).
        results_dir: where the files go.
        config: the benchmark's parameters.
    """
    load_end = os.getloadavg()
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    doc = {
        "format": FORMAT,
        "name": run.name,
        "command": run.command,
        "source_tree": str(REPO_ROOT),
        "commit": run.tree.commit,
        "dirty": run.tree.dirty,
        "dirty_paths": list(run.tree.dirty_paths),
        "started_utc": run.started_utc,
        "wall_s": round(time.perf_counter() - run.start_wall_s, 3),
        "host": {"cores": os.cpu_count(), "cpus_available": cpus,
                 "load_avg_start": [round(x, 2) for x in run.load_start],
                 "load_avg_end": [round(x, 2) for x in load_end],
                 "python": platform.python_version(), "machine": platform.machine()},
        "config": _clean(dict(config or {})),
        "figures": _clean(dict(figures)),
        "summary": [" ".join(line.split()) for line in summary],
    }
    results_dir = Path(results_dir)
    path = results_dir / f"{run.name}.json"
    atomic_write_text(path, json.dumps(doc, indent=1) + "\n")
    atomic_write_text(results_dir / f"{run.name}.md", render_markdown(doc))
    return path


def _summary_block(summary: Sequence[str]) -> list[str]:
    """Sentences as bullets; runs of ``|`` lines as a table, with a blank line around it; empty
    lines are dropped (the table's blank lines separate it)."""
    out: list[str] = []
    for line in filter(None, summary):
        is_row = line.startswith("|")
        was_row = bool(out) and out[-1].startswith("|")
        if out and is_row != was_row:
            out.append("")
        out.append(line if is_row else f"- {line}")
    return out


def render_markdown(doc: Mapping[str, Any]) -> str:
    """The short .md of a stored result, made from its JSON alone (``doc["summary"]`` and the
    provenance block)."""
    host = doc["host"]
    lines = []
    if doc["dirty"]:
        changed = ", ".join(doc["dirty_paths"]) or "a tree git does not know"
        lines += [f"**DIRTY TREE: measured on uncommitted changes ({changed}); this result is not "
                  f"reproducible from commit {doc['commit']}.**", ""]
    lines += [f"# {doc['name']}", "", *_summary_block(doc["summary"]), "",
              f"Command: `{doc['command']}`  ",
              f"Commit: {doc['commit']}{' (dirty)' if doc['dirty'] else ''}  ",
              f"Started {doc['started_utc']}, {doc['wall_s']:.1f} s wall; {host['cores']} cores "
              f"({host['cpus_available']} available), load average (1/5/15 min) "
              f"{'/'.join(f'{x:.2f}' for x in host['load_avg_start'])} at start, "
              f"{'/'.join(f'{x:.2f}' for x in host['load_avg_end'])} at end.  ",
              f"Figures and parameters: [{doc['name']}.json]({doc['name']}.json)", ""]
    return "\n".join(lines)


def add_result_options(parser: Any) -> None:
    """``--results DIR`` and ``--allow-dirty``, the same for every benchmark."""
    parser.add_argument("--results", type=Path, default=RESULTS_DIR,
                        help="directory for <name>.json and <name>.md (default: the tree's results/)")
    parser.add_argument("--allow-dirty", action="store_true",
                        help="measure on a tree with uncommitted changes; the result is marked dirty")
