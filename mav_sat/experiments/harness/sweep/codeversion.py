"""The code version of a sweep task: which code made a stored result.

A task's payload says *what* to compute (configs, seeds); the code version says *with what*.
:func:`mav_sat.experiments.harness.sweep.engine.read_result` re-runs a stored task whose code version
differs from the one asked for, so a result made by old code is never reused silently.

The version is ``mav_sat <package version>; src <sha256>; <library versions>`` where the sha256
(first 16 hex digits) is taken over the path and bytes of the source files that determine a
result: ``mav_sat/learning/*.py``, ``mav_sat/optimal/*.py``, ``mav_sat/policy.py`` and the
file of the task function itself (the grid, the scaling study, the ablation). The library
versions are numpy, numba and highspy, which compute the numbers.

Why a hash of sources and not the git commit: a commit moves with every edit of a test, a
README or the controller, and would re-run a 5-minute reproduction for nothing; a dirty tree
has no commit that names its code at all; and a worker on another machine may have the package
without its ``.git``. The hash changes exactly when a file that computes results changes, and
is the same on every machine that has the same files. What it does not see: a change of
behaviour in a library not listed, or in a file outside the listed set (a result-determining
module added elsewhere must be added to :data:`RESULT_SOURCES`).

Never imports MAVLink code.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.metadata
import inspect
from collections.abc import Callable
from pathlib import Path
from typing import Any

import mav_sat

#: Glob patterns, relative to the ``mav_sat`` package directory, of the files whose source
#: determines a task's result.
RESULT_SOURCES = ("learning/*.py", "optimal/*.py", "policy.py")
#: Distributions whose version is part of the code version.
RESULT_LIBRARIES = ("numpy", "numba", "highspy")
_PACKAGE_DIR = Path(mav_sat.__file__).resolve().parent


def source_files(extra: tuple[Path, ...] = ()) -> list[Path]:
    """The result-determining source files (sorted, absolute), plus ``extra``."""
    files = {p.resolve() for pattern in RESULT_SOURCES for p in _PACKAGE_DIR.glob(pattern)}
    files.update(Path(e).resolve() for e in extra)
    return sorted(files)


def _library_versions() -> str:
    out = []
    for name in RESULT_LIBRARIES:
        try:
            out.append(f"{name} {importlib.metadata.version(name)}")
        except importlib.metadata.PackageNotFoundError:
            out.append(f"{name} absent")
    return ", ".join(out)


def source_hash(files: list[Path]) -> str:
    """sha256 (16 hex digits) over each file's path relative to the package's parent and bytes."""
    h = hashlib.sha256()
    root = _PACKAGE_DIR.parent
    for f in files:
        rel = f.relative_to(root).as_posix() if f.is_relative_to(root) else f.name
        data = f.read_bytes()
        h.update(f"{rel}\0{len(data)}\0".encode())
        h.update(data)
    return h.hexdigest()[:16]


@functools.cache
def _version_for(extra: tuple[Path, ...]) -> str:
    return (f"mav_sat {mav_sat.__version__}; src {source_hash(source_files(extra))}; "
            f"{_library_versions()}")


def code_version(fn: Callable[..., Any] | None = None) -> str:
    """The code version of results made by task function ``fn`` (its file is hashed too).

    Computed once per process and file set (the sources do not change under a running driver).
    """
    extra: tuple[Path, ...] = ()
    if fn is not None:
        src = inspect.getsourcefile(fn)
        if src is not None:
            extra = (Path(src).resolve(),)
    return _version_for(extra)
