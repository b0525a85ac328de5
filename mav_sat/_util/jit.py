"""Optional numba: ``njit`` compiles when numba is installed (the ``train`` extra), and is
the identity otherwise, so the same plain-Python function serves a companion computer.

``fastmath`` stays off: the compiled and the plain paths must give bit-identical numbers.
"""

from __future__ import annotations

import importlib.util
from collections.abc import Callable
from typing import Any, TypeVar, cast

F = TypeVar("F", bound=Callable[..., Any])

HAVE_NUMBA = importlib.util.find_spec("numba") is not None


def njit(fn: F) -> F:
    """Compile ``fn`` with ``numba.njit(cache=True)`` when numba is available."""
    if not HAVE_NUMBA:
        return fn
    import numba

    return cast(F, numba.njit(cache=True, fastmath=False, nogil=True)(fn))


def require_numba(what: str) -> None:
    if not HAVE_NUMBA:
        raise RuntimeError(f"{what} needs numba; install the training extra: pip install 'mav_sat[train]'")
