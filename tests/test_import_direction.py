"""The layout's import direction and module size, read from the sources with ``ast`` (nothing is
imported or run).

- ``mav_sat/learning`` (the learning core) imports no MAVLink (pymavlink, mavsdk), nothing that
  flies (``mav_sat.onboard``, ``mav_sat.sitl``), no experiment (``mav_sat.experiments``) and no
  rendering (``mav_sat.viz``), anywhere in a file, function bodies included.
- ``mav_sat/onboard`` (the companion computer) imports no experiment anywhere, and none of the
  heavy optional packages (numba, highspy, ray, rerun, matplotlib) at module level: the
  controller must start from the core install; a function may import one when asked to.
- ``mav_sat/sitl`` (the fake autopilot and the world) imports nothing of ``mav_sat.onboard``
  anywhere: its geodesy, links and decoders are written apart, so a frame bug cannot cancel itself
  out on both sides; what both sides need (the signing key file) lives in ``mav_sat/_util``. And
  ``mav_sat/onboard`` imports nothing of the sitl.
- ``mav_sat/_util`` (imported by every part) imports no other part of ``mav_sat``, so no rule above
  can be bypassed through it.
- No module in ``mav_sat/`` is over 500 lines.

Imports by ``importlib.import_module`` / ``__import__`` with a constant name count too. The
checker itself is tested on a small fake tree, so a rule that stopped matching would show.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
MAX_LINES = 500


@dataclass(frozen=True)
class Rule:
    """Files under ``folder`` must not import a module named in ``forbidden`` (or a submodule of
    one); with ``module_level_only``, imports inside functions are allowed."""

    folder: str
    forbidden: tuple[str, ...]
    module_level_only: bool
    why: str


RULES = (
    Rule("mav_sat/learning", ("pymavlink", "mavsdk", "mav_sat.onboard", "mav_sat.experiments", "mav_sat.viz",
                              "mav_sat.sitl"), False,
         "the learning core knows nothing of MAVLink, flying, experiments or rendering"),
    Rule("mav_sat/onboard", ("mav_sat.experiments",), False, "the companion computer runs no experiment"),
    Rule("mav_sat/onboard", ("numba", "highspy", "ray", "rerun", "matplotlib"), True,
         "the controller starts from the core install; import an optional package inside the function "
         "that needs it"),
    Rule("mav_sat/onboard", ("mav_sat.sitl",), False, "the companion computer flies real autopilots, not the fake"),
    Rule("mav_sat/sitl", ("mav_sat.onboard",), False,
         "the sitl is written apart from the onboard code (controller, frames, decoders)"),
    Rule("mav_sat/_util", ("mav_sat.learning", "mav_sat.onboard", "mav_sat.experiments", "mav_sat.optimal",
                           "mav_sat.viz", "mav_sat.commands", "mav_sat.policy", "mav_sat.cli", "mav_sat.sitl"), False,
         "every part imports the private helpers, so they import no part"),
)


@dataclass(frozen=True)
class Import:
    names: tuple[str, ...]  # dotted names this statement can bind (``from a import b``: a and a.b)
    line: int
    module_level: bool  # runs when the module is imported (not in a function, not TYPE_CHECKING)
    type_only: bool = False  # under ``if TYPE_CHECKING:``: never runs


def module_name(root: Path, path: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _dynamic_import(node: ast.AST) -> str | None:
    """The module of a call ``import_module("a.b")`` / ``importlib.import_module(...)`` /
    ``__import__(...)`` whose name is a string constant; None for anything else (a computed
    name cannot be read without running the code)."""
    if not (isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant)
            and isinstance(node.args[0].value, str)):
        return None
    f = node.func
    name = f.attr if isinstance(f, ast.Attribute) else f.id if isinstance(f, ast.Name) else ""
    return node.args[0].value if name in ("import_module", "__import__") else None


def imports_of(root: Path, path: Path) -> list[Import]:
    """Every import statement of ``path``, with the names it can bind and whether it runs at import."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    package = module_name(root, path).split(".")
    if path.name != "__init__.py":
        package = package[:-1]
    found: list[Import] = []

    def visit(node: ast.AST, module_level: bool, type_only: bool = False) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.Import):
                found.append(Import(tuple(a.name for a in child.names), child.lineno, module_level, type_only))
            elif isinstance(child, ast.ImportFrom):
                if child.level:  # relative: resolve against this module's package
                    base = package[:len(package) - child.level + 1]
                    mod = ".".join(base + ([child.module] if child.module else []))
                else:
                    mod = child.module or ""
                names = (mod, *(f"{mod}.{a.name}" for a in child.names if a.name != "*"))
                found.append(Import(names, child.lineno, module_level, type_only))
            elif isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
                visit(child, False, type_only)
            elif (dynamic := _dynamic_import(child)) is not None:  # importlib.import_module("x")
                found.append(Import((dynamic,), child.lineno, module_level, type_only))
                visit(child, module_level, type_only)
            elif isinstance(child, ast.If) and _is_type_checking(child.test):
                for stmt in child.body:
                    visit(ast.Module(body=[stmt], type_ignores=[]), False, True)
                for stmt in child.orelse:
                    visit(ast.Module(body=[stmt], type_ignores=[]), module_level, type_only)
            else:
                visit(child, module_level, type_only)

    visit(tree, True)
    return found


def _matches(name: str, prefix: str) -> bool:
    return name == prefix or name.startswith(prefix + ".")


def violations(root: Path, rules: tuple[Rule, ...] = RULES) -> list[str]:
    """One line per forbidden import under ``root``: ``path:line: imports X (rule's reason)``."""
    out = []
    for rule in rules:
        for path in sorted((root / rule.folder).rglob("*.py")):
            for imp in imports_of(root, path):
                if rule.module_level_only and not imp.module_level:
                    continue
                bad = sorted({p for p in rule.forbidden for n in imp.names if _matches(n, p)})
                if bad:
                    where = " at module level" if rule.module_level_only else ""
                    out.append(f"{path.relative_to(root)}:{imp.line}: imports {', '.join(bad)}{where}; "
                               f"{rule.folder}/ must not ({rule.why})")
    return out


def long_modules(root: Path, limit: int = MAX_LINES) -> dict[str, int]:
    """``{path: lines}`` of the modules in ``mav_sat/`` longer than ``limit`` lines."""
    out = {}
    for folder in ("mav_sat",):
        for path in sorted((root / folder).rglob("*.py")):
            n = len(path.read_text(encoding="utf-8").splitlines())
            if n > limit:
                out[str(path.relative_to(root))] = n
    return out



def import_cycles(root: Path, tops: tuple[str, ...] = ("mav_sat",)) -> list[list[str]]:
    """The import cycles among the modules under ``tops``: each a sorted list of the modules of
    one strongly connected component of the graph "module A imports module B", counting every
    import that can run (module level and function bodies; not ``if TYPE_CHECKING:``). An import
    ``from a.b import c`` is an edge to ``a.b.c`` when that is a module, else to ``a.b``."""
    mods = {module_name(root, p): p for top in tops for p in sorted((root / top).rglob("*.py"))
            if "__pycache__" not in p.parts}
    graph: dict[str, set[str]] = {}
    for mod, path in mods.items():
        edges = set()
        for imp in imports_of(root, path):
            if imp.type_only:
                continue
            names = imp.names
            if len(names) > 1 and all(n.startswith(names[0] + ".") for n in names[1:]):  # from a import b, c
                names = tuple(n if n in mods else names[0] for n in names[1:])
            for name in names:
                parts = name.split(".")
                target = next((".".join(parts[:k]) for k in range(len(parts), 0, -1)
                               if ".".join(parts[:k]) in mods), None)
                if target is not None and target != mod:
                    edges.add(target)
        graph[mod] = edges
    # Tarjan's strongly connected components, iteratively (no recursion limit)
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles: list[list[str]] = []
    for start in graph:
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = len(index)
        stack.append(start)
        on_stack.add(start)
        while work:
            v, children = work[-1]
            w = next(children, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                elif w in on_stack:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    comp.append(w)
                    if w == v:
                        break
                if len(comp) > 1:
                    cycles.append(sorted(comp))
    return sorted(cycles)

# -- the real tree ---------------------------------------------------------------------------
def test_imports_point_one_way():
    bad = violations(ROOT)
    assert not bad, "forbidden imports:\n" + "\n".join(bad)


def test_no_import_cycles():
    cycles = import_cycles(ROOT)
    assert not cycles, "import cycles (move what both need into a module of its own): " + "; ".join(
        " <-> ".join(c) for c in cycles)


def test_no_module_over_500_lines():
    long = long_modules(ROOT)
    assert not long, f"modules over {MAX_LINES} lines (split them by concern): {long}"


# -- the checker, on a fake tree ---------------------------------------------------------------
def _write(root: Path, rel: str, text: str) -> None:
    path = root / rel
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")


@pytest.fixture()
def fake_tree(tmp_path: Path) -> Path:
    _write(tmp_path, "mav_sat/__init__.py", "")
    _write(tmp_path, "mav_sat/learning/__init__.py", "")
    _write(tmp_path, "mav_sat/learning/ok.py", "import numpy\nfrom mav_sat.learning import scenario\n"
                                               "from mav_sat._util.jit import njit\n")
    _write(tmp_path, "mav_sat/learning/rewards.py", '"""doc"""\nimport numpy as np\nimport pymavlink\n')
    _write(tmp_path, "mav_sat/learning/lazy.py", "def f():\n    from mav_sat import viz\n    return viz\n")
    _write(tmp_path, "mav_sat/learning/rel.py", "from ..onboard import swarm\nfrom . import ok\n")
    _write(tmp_path, "mav_sat/learning/typed.py", "from typing import TYPE_CHECKING\n"
                                                  "if TYPE_CHECKING:\n    import mav_sat.sitl.world\n")
    _write(tmp_path, "mav_sat/onboard/__init__.py", "")
    _write(tmp_path, "mav_sat/onboard/heavy.py", "try:\n    import numba\nexcept ImportError:\n    numba = None\n")
    _write(tmp_path, "mav_sat/onboard/lazy.py", "import typing\nif typing.TYPE_CHECKING:\n    import rerun\n"
                                                "class C:\n    def save(self):\n        import matplotlib.pyplot\n")
    _write(tmp_path, "mav_sat/learning/dyn.py", "import importlib\nm = importlib.import_module('mavsdk.offboard')\n"
                                               "n = importlib.import_module(f'mav_sat.{m}')\n")
    _write(tmp_path, "mav_sat/onboard/dyn.py", "def f():\n    return __import__('ray')\nx = __import__('highspy')\n")
    _write(tmp_path, "mav_sat/onboard/sweeps.py",
           "def run():\n    from mav_sat.experiments.harness.sweep import grid\n")
    _write(tmp_path, "mav_sat/_util/__init__.py", "")
    _write(tmp_path, "mav_sat/_util/geo.py", "from . import fileio\nfrom ..onboard.frames import wrap\n")
    _write(tmp_path, "mav_sat/sitl/__init__.py", "")
    _write(tmp_path, "mav_sat/sitl/ok.py", "from mav_sat._util.signing import load_signing_key\nimport mav_sat.viz\n"
                                           "import mav_sat.onboardx\n")
    _write(tmp_path, "mav_sat/sitl/signing.py", "from mav_sat.onboard.signing import load_signing_key\n")
    _write(tmp_path, "mav_sat/sitl/bad.py", "def f():\n    from mav_sat.onboard import frames\n"
                                    "import mav_sat.onboard.controller.loop\n")
    return tmp_path


def test_checker_reports_each_forbidden_import_and_nothing_else(fake_tree: Path):
    got = {line.split(": imports ")[0] + ": " + line.split(": imports ")[1].split(";")[0]
           for line in violations(fake_tree)}
    assert got == {
        "mav_sat/learning/rewards.py:3: pymavlink",
        "mav_sat/learning/lazy.py:2: mav_sat.viz",  # inside a function: still forbidden
        "mav_sat/learning/rel.py:1: mav_sat.onboard",  # relative import resolved
        "mav_sat/learning/typed.py:3: mav_sat.sitl",  # type-only: still a dependency
        "mav_sat/onboard/heavy.py:2: numba at module level",  # guarded, but runs at import
        "mav_sat/learning/dyn.py:2: mavsdk",  # importlib with a constant name
        "mav_sat/onboard/dyn.py:3: highspy at module level",  # __import__ in a function is allowed
        "mav_sat/onboard/sweeps.py:2: mav_sat.experiments",
        "mav_sat/sitl/bad.py:2: mav_sat.onboard",
        "mav_sat/sitl/bad.py:3: mav_sat.onboard",
        "mav_sat/sitl/signing.py:1: mav_sat.onboard",
        "mav_sat/_util/geo.py:2: mav_sat.onboard",  # a helper that would let sitl reach frames
    }


def test_checker_message_names_the_file_the_import_and_the_rule(fake_tree: Path):
    line = next(v for v in violations(fake_tree) if v.startswith("mav_sat/learning/rewards.py"))
    assert line == ("mav_sat/learning/rewards.py:3: imports pymavlink; mav_sat/learning/ must not "
                    "(the learning core knows nothing of MAVLink, flying, experiments or rendering)")


def test_line_limit_counts_lines(tmp_path: Path):
    _write(tmp_path, "mav_sat/a.py", "x = 1\n" * MAX_LINES)
    _write(tmp_path, "mav_sat/sitl/b.py", "x = 1\n" * (MAX_LINES + 1))
    _write(tmp_path, "tools/c.py", "x = 1\n" * (MAX_LINES + 100))  # tools/ is not held to it
    assert long_modules(tmp_path) == {"mav_sat/sitl/b.py": MAX_LINES + 1}


def test_cycle_finder_finds_a_lazy_cycle_and_ignores_type_only_imports(tmp_path: Path):
    _write(tmp_path, "mav_sat/__init__.py", "")
    _write(tmp_path, "mav_sat/a.py", "from mav_sat.b import f\n")
    _write(tmp_path, "mav_sat/b.py", "def f():\n    from mav_sat import a\n")  # lazy: still a cycle
    _write(tmp_path, "mav_sat/c.py", "import mav_sat.d\n")
    _write(tmp_path, "mav_sat/d.py", "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    import mav_sat.c\n")
    _write(tmp_path, "mav_sat/p/q.py", "from mav_sat.p import r\nx = 1\n")  # a submodule: no cycle
    _write(tmp_path, "mav_sat/p/r.py", "")
    _write(tmp_path, "mav_sat/p/s.py", "from mav_sat.p import VALUE, r\n")  # the package's own name
    _write(tmp_path, "mav_sat/p/__init__.py", "from mav_sat.p.q import x\nfrom mav_sat.p.s import r\nVALUE = 1\n")
    assert import_cycles(tmp_path) == [["mav_sat.a", "mav_sat.b"], ["mav_sat.p", "mav_sat.p.s"]]
