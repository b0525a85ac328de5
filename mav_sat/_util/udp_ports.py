"""Whether a process has bound a local UDP port yet, without touching the port.

Used to wait (bounded) for a child process to be up instead of sleeping a fixed time: a
probe that binds the port itself could make the child's own bind fail, so the kernel's table
(``/proc/net/udp``, ``/proc/net/udp6``) is read instead. Where that table does not exist
(not Linux), :func:`udp_port_bound` returns None and the caller cannot wait on it.

Imports: the standard library only.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

_TABLES = (Path("/proc/net/udp"), Path("/proc/net/udp6"))


def udp_port_bound(port: int) -> bool | None:
    """True if some socket on this host is bound to local UDP ``port``; None if unknown."""
    found_table = False
    want = f":{port:04X}"
    for table in _TABLES:
        try:
            lines = table.read_text().splitlines()[1:]
        except OSError:
            continue
        found_table = True
        for line in lines:
            parts = line.split()
            if len(parts) > 1 and parts[1].endswith(want):
                return True
    return False if found_table else None


def wait_udp_bound(port: int, timeout_s: float, give_up: Callable[[], bool] = lambda: False) -> bool:
    """Wait until ``port`` is bound (True), ``give_up()`` is true or ``timeout_s`` passed (False).

    Returns at once (False) where the port table cannot be read.
    """
    deadline_wall_s = time.monotonic() + timeout_s
    while True:
        bound = udp_port_bound(port)
        if bound is None:
            return False
        if bound:
            return True
        if give_up() or time.monotonic() >= deadline_wall_s:
            return False
        time.sleep(0.05)
