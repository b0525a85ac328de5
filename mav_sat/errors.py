"""Errors a user can fix, kept apart from bugs.

``mav-sat`` (``mav_sat.cli``) prints a :class:`UserError` as one line and exits 2; any other
exception is a bug: its traceback is printed and the exit code is 1. :class:`ExitCode` is the
table of exit codes every command and tool uses; :class:`NoVehicle` and
:class:`PreflightRefused` are the two refusals that are not bad input but have codes of their own.
Each kind of bad input has its own subclass, raised where the input enters (a file is read, a configuration is
built from the user's values, an option is checked). The subclasses also derive from
``ValueError`` so that library callers that caught ``ValueError`` keep working.

Standard library only; every module may import this one.
"""

from __future__ import annotations

import sys
import traceback
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from enum import IntEnum

__all__ = ["ExitCode", "UserError", "UsageError", "ConfigError", "SigningKeyError", "NoVehicle", "PreflightRefused",
           "user_values", "run_command", "one_line"]


class ExitCode(IntEnum):
    """The exit codes of every ``mav-sat`` command and tool (docs/deploy.md lists them)."""

    OK = 0  #: done as asked (a signal's orderly stop included)
    BUG = 1  #: an internal error: a traceback is printed
    BAD_INPUT = 2  #: bad input (an option, a file, a connection string): one line, nothing started
    TAKEN_OVER = 3  #: someone else took the vehicle (a pilot's mode change, the autopilot's failsafe)
    NO_VEHICLE = 4  #: no vehicle answered, or the link to it was lost
    PREFLIGHT_REFUSED = 5  #: a check before arming refused: the vehicle was never armed
    INCOMPLETE = 6  #: ran to its end, but its result is incomplete or missed its check: one line says which
    INTERRUPTED = 130  #: Ctrl-C before anything was commanded


class UserError(Exception):
    """An error the user can fix (bad argument, bad file, missing extra); the message says
    what was expected, what came, and how to fix it. Printed without a traceback."""


class UsageError(UserError, ValueError):
    """A command-line option's value, or a combination of options, that cannot be used."""


class ConfigError(UserError, ValueError):
    """Settings (from options or a TOML file) that a configuration dataclass refuses."""


class SigningKeyError(UserError, ValueError):
    """A MAVLink signing-key file that is missing, unreadable or not 32 bytes."""


class NoVehicle(Exception):
    """No vehicle answered on the link, or the link was lost (exit :attr:`ExitCode.NO_VEHICLE`)."""

    exit_code = ExitCode.NO_VEHICLE


class PreflightRefused(Exception):
    """A check run before arming refused; the message names the fix (exit
    :attr:`ExitCode.PREFLIGHT_REFUSED`). The vehicle was not armed."""

    exit_code = ExitCode.PREFLIGHT_REFUSED


@contextmanager
def user_values(what: str = "") -> Iterator[None]:
    """Inside the block, a ``ValueError`` is a refusal of values the user gave: it is raised
    again as :class:`ConfigError` (prefixed with ``what``, if given).

    Wrap only the construction of configuration objects from user values, never a
    computation: a ``ValueError`` raised by the code itself is a bug and must stay one.
    """
    try:
        yield
    except UserError:
        raise
    except ValueError as exc:
        raise ConfigError(f"{what}: {exc}" if what else str(exc)) from exc


def one_line(exc: BaseException) -> str:
    """The exception's message on one line (its type's name when it has none)."""
    return " ".join(str(exc).split()) or type(exc).__name__


def run_command(prog: str, verbose: int, fn: Callable[[], int | None], os_error_exit: int = 2) -> int:
    """``fn()``'s exit code, with the command-line rules for what it raises: a :class:`UserError`
    (or an ``OSError``: a file or port the user named) is one line ``PROG: error: ...`` and exit 2
    (``os_error_exit`` for an ``OSError``), with the traceback only when ``verbose``; Ctrl-C is
    ``PROG: interrupted`` and 130; :class:`NoVehicle` and :class:`PreflightRefused` are one line
    and their own codes (:class:`ExitCode`); anything else is a bug: its traceback, always, and exit 1."""
    try:
        return int(fn() or 0)
    except (NoVehicle, PreflightRefused) as exc:
        if verbose:
            traceback.print_exc()
        print(f"{prog}: {one_line(exc)}", file=sys.stderr)
        return int(exc.exit_code)
    except (UserError, OSError) as exc:
        if verbose:
            traceback.print_exc()
        print(f"{prog}: error: {one_line(exc)}", file=sys.stderr)
        return 2 if isinstance(exc, UserError) else os_error_exit
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # a bug: say where it came from, always
        traceback.print_exc()
        print(f"{prog}: internal error (a bug, not your input; please report it with the traceback "
              f"above): {type(exc).__name__}: {one_line(exc)}", file=sys.stderr)
        return 1
