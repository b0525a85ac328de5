"""Config dataclasses as data: field docs parsed once, CLI options generated from them.

Each frozen config dataclass documents its fields in an ``Attributes:`` section of its
docstring. :func:`field_docs` reads that section and :func:`add_dataclass_options` turns the
fields into argparse options whose help text and defaults come from the dataclass itself, so
the CLI can never drift from the code.
"""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import re
import typing
from typing import Any


def field_docs(cls: type) -> dict[str, str]:
    """Map field name to its one-paragraph description from the ``Attributes:`` section."""
    doc = inspect.getdoc(cls) or ""
    m = re.search(r"^Attributes:\s*$(.*?)(?:^\S|\Z)", doc, flags=re.M | re.S)
    if not m:
        return {}
    out: dict[str, str] = {}
    current: str | None = None
    for line in m.group(1).splitlines():
        fm = re.match(r"^\s{4}(\w+):\s*(.*)$", line)
        if fm:
            current = fm.group(1)
            out[current] = fm.group(2).strip()
        elif current and line.strip():
            out[current] += " " + line.strip()
    return out


def add_dataclass_options(
    parser: argparse.ArgumentParser | argparse._ArgumentGroup,
    cls: type,
    include: typing.Iterable[str] | None = None,
    exclude: typing.Iterable[str] = (),
) -> list[str]:
    """Add ``--field-name`` options for the scalar fields of dataclass ``cls``.

    Defaults are left as ``None`` in the namespace (so "not given" is visible) and shown in
    the help from the dataclass default. Returns the field names added.
    """
    docs = field_docs(cls)
    hints = typing.get_type_hints(cls)
    added = []
    wanted = set(include) if include is not None else None
    for f in dataclasses.fields(cls):
        if wanted is not None and f.name not in wanted or f.name in set(exclude):
            continue
        typ = hints[f.name]
        default = f.default if f.default is not dataclasses.MISSING else None
        opt = "--" + f.name.replace("_", "-")
        help_text = f"{docs.get(f.name, '')} (default: {default!r})".replace("%", "%%")
        if typ is bool:
            parser.add_argument(opt, dest=f.name, default=None,
                                action=argparse.BooleanOptionalAction, help=help_text)
        elif typ in (int, float, str):
            parser.add_argument(opt, dest=f.name, type=typ, default=None,
                                metavar=f.name.upper(), help=help_text)
        else:
            continue
        added.append(f.name)
    return added


def overrides_from_args(args: argparse.Namespace, names: typing.Iterable[str]) -> dict[str, Any]:
    """The options among ``names`` that the user actually gave."""
    return {n: getattr(args, n) for n in names if getattr(args, n, None) is not None}
