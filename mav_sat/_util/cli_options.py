"""Config dataclasses as data: field docs parsed once, CLI options generated from them.

Each frozen config dataclass documents its fields in an ``Attributes:`` section of its
docstring. :func:`field_docs` reads that section and :func:`add_dataclass_options` turns the
fields into argparse options whose help text and defaults come from the dataclass itself, so
the CLI can never drift from the code. :class:`HelpFormatter` shows every other option's
default once, and only where the help text does not already say it.
"""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import math
import re
import typing
from typing import Any


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """``argparse``'s defaults formatter, minus its duplicates and its ``(default: None)``, and
    without reStructuredText markup (:func:`plain_text`) in descriptions and help.

    The default is appended only to an option that takes a value, whose default is not
    ``None`` (``None`` means "not given"; such options say in their help what happens then)
    and whose help does not mention its default already (the generated dataclass options do).
    """

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        if (action.nargs == 0 or action.default in (None, [], ()) or action.default is argparse.SUPPRESS
                or re.search(r"\bdefault\b", text, flags=re.I)):
            return action.help
        return super()._get_help_string(action)

    def _format_text(self, text: str) -> str:  # description and epilog, often a module docstring
        return super()._format_text(plain_text(text))

    def _expand_help(self, action: argparse.Action) -> str:
        return plain_text(super()._expand_help(action))

    def _format_args(self, action: argparse.Action, default_metavar: str) -> str:
        if isinstance(action, NumberTriple):  # nargs="+" for parsing, three numbers to the user
            return str(action.metavar)
        return super()._format_args(action, default_metavar)


class RawDescriptionHelpFormatter(HelpFormatter, argparse.RawDescriptionHelpFormatter):
    """:class:`HelpFormatter` that keeps the description's own line breaks (a module docstring)."""


class NumberTriple(argparse.Action):
    """An option of three numbers, given as three values (``--area-origin -35.36 149.16 584``:
    a leading minus is a number there, not an option) or as one comma-separated value
    (``--area-origin=-35.36,149.16,584``, or without the ``=`` where the command line went
    through :func:`attach_negative_values`).

    Stores the canonical text ``"A,B,C"`` (``repr`` of each float), the form config files use.
    """

    def __init__(self, option_strings: list[str], dest: str, **kwargs: Any) -> None:
        kwargs["nargs"] = "+"
        kwargs.setdefault("metavar", "A B C")
        super().__init__(option_strings, dest, **kwargs)

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace,
                 values: Any, option_string: str | None = None) -> None:
        items = list(values)
        parts = items[0].split(",") if len(items) == 1 else items
        try:
            numbers = [float(v) for v in parts]
        except ValueError:
            numbers = []
        if len(numbers) != 3 or not all(math.isfinite(v) for v in numbers):
            shown = str(self.metavar)
            raise argparse.ArgumentError(
                self, f"expected three numbers {shown} (or {option_string}={shown.replace(' ', ',')}), "
                      f"got {' '.join(items)!r}")
        setattr(namespace, self.dest, ",".join(repr(v) for v in numbers))


#: What argparse itself reads as a negative number (Python 3.11's rule); other values that
#: start with '-' it takes for an option.
_PLAIN_NEGATIVE = re.compile(r"-\d+|-\d*\.\d+")


def _signed_numbers_text(token: str) -> bool:
    """``-1e-3``, ``-inf``, ``-35.36,149.16,584``: numbers (comma-separated) led by a minus."""
    if not token.startswith("-") or token.startswith("--"):
        return False
    try:
        [float(part) for part in token.split(",")]
    except ValueError:
        return False
    return True


def attach_negative_values(argv: typing.Sequence[str]) -> list[str]:
    """``["--opt", "-1e-3"]`` -> ``["--opt=-1e-3"]``, so a long option takes a signed value
    that argparse would otherwise read as an option ("expected one argument").

    Only a token right after a long option (no ``=`` in it) is joined, and only one that is
    a number or comma-separated numbers led by a minus which argparse does not already read
    as a number (``-5`` and ``-35.36`` stay apart, so ``--area-origin -35.36 149.16 584``
    still gives three values). Nothing after ``--`` is touched. Our options have no short
    form that looks like a number, so no option is ever mistaken for a value.
    """
    out: list[str] = []
    for token in argv:
        prev = out[-1] if out else ""
        if ("--" not in out and prev.startswith("--") and len(prev) > 2 and "=" not in prev
                and _signed_numbers_text(token) and not _PLAIN_NEGATIVE.fullmatch(token)):
            out[-1] = f"{prev}={token}"
        else:
            out.append(token)
    return out


#: reStructuredText markup that a help text shows as plain text: ``x`` and :role:`x` -> x.
_RST_ROLE = re.compile(r":[a-z]+(?::[a-z]+)?:`(~?)([^`]+)`")
_RST_LITERAL = re.compile(r"``(.+?)``")


def plain_text(text: str) -> str:
    """``text`` without reStructuredText markup, for help: ``x`` -> x, ``"G"`` -> G,
    :class:`a.B` -> a.B, :func:`~a.b` -> b."""
    text = _RST_ROLE.sub(lambda m: m.group(2).rsplit(".", 1)[-1] if m.group(1) else m.group(2), text)
    return _RST_LITERAL.sub(lambda m: m.group(1).strip('"'), text)


def _shown(value: Any) -> str:
    """A default as a help text shows it: ``rtl``, ``10.0``, ``on`` / ``off``."""
    if isinstance(value, bool):
        return "on" if value else "off"
    return str(value)


def field_docs(cls: type) -> dict[str, str]:
    """Map field name to its one-paragraph description from the ``Attributes:`` section,
    as plain text (:func:`plain_text`)."""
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
    return {k: plain_text(v) for k, v in out.items()}


def _kind(typ: Any) -> tuple[str, Any]:
    """What option a field of type ``typ`` becomes: (kind, value type); kind "" for none.

    Kinds: ``choice`` (``Literal[...]``), ``bool``, ``scalar`` (int, float, str), ``optional``
    (``int | None`` and the like: not given is None), ``list`` (``tuple[str, ...]``: a repeatable
    option)."""
    if typing.get_origin(typ) is typing.Literal:
        return "choice", type(typing.get_args(typ)[0])
    if typ is bool:
        return "bool", bool
    if typ in (int, float, str):
        return "scalar", typ
    args = typing.get_args(typ)
    if len(args) == 2 and type(None) in args:
        inner = next(a for a in args if a is not type(None))
        return ("optional", inner) if inner in (int, float, str) else ("", None)
    if typing.get_origin(typ) is tuple and args == (str, ...):
        return "list", str
    return "", None


def _option_fields(cls: type, include: typing.Iterable[str] | None,
                   exclude: typing.Iterable[str]) -> list[tuple[dataclasses.Field[Any], str, Any]]:
    """The fields of ``cls`` that become options, each with its kind and value type (:func:`_kind`)."""
    hints = typing.get_type_hints(cls)
    wanted = set(include) if include is not None else None
    skipped = set(exclude)
    out = []
    for f in dataclasses.fields(cls):
        if wanted is not None and f.name not in wanted or f.name in skipped:
            continue
        kind, typ = _kind(hints[f.name])
        if kind:
            out.append((f, kind, typ))
    return out


def option_name(field_name: str) -> str:
    """``area_origin`` -> ``--area-origin``."""
    return "--" + field_name.replace("_", "-")


def add_dataclass_options(
    parser: argparse.ArgumentParser | argparse._ArgumentGroup,
    cls: type,
    include: typing.Iterable[str] | None = None,
    exclude: typing.Iterable[str] = (),
    triples: dict[str, str] | None = None,
    choices: dict[str, typing.Sequence[str]] | None = None,
    required: typing.Iterable[str] = (),
    metavars: dict[str, str] | None = None,
    flags: typing.Iterable[str] = (),
) -> list[str]:
    """Add ``--field-name`` options for the scalar fields of dataclass ``cls``.

    Defaults are left as ``None`` in the namespace (so "not given" is visible) and shown in
    the help from the dataclass default, once (not an empty string's: the help says what
    empty means). A field typed ``Literal[...]`` takes only those values (``choices`` gives
    them for a ``str`` field whose values are known elsewhere); the help lists them.
    ``triples`` maps ``str`` fields that hold three comma-separated numbers to their metavar
    (``{"area_origin": "LAT LON ALT"}``): those take :class:`NumberTriple` values. A field
    typed ``X | None`` (default None: its help says what that means) takes an X; one typed
    ``tuple[str, ...]`` is a repeatable option. ``required`` names the options that must be
    given, ``metavars`` the value's name of some (default: the field's name in capitals), ``flags``
    the bools (off by default) that are a plain ``--name`` without a ``--no-name``.
    Returns the field names added; :func:`argv_from_dataclass` is the reverse.
    """
    triples = triples or {}
    choices = choices or {}
    metavars = metavars or {}
    must, plain = set(required), set(flags)
    docs = field_docs(cls)
    added = []
    for f, kind, typ in _option_fields(cls, include, exclude):
        default = f.default if f.default is not dataclasses.MISSING else None
        opt = option_name(f.name)
        help_text = docs.get(f.name, "")
        if default not in (None, "", ()) and f.name not in must | plain:
            help_text += f" (default: {_shown(default)})"
        kw: dict[str, Any] = {"dest": f.name, "default": None, "help": help_text.replace("%", "%%")}
        if f.name in must:
            kw["required"] = True
        values = tuple(typing.get_args(typing.get_type_hints(cls)[f.name])) if kind == "choice" else None
        if f.name in choices:
            values = tuple(choices[f.name])
        if values is not None:
            shown = [v for v in values if v != ""]  # "" (the default: see the help) is not typed
            parser.add_argument(opt, type=type(values[0]), choices=values,
                                metavar=metavars.get(f.name, "{" + ",".join(map(str, shown)) + "}"), **kw)
        elif f.name in triples:
            parser.add_argument(opt, action=NumberTriple, metavar=triples[f.name], **kw)
        elif kind == "bool":
            parser.add_argument(opt, action="store_true" if f.name in plain else argparse.BooleanOptionalAction,
                                **kw)
        else:
            parser.add_argument(opt, type=typ, action="append" if kind == "list" else "store",
                                metavar=metavars.get(f.name, f.name.upper()), **kw)
        added.append(f.name)
    return added


def argv_from_dataclass(obj: Any, include: typing.Iterable[str] | None = None,
                        exclude: typing.Iterable[str] = (), all_fields: bool = False) -> list[str]:
    """The options of :func:`add_dataclass_options` that give ``obj``'s values (the reverse:
    parsing them back and :func:`overrides_from_args` gives the same dataclass).

    Only the values that differ from the field's default are written unless ``all_fields``
    (then every one but an empty default: not giving the option is how a number triple says empty);
    each value is one ``--name=value`` token (so a value that starts with ``-`` is never taken
    for an option; a float as ``repr``, which reads back to the same number), a bool
    ``--name`` / ``--no-name``, a ``tuple[str, ...]`` one token an item. ``ValueError`` for a
    value no option can give (None where the default is not None)."""
    out: list[str] = []
    for f, kind, _typ in _option_fields(type(obj), include, exclude):
        value = getattr(obj, f.name)
        default = f.default if f.default is not dataclasses.MISSING else dataclasses.MISSING
        if value == default and (not all_fields or default in ("", None, ())):
            continue
        opt = option_name(f.name)
        if kind == "bool":
            out.append(opt if value else "--no-" + opt[2:])
        elif kind == "list":
            out += [f"{opt}={item}" for item in value]
        elif value is None:
            if default is not None:
                raise ValueError(f"{opt}: no option gives None (the default is {default!r})")
        else:
            out.append(f"{opt}={value!r}" if isinstance(value, float) else f"{opt}={value}")
    return out


def overrides_from_args(args: argparse.Namespace, names: typing.Iterable[str]) -> dict[str, Any]:
    """The options among ``names`` that the user actually gave (a repeatable one as a tuple)."""
    given = {n: getattr(args, n) for n in names if getattr(args, n, None) is not None}
    return {n: tuple(v) if isinstance(v, list) else v for n, v in given.items()}
