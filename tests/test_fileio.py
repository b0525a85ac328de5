"""``mav_sat._util.fileio``: atomic writes that leave the process umask alone and fsync the directory."""

from __future__ import annotations

import os
import stat
import sys
from pathlib import Path

import pytest

from mav_sat._util import fileio
from mav_sat._util.fileio import atomic_write_bytes, atomic_write_text

linux_proc = pytest.mark.skipif(fileio._umask_from_proc() is None, reason="no Umask: line in /proc/self/status")


@pytest.fixture()
def umask_027():
    old = os.umask(0o027)
    try:
        yield
    finally:
        os.umask(old)


def test_writes_replace_the_file_and_leave_no_temporary(tmp_path: Path):
    target = tmp_path / "sub" / "a.json"
    atomic_write_text(target, "old")
    atomic_write_bytes(target, b"new")
    assert target.read_bytes() == b"new"
    assert sorted(p.name for p in target.parent.iterdir()) == ["a.json"]


@linux_proc
def test_mode_follows_the_current_umask_without_setting_it(tmp_path: Path, umask_027, monkeypatch):
    def no_umask(*_: object) -> int:
        raise AssertionError("os.umask called: it sets the umask of every thread (a race)")

    monkeypatch.setattr(os, "umask", no_umask)
    atomic_write_text(tmp_path / "a.txt", "x")
    assert stat.S_IMODE((tmp_path / "a.txt").stat().st_mode) == 0o640  # 0o666 & ~0o027, as open() gives


def test_umask_read_from_proc_status_line(tmp_path: Path):
    status = tmp_path / "status"
    status.write_text("Name:\tpython\nUmask:\t0077\nState:\tR (running)\n")
    assert fileio._umask_from_proc(str(status)) == 0o077
    status.write_text("Name:\tpython\nState:\tR (running)\n")  # kernel before 4.7
    assert fileio._umask_from_proc(str(status)) is None
    assert fileio._umask_from_proc(str(tmp_path / "missing")) is None


def test_without_proc_the_umask_read_at_import_is_used(tmp_path: Path, monkeypatch):
    monkeypatch.setattr(fileio, "_umask_from_proc", lambda *_: None)
    monkeypatch.setattr(fileio, "_UMASK_AT_IMPORT", 0o077)
    atomic_write_text(tmp_path / "a.txt", "x")
    assert stat.S_IMODE((tmp_path / "a.txt").stat().st_mode) == 0o600


@pytest.mark.skipif(sys.platform == "win32", reason="directories cannot be fsynced on Windows")
def test_directory_is_fsynced_after_the_rename(tmp_path: Path, monkeypatch):
    events: list[str] = []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd: int) -> None:
        events.append("fsync dir" if stat.S_ISDIR(os.fstat(fd).st_mode) else "fsync file")
        real_fsync(fd)

    def replace(src: str, dst: object) -> None:
        events.append("replace")
        real_replace(src, dst)

    monkeypatch.setattr(os, "fsync", fsync)
    monkeypatch.setattr(os, "replace", replace)
    atomic_write_bytes(tmp_path / "a.bin", b"data")
    assert events == ["fsync file", "replace", "fsync dir"]


def test_failed_write_keeps_the_old_file(tmp_path: Path, monkeypatch):
    target = tmp_path / "a.txt"
    atomic_write_text(target, "old")

    def broken_replace(src: str, dst: object) -> None:
        raise OSError("disk gone")

    monkeypatch.setattr(os, "replace", broken_replace)
    with pytest.raises(OSError, match="disk gone"):
        atomic_write_text(target, "new")
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]
