"""What a Ray node computes with, compared with the driver: Python, the packages a task's result
depends on, and the source of the ``mav_sat`` it imports.

A sweep promises the same weights, bit for bit, wherever a task runs. That holds only when every
node runs the driver's mav_sat with the driver's numpy, numba (and llvmlite, its code
generator), Ray, highspy and scipy (P1), on the same Python. :func:`environment` describes one
process; :func:`mismatches` lists how a node differs from the driver, and :func:`describe` says
it in one line.

The source digest covers every file of the package except ``__pycache__`` (bytecode and numba's
kernel caches), which is exactly what :class:`~mav_sat.experiments.harness.sweep.backends.RayBackend`
ships; so a node that imports a shipped copy has the driver's digest, and a node whose image
holds an older mav_sat does not.

Standard library only, and imports nothing of mav_sat: the backend registers this module with
``ray.cloudpickle.register_pickle_by_value``, so its functions reach a node whole and run even
where mav_sat is missing (which is one of the things they report).
"""

from __future__ import annotations

import hashlib
import platform
import socket
from importlib.metadata import PackageNotFoundError, version
from importlib.util import find_spec
from pathlib import Path
from typing import Any

#: Distributions whose version must be the driver's on every node.
PACKAGES = ("numpy", "numba", "llvmlite", "ray", "highspy", "scipy")
#: Directory names left out of the digest and of the shipped package.
EXCLUDED_DIRS = ("__pycache__",)


def source_digest(package_dir: Path) -> str:
    """sha256 over the relative path and bytes of every file under ``package_dir`` (sorted),
    ``__pycache__`` directories left out."""
    h = hashlib.sha256()
    files = sorted(p for p in package_dir.rglob("*")
                   if p.is_file() and not any(part in EXCLUDED_DIRS for part in p.relative_to(package_dir).parts))
    for p in files:
        rel = p.relative_to(package_dir).as_posix().encode()
        data = p.read_bytes()
        h.update(len(rel).to_bytes(8, "little") + rel + len(data).to_bytes(8, "little") + data)
    return h.hexdigest()


def package_dir(name: str = "mav_sat") -> Path | None:
    """Directory of the package ``name`` as this process would import it (not imported), or None."""
    try:
        spec = find_spec(name)
    except (ImportError, ValueError):
        return None
    if spec is None or not spec.submodule_search_locations:
        return None
    return Path(next(iter(spec.submodule_search_locations))).resolve()


def _version(dist: str) -> str | None:
    try:
        return version(dist)
    except PackageNotFoundError:
        return None


def environment() -> dict[str, Any]:
    """This process: host, Python, the versions of :data:`PACKAGES` (None: not installed) and
    where its mav_sat comes from (``path``, ``source_sha256``; None when it cannot import one).

    Not cached here: a cache would be a module global, and globals travel with a function
    pickled by value (a node would get the driver's answer)."""
    pkg = package_dir()
    return {
        "host": socket.gethostname(),
        "python": platform.python_version(),
        "packages": {d: _version(d) for d in PACKAGES},
        "mav_sat": None if pkg is None else {"path": str(pkg), "source_sha256": source_digest(pkg)},
    }


def node_environment() -> dict[str, Any]:
    """:func:`environment`, plus the Ray node this runs on (``node_id``, ``node_ip``)."""
    import ray

    ctx = ray.get_runtime_context()
    env = environment()
    env["node_id"] = ctx.get_node_id()
    env["node_ip"] = ray.util.get_node_ip_address()
    return env


def mismatches(driver: dict[str, Any], node: dict[str, Any]) -> list[str]:
    """How ``node`` differs from ``driver`` (both from :func:`environment`), one phrase each."""

    def show(v: str | None) -> str:
        return v if v is not None else "missing"

    out = []
    if node["python"] != driver["python"]:
        out.append(f"python {node['python']} (driver {driver['python']})")
    for d in PACKAGES:
        mine, theirs = driver["packages"].get(d), node["packages"].get(d)
        if mine != theirs:
            out.append(f"{d} {show(theirs)} (driver {show(mine)})")
    dm, nm = driver["mav_sat"], node["mav_sat"]
    if nm is None:
        out.append("mav_sat cannot be imported")
    elif dm is not None and nm["source_sha256"] != dm["source_sha256"]:
        out.append(f"mav_sat at {nm['path']} has other source (sha256 {nm['source_sha256'][:12]}, "
                   f"driver {dm['source_sha256'][:12]})")
    return out


def describe(node: dict[str, Any], problems: list[str]) -> str:
    """One line: which node, and how it differs."""
    where = f"node {node.get('node_ip', node['host'])} (id {str(node.get('node_id', '?'))[:8]})"
    return f"{where}: " + "; ".join(problems)
