"""The ``mav-sat`` command: a thin dispatcher over ``mav_sat.commands``.

``main(argv)`` is importable and returns an exit code, so tests call it in-process.
Errors a user can fix (bad arguments, bad files) print one clear line and exit 2; nothing
is half-written when they happen.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from collections.abc import Sequence

#: Sub-commands, in help order; each names its module in ``mav_sat.commands``.
COMMANDS: tuple[str, ...] = (
    "train",
    "evaluate",
    "optimal",
    "demo",
    "sweep",
    "reproduce",
    "fly",
    "mission",
    "start",
    "signing-setup",
)


class UserError(Exception):
    """An error the user can fix; printed without a traceback."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="mav-sat",
        description="Cooperative search and track of rogue drones (Valianti et al.): "
        "train, evaluate, optimise, fly.",
    )
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMANDS:
        mod = importlib.import_module(f"mav_sat.commands.{name.replace('-', '_')}")
        p = sub.add_parser(name, help=mod.HELP, description=mod.HELP,
                           formatter_class=argparse.ArgumentDefaultsHelpFormatter)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.WARNING - 10 * min(args.verbose, 2),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    try:
        return int(args._run(args) or 0)
    except (UserError, ValueError, FileNotFoundError) as exc:
        print(f"mav-sat {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"mav-sat {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
