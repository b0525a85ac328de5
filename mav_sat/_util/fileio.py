"""Atomic file writes: a crash leaves either the old file or the new one, never half of one.

The data goes to a temporary file in the target's directory, is flushed and fsynced, renamed
over the target (``os.replace``, atomic on POSIX), and then the directory itself is fsynced so
that the rename survives a power cut too.

The new file gets the permissions an ordinary ``open(path, "w")`` would give it,
``0o666 & ~umask`` (``mkstemp`` makes 0600). The umask is read without changing it: from
``/proc/self/status`` (Linux >= 4.7) on every write, since ``os.umask`` can only be read by
setting it, which races with every other thread that creates a file meanwhile. Where ``/proc``
does not say, the umask read once when this module is first imported is used (imports run
under the import lock, normally before worker threads start); a process that changes its umask
later on such a system gets the old one.
"""

from __future__ import annotations

import errno
import os
import tempfile
from pathlib import Path

__all__ = ["atomic_write_bytes", "atomic_write_text"]

_PROC_STATUS = "/proc/self/status"
#: Errors of a directory fsync that mean "this file system or OS does not do that", not a failed write.
_DIR_FSYNC_UNSUPPORTED = (errno.EINVAL, errno.ENOTSUP, errno.EBADF, errno.EACCES, errno.EPERM)


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> None:
    """Write ``data`` to ``path`` so that a crash leaves either the old file or the new one."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent)
    try:
        os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, p)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    _fsync_dir(p.parent)


def atomic_write_text(path: str | os.PathLike[str], text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def _fsync_dir(directory: Path) -> None:
    """Make a rename in ``directory`` durable; a no-op where directories cannot be opened or synced."""
    try:
        dfd = os.open(directory, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError as e:
        if e.errno in _DIR_FSYNC_UNSUPPORTED or e.errno == errno.EISDIR:  # EISDIR: Windows
            return
        raise
    try:
        os.fsync(dfd)
    except OSError as e:
        if e.errno not in _DIR_FSYNC_UNSUPPORTED:
            raise
    finally:
        os.close(dfd)


def _umask_from_proc(status: str = _PROC_STATUS) -> int | None:
    """The process umask from the ``Umask:`` line of ``status``, or None if it has none."""
    try:
        with open(status, encoding="ascii", errors="replace") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        return None
    return None


def _umask_by_setting() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


_proc_umask = _umask_from_proc()
_UMASK_AT_IMPORT: int = _umask_by_setting() if _proc_umask is None else _proc_umask


def _umask() -> int:
    mask = _umask_from_proc()
    return _UMASK_AT_IMPORT if mask is None else mask
