"""The README's file tree ("What is here") is the tree (issue 23): every folder and module of
``mav_sat/`` and ``mav_sat/sitl/`` is named under its folder, and everything it names exists.

The tree is a code block of entries: an entry line starts (indented two spaces per level, before
column 24) with one or more names separated by ", ", then two spaces and its description;
description lines go on at column 24. A module counts as listed when it is an entry under its
folder or is named (``name.py``) in its folder's own description.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DESCRIPTION_COLUMN = 24


@dataclass
class Entry:
    path: str  # relative to the repository, folders end with "/"
    description: str
    children: set[str] = field(default_factory=set)


def readme_tree(readme: str) -> dict[str, Entry]:
    """The entries of the README's tree, by path."""
    m = re.search(r"^## What is here\s*\n+```\n(?P<tree>.*?)^```", readme, flags=re.M | re.S)
    assert m, "README has no '## What is here' code block"
    entries: dict[str, Entry] = {}
    stack: list[tuple[int, str]] = []  # (indent, folder path) of the open folders
    last: list[Entry] = []
    for line in m.group("tree").splitlines():
        indent = len(line) - len(line.lstrip(" "))
        if not line.strip():
            continue
        if indent >= DESCRIPTION_COLUMN:
            for e in last:
                e.description += " " + line.strip()
            continue
        names, _, description = line.strip().partition("  ")
        while stack and stack[-1][0] >= indent:
            stack.pop()
        parent = stack[-1][1] if stack else ""
        last = []
        for name in names.split(", "):
            entry = Entry(parent + name, description.strip())
            entries[entry.path] = entry
            if parent:
                entries[parent].children.add(name)
            last.append(entry)
        for entry in last:
            if entry.path.endswith("/"):
                stack.append((indent, entry.path))
    return entries


TREE = readme_tree((ROOT / "README.md").read_text(encoding="utf-8"))


def _source_tree() -> tuple[list[str], list[tuple[str, str]]]:
    """Folders (``mav_sat/learning/``) and modules (``(folder, name.py)``) of mav_sat/."""
    folders, modules = [], []
    for top in ("mav_sat",):
        for init in sorted((ROOT / top).rglob("__init__.py")):
            if "__pycache__" in init.parts:
                continue
            folder = init.parent.relative_to(ROOT).as_posix() + "/"
            folders.append(folder)
            modules += [(folder, p.name) for p in sorted(init.parent.glob("*.py")) if p.name != "__init__.py"]
    return folders, modules


def test_every_package_folder_is_in_the_tree():
    folders, _ = _source_tree()
    missing = [f for f in folders if f not in TREE]
    assert not missing, f"README's 'What is here' lacks the folders {missing}"


def test_every_module_is_named_under_its_folder():
    _, modules = _source_tree()
    missing = [folder + name for folder, name in modules
               if folder in TREE and name not in TREE[folder].children
               and not re.search(rf"(?<![\w/]){re.escape(name)}\b", TREE[folder].description)]
    assert not missing, (f"README's 'What is here' does not name {missing}: add each as an entry under "
                         "its folder or in the folder's description")


def test_everything_the_tree_names_exists():
    stale = [path for path in TREE if not (ROOT / path.rstrip("/")).exists()]
    assert not stale, f"README's 'What is here' names what is not there: {stale}"


def test_the_parser_reads_entries_descriptions_and_children():
    tree = readme_tree("## What is here\n\n```\n"
                       "pkg/                    the package\n"
                       "  a.py, b/              two things\n"
                       "    c.py                in b; d.py is named\n"
                       "                        in the description\n"
                       "  e.py                  back in pkg\n"
                       "```\n")
    assert set(tree) == {"pkg/", "pkg/a.py", "pkg/b/", "pkg/b/c.py", "pkg/e.py"}
    assert tree["pkg/"].children == {"a.py", "b/", "e.py"} and tree["pkg/b/"].children == {"c.py"}
    assert tree["pkg/b/c.py"].description == "in b; d.py is named in the description"
