"""The README's results table from the stored results: print each row's "measured" cell, or
rewrite them in README.md (``--write``). ``tests/test_readme_results.py`` checks the same.

    python tools/readme_results.py [--write]
"""

from __future__ import annotations

import argparse
from pathlib import Path

from mav_sat._util.cli_options import HelpFormatter
from mav_sat._util.fileio import atomic_write_text
from mav_sat.experiments.harness.results_table import load_source, measured_text, results_rows, rewrite_measured

ROOT = Path(__file__).resolve().parents[2]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0], formatter_class=HelpFormatter)
    ap.add_argument("--write", action="store_true", help="rewrite the measured cells in README.md")
    args = ap.parse_args(argv)
    readme = ROOT / "README.md"
    text = readme.read_text(encoding="utf-8")
    if args.write:
        atomic_write_text(readme, rewrite_measured(text, ROOT))
        print(f"rewrote the measured cells of {readme}")
        return 0
    for row in results_rows(text):
        if row.source is not None:
            want = measured_text(row.source, load_source(ROOT, row.source))
            same = "same" if want == row.cells.get("measured") else "DIFFERS"
            print(f"{row.source.path} [{row.source.view}] ({same}): {want}")
    return 0

