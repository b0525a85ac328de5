"""Where a recording goes: the ``--save/--rerun-connect/--headless/--recording-id`` flags, ``start``,
and merging the per-process parts of one flight into one ``.rrd``.

Nothing here imports rerun at module import time: the controller imports this module from
the core install, and rerun is imported only by :func:`start` when a recording is asked for.
"""

from __future__ import annotations

import argparse
import logging
import os
import shutil
import subprocess
import sys
import uuid
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from mav_sat.errors import UsageError, UserError

if TYPE_CHECKING:
    from mav_sat.viz.recorder import Recorder

log = logging.getLogger(__name__)

APPLICATION_ID = "mav_sat"
#: The address ``--rerun-connect`` uses without one: a viewer (or ``rerun --serve-grpc``) on its default port.
DEFAULT_CONNECT_URL = "rerun+http://127.0.0.1:9876/proxy"
_INSTALL_HINT = "pip install 'mav_sat[viz]' (rerun-sdk 0.41)"


class VizUnavailable(UserError, RuntimeError):
    """A recording was asked for but rerun-sdk is not installed (or the sink cannot be used)."""


@dataclass(frozen=True)
class RecordingOptions:
    """Where one process's recording goes.

    Attributes:
        save_path: Write this process's part of the recording to this ``.rrd`` file.
        connect_url: Stream to a viewer or a ``rerun --serve-grpc`` at this address
            (``rerun+http://HOST:PORT/proxy``; a bare port means 127.0.0.1).
        headless: Never start a viewer. Without it, ``--rerun-connect`` with no address starts a local
            viewer when none listens on the default port.
        recording_id: Shared by every process of one flight (sitl and each controller) so that
            their data land in ONE recording; None gives a fresh random id.
        application_id: rerun application id; the blueprint is stored per application.
        spawn_viewer: Set by ``--rerun-connect`` without an address (and no ``--headless``).
        blueprint: Send the viewer layout (``--no-blueprint``: no; another process of the same
            recording sends it: with several layouts in one merged file the viewer's choice is
            not reliable).
    """

    save_path: Path | None = None
    connect_url: str | None = None
    headless: bool = False
    recording_id: str | None = None
    application_id: str = APPLICATION_ID
    spawn_viewer: bool = False
    blueprint: bool = True

    @property
    def wanted(self) -> bool:
        """Whether any recording is asked for (else :func:`start` returns None)."""
        return self.save_path is not None or self.connect_url is not None

    def for_part(self, name: str, folder: Path | None = None) -> RecordingOptions:
        """The options of one process of a multi-process flight: same recording id, its own
        part file ``<folder>/<name>.rrd`` when saving (merge them with :func:`merge_recordings`)."""
        save = None
        if self.save_path is not None or folder is not None:
            base = folder if folder is not None else Path(f"{self.save_path}.parts")
            save = Path(base) / f"{name}.rrd"
        return RecordingOptions(save_path=save, connect_url=self.connect_url, headless=True,
                                recording_id=self.recording_id or new_recording_id(),
                                application_id=self.application_id, spawn_viewer=False, blueprint=self.blueprint)


    def cli_args(self) -> list[str]:
        """The flags of :func:`add_recording_args` that give these options to a child process
        (``python -m mav_sat.sitl ... + opts.for_part("sitl", d).cli_args()``)."""
        out: list[str] = []
        if self.save_path is not None:
            out += ["--save", str(self.save_path)]
        if self.connect_url is not None:
            out += ["--rerun-connect", self.connect_url]
        if self.headless:
            out.append("--headless")
        if self.recording_id is not None:
            out += ["--recording-id", self.recording_id]
        if not self.blueprint:
            out.append("--no-blueprint")
        return out


def new_recording_id() -> str:
    """A fresh recording id (a UUIDv4, what rerun itself uses) to hand to every process."""
    return str(uuid.uuid4())


def normalise_connect_url(text: str) -> str:
    """``9876`` / ``HOST:PORT`` / ``rerun+http://HOST:PORT/proxy`` -> the full gRPC proxy URL."""
    t = text.strip()
    if t.isdigit():
        return f"rerun+http://127.0.0.1:{int(t)}/proxy"
    if "://" not in t:
        host, _, port = t.rpartition(":")
        if not host or not port.isdigit():
            raise UsageError(f"--rerun-connect must be PORT, HOST:PORT or rerun+http://HOST:PORT/proxy, got {text!r}")
        return f"rerun+http://{host}:{int(port)}/proxy"
    if not t.startswith(("rerun://", "rerun+http://", "rerun+https://")) or not t.rstrip("/").endswith("/proxy"):
        raise UsageError(f"--rerun-connect URL must look like rerun+http://HOST:PORT/proxy, got {text!r}")
    return t


def add_recording_args(parser: argparse.ArgumentParser) -> None:
    """Add rerun's flags, in rerun's own style, to a command's parser (in a group "recording")."""
    g = parser.add_argument_group(
        "recording (rerun)",
        "nothing is recorded unless --save or --rerun-connect is given; processes of one flight share "
        "--recording-id")
    g.add_argument("--save", type=Path, default=None, metavar="FILE.rrd",
                   help="write the recording (this process's part of it) to this .rrd file")
    g.add_argument("--rerun-connect", nargs="?", const=DEFAULT_CONNECT_URL, default=None, metavar="ADDR",
                   help="stream to a rerun viewer or 'rerun --serve-grpc' (PORT, HOST:PORT or "
                        f"rerun+http://HOST:PORT/proxy; default {DEFAULT_CONNECT_URL})")
    g.add_argument("--headless", action="store_true",
                   help="never start a viewer (with --rerun-connect and no ADDR, only connect)")
    g.add_argument("--recording-id", default=None, metavar="ID",
                   help="recording id shared by every process of one flight (default: a fresh one)")
    g.add_argument("--no-blueprint", dest="blueprint", action="store_false", default=argparse.SUPPRESS,
                   help="do not send the viewer layout (another process of the same recording sends it)")


def options_from_args(args: argparse.Namespace) -> RecordingOptions:
    """:class:`RecordingOptions` from the flags of :func:`add_recording_args`."""
    connect = getattr(args, "rerun_connect", None)
    url = normalise_connect_url(connect) if connect is not None else None
    headless = bool(getattr(args, "headless", False))
    rid = getattr(args, "recording_id", None)
    if rid is not None and not str(rid).strip():
        raise UsageError("--recording-id must not be empty")
    return RecordingOptions(save_path=getattr(args, "save", None), connect_url=url, headless=headless,
                            recording_id=rid, spawn_viewer=(connect == DEFAULT_CONNECT_URL and not headless),
                            blueprint=bool(getattr(args, "blueprint", True)))


def start(options: RecordingOptions | None, label: str = "") -> Recorder | None:
    """Open the recording ``options`` ask for; None when none is asked for.

    With None every hook is skipped by the caller (``if rec is not None: rec.log_...``), so
    a flight without a recording never touches rerun. rerun is imported here, not before.

    Args:
        label: entity-path prefix of everything this recorder logs ("" for a flight: ``map/...``;
            ``"sim"`` for a simulator episode: ``sim/map/...``).

    Raises:
        VizUnavailable: a recording was asked for but rerun-sdk is missing.
    """
    if options is None or not options.wanted:
        return None
    try:
        import rerun as rr
    except ImportError as exc:
        raise VizUnavailable(f"recording asked for (--save/--rerun-connect) but rerun-sdk is not installed: "
                             f"{_INSTALL_HINT}") from exc
    from mav_sat.viz.recorder import Recorder

    rid = options.recording_id or new_recording_id()
    stream = rr.RecordingStream(options.application_id, recording_id=rid)
    sinks: list[Any] = []
    if options.save_path is not None:
        path = Path(options.save_path)
        path.parent.mkdir(parents=True, exist_ok=True)
        sinks.append(rr.FileSink(str(path)))
    if options.connect_url is not None:
        if options.spawn_viewer:
            # Starts a viewer only if nothing listens on the default port, then streams to it.
            stream.spawn(connect=False, hide_welcome_screen=True)
        sinks.append(rr.GrpcSink(options.connect_url))
    stream.set_sinks(*sinks)
    log.info("rerun recording %s (application %s) -> %s", rid, options.application_id,
             ", ".join(filter(None, [str(options.save_path) if options.save_path else "",
                                     options.connect_url or ""])))
    return Recorder(stream, label=label, recording_id=rid, save_path=options.save_path,
                    send_blueprints=options.blueprint)


def rerun_executable() -> str:
    """The ``rerun`` CLI of this environment (beside the Python interpreter, else on PATH)."""
    beside = Path(sys.executable).parent / ("rerun.exe" if os.name == "nt" else "rerun")
    if beside.is_file():
        return str(beside)
    found = shutil.which("rerun")
    if found is None:
        raise VizUnavailable(f"the rerun CLI is not installed: {_INSTALL_HINT}")
    return found


def merge_recordings(parts: Sequence[str | os.PathLike[str]], out: str | os.PathLike[str],
                     timeout_s: float = 120.0) -> Path:
    """Merge per-process ``.rrd`` parts of one recording id into one ``.rrd`` (atomically).

    Uses ``rerun rrd optimize`` (a merge that also compacts the many one-row chunks a live
    logger writes, about 3.5x smaller for a flight than ``rerun rrd merge``): chunks of the
    same recording id end up in one recording, the blueprint stores are kept, and a part that
    lacks its footer (a process that was killed) is still read. The result passes
    ``rerun rrd verify``.

    Let exactly one part carry the layout (the others record with ``--no-blueprint``): with
    several, which one the viewer shows depends on the chunk order of the merged file, which
    rerun 0.41 does not keep stable.
    """
    srcs = [str(p) for p in parts]
    if not srcs:
        raise ValueError("merge_recordings: no parts to merge")
    missing = [p for p in srcs if not Path(p).is_file()]
    if missing:
        raise FileNotFoundError(f"merge_recordings: missing part(s) {missing}")
    dst = Path(out)
    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = dst.with_name(f".{dst.name}.{os.getpid()}.tmp.rrd")
    try:
        proc = subprocess.run([rerun_executable(), "rrd", "optimize", "--continue-on-error", *srcs, "-o", str(tmp)],
                              capture_output=True, text=True, timeout=timeout_s)
        if proc.returncode != 0 or not tmp.is_file():
            raise RuntimeError(f"rerun rrd optimize (merge) failed ({proc.returncode}): {proc.stderr.strip()[-2000:]}")
        os.replace(tmp, dst)
    finally:
        if tmp.exists():
            tmp.unlink()
    return dst


def verify_recording(path: str | os.PathLike[str], timeout_s: float = 60.0) -> None:
    """Run ``rerun rrd verify`` on ``path``; raise ``RuntimeError`` with its output if it fails."""
    proc = subprocess.run([rerun_executable(), "rrd", "verify", str(path)], capture_output=True, text=True,
                          timeout=timeout_s)
    if proc.returncode != 0:
        raise RuntimeError(f"rerun rrd verify {path} failed: {(proc.stdout + proc.stderr).strip()[-2000:]}")
