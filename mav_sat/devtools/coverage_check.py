"""Every module of mav_sat/ and mav_sat/sitl/ is run by the fast tier: read the coverage data that
``make coverage`` made (the fast tier under coverage.py, child processes included) and fail when
a file has no line that ran. Prints each file's line coverage, the files without any, and the total.

    make coverage                       # runs the fast tier under coverage, then this
    python tools/coverage_check.py [--data .coverage-fast] [--write-json FILE]

Exit 0 when every file with statements had at least one line run, 6 otherwise (2: no data).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from mav_sat._util.cli_options import HelpFormatter
from mav_sat.errors import ExitCode

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("mav_sat",)


def module_files(root: Path) -> list[Path]:
    """Every ``.py`` file of the packages, relative to ``root``."""
    return sorted(p.relative_to(root) for pkg in PACKAGES for p in (root / pkg).rglob("*.py")
                  if "__pycache__" not in p.parts)


def file_coverage(data_file: Path, root: Path) -> dict[str, tuple[int, int]]:
    """``{relative path: (statements, statements run)}`` for every module file."""
    import coverage

    cov = coverage.Coverage(data_file=str(data_file), config_file=str(root / "pyproject.toml"))
    cov.load()
    measured = {Path(f).resolve(): f for f in cov.get_data().measured_files()}
    out: dict[str, tuple[int, int]] = {}
    for rel in module_files(root):
        path = (root / rel).resolve()
        # analysis2 parses the file itself: statements are known for files that never ran too
        _, statements, _, missing, _ = cov.analysis2(measured.get(path, str(path)))
        out[rel.as_posix()] = (len(statements), len(statements) - len(missing))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0], formatter_class=HelpFormatter)
    ap.add_argument("--data", type=Path, default=None,
                    help="combined coverage data file (default: .coverage-fast of this repository, as make coverage "
                         "writes it)")
    ap.add_argument("--write-json", type=Path, default=None, metavar="FILE",
                    help="also write the per-file figures to this JSON file")
    ap.add_argument("--quiet", action="store_true", help="print only the files without a line run and the total")
    args = ap.parse_args(argv)
    args.data = args.data or ROOT / ".coverage-fast"
    if not args.data.exists():
        print(f"coverage_check: no coverage data at {args.data}; run `make coverage`", file=sys.stderr)
        return 2
    per_file = file_coverage(args.data, ROOT)
    never = [f for f, (n, run) in per_file.items() if n and not run]
    total = sum(n for n, _ in per_file.values())
    ran = sum(r for _, r in per_file.values())
    if not args.quiet:
        for f, (n, r) in per_file.items():
            if n:
                print(f"{f:60s} {r:5d} / {n:5d}  {100 * r / n:5.1f} %")
    for f in never:
        print(f"NOT RUN by the fast tier: {f} ({per_file[f][0]} statements)")
    print(f"fast tier: {len(per_file) - len(never)} of {len(per_file)} files had lines run; "
          f"line coverage {ran} / {total} = {100 * ran / total:.1f} %")
    if args.write_json is not None:
        args.write_json.write_text(json.dumps({"files": per_file, "never_run": never, "lines": [ran, total]}, indent=1))
    return int(ExitCode.INCOMPLETE) if never else 0

