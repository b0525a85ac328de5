"""Re-render every stored result's .md from its .json, without re-running any benchmark.

    python tools/render_results.py [--write]

A stored result (``results/**/<name>.json``, format ``mav_sat.result/1``) carries the lines of its
.md (``summary``); when the tool that wrote it (its ``command``, ``python tools/<tool>.py``, or
the package module its ``main`` comes from)
defines ``summary_lines(doc)``, the lines are made again from the figures by that function, so
a fixed formatter reaches the stored files. Without ``--write``: list the files whose .md (or
summary) differs and exit 6 if any does. ``tests/test_results_render.py`` checks the same.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import json
from collections.abc import Callable
from functools import cache
from pathlib import Path
from typing import Any

from mav_sat._util.fileio import atomic_write_text
from mav_sat.errors import ExitCode
from mav_sat.experiments.harness.provenance import FORMAT, render_markdown

ROOT = Path(__file__).resolve().parents[2]


@cache
def tool_summary(tool: str) -> Callable[[dict[str, Any]], list[str]] | None:
    """``tools/<tool>.py``'s ``summary_lines`` (its own, or that of the module its ``main`` comes
    from when the tool is a shim over the package), or None when it has none (or no such tool)."""
    path = ROOT / "tools" / f"{tool}.py"
    if not path.is_file():
        return None
    spec = importlib.util.spec_from_file_location(f"_mav_sat_tool_{tool}", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    found = getattr(module, "summary_lines", None)
    main = getattr(module, "main", None)
    if found is None and main is not None and main.__module__ != module.__name__:
        found = getattr(importlib.import_module(main.__module__), "summary_lines", None)
    return found


def stored_results(root: Path = ROOT) -> list[Path]:
    """Every results/**/*.json written by mav_sat.experiments.harness.provenance."""
    out = []
    for path in sorted((root / "results").rglob("*.json")):
        doc = json.loads(path.read_text(encoding="utf-8"))
        if isinstance(doc, dict) and doc.get("format") == FORMAT:
            out.append(path)
    return out


def rendered(path: Path) -> tuple[dict[str, Any], str]:
    """The stored result with its summary made again (when its tool can) and its .md."""
    doc = json.loads(path.read_text(encoding="utf-8"))
    tool = doc["command"].split()[1].removeprefix("tools/").removesuffix(".py")
    summary = tool_summary(tool)
    if summary is not None:
        doc["summary"] = [" ".join(line.split()) for line in summary(doc)]
    return doc, render_markdown(doc)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--write", action="store_true", help="rewrite the .md files (and summaries) that differ")
    args = ap.parse_args(argv)
    differ = 0
    for path in stored_results():
        doc, md = rendered(path)
        md_path = path.with_suffix(".md")
        text = json.dumps(doc, indent=1) + "\n"
        stale = [p for p, want in ((path, text), (md_path, md))
                 if not p.is_file() or p.read_text(encoding="utf-8") != want]
        for p in stale:
            differ += 1
            rel = p.relative_to(ROOT)
            if args.write:
                atomic_write_text(p, text if p == path else md)
                print(f"rewrote {rel}")
            else:
                print(f"differs: {rel}")
    return int(ExitCode.INCOMPLETE) if differ and not args.write else 0

