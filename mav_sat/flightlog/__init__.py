"""The autopilot's own flight log beside the controller's belief.

PX4 ULog (``.ulg``, read with pyulog: the ``logs`` extra) and ArduPilot DataFlash (``.bin``, read with
pymavlink's ``DFReader``) into one :class:`~mav_sat.flightlog.model.FlightLog`; aligned onto a
recording's timeline (:mod:`~mav_sat.flightlog.align`); added to the recording beside the world's truth
and the controller's entities (:mod:`~mav_sat.flightlog.record`); the per-flight figures an operator
checks first (:mod:`~mav_sat.flightlog.figures`). ``mav-sat log`` and ``mav-sat mission --keep-logs``
use :func:`merge_flight_logs`. docs/flight-logs.md shows it on real PX4 SIH and ArduCopter missions.

API::

    log = read_flight_log("uav_0.ulg")                  # or .bin: chosen by the file's first bytes
    res = merge_flight_logs("flight.rrd", {"uav_0": "uav_0.ulg", ...}, area_origin=(lat, lon, alt))
    res.figures, res.alignments, res.figures_paths      # also written beside the recording

Imports: numpy and ``mav_sat`` at import time; pyulog, pymavlink and rerun only inside the functions.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mav_sat.flightlog.model import FlightLog, FlightLogError

__all__ = ["FlightLog", "FlightLogError", "MergeResult", "ULOG_MAGIC", "DATAFLASH_MAGIC", "merge_flight_logs",
           "read_flight_log"]

ULOG_MAGIC = b"ULog\x01\x12\x35"
#: A DataFlash message starts with these two bytes (``HEAD_BYTE1``, ``HEAD_BYTE2``); the first one is an FMT.
DATAFLASH_MAGIC = b"\xa3\x95"


def read_flight_log(path: str | Path) -> FlightLog:
    """Read a ULog or a DataFlash log, told apart by their first bytes (FlightLogError otherwise)."""
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            head = fh.read(8)
    except OSError as exc:
        raise FlightLogError(f"{path}: cannot read ({exc.strerror or exc})") from None
    if head.startswith(ULOG_MAGIC[:4]):
        from mav_sat.flightlog.ulog import read_ulog

        return read_ulog(path)
    if head.startswith(DATAFLASH_MAGIC):
        from mav_sat.flightlog.dataflash import read_dataflash

        return read_dataflash(path)
    raise FlightLogError(f"{path}: neither a PX4 ULog nor an ArduPilot DataFlash log (first bytes {head[:4]!r})")


@dataclass
class MergeResult:
    """What :func:`merge_flight_logs` did: the recording written, each log's alignment, the figures."""

    recording: Path
    alignments: dict[str, dict[str, Any]]
    figures: dict[str, Any]
    figures_paths: tuple[Path, Path] | None


def merge_flight_logs(recording: str | Path, logs: Mapping[str, str | Path], area_origin: tuple[float, float, float],
                      out: str | Path | None = None, figures_stem: str | Path | None = None,
                      sysids: Mapping[str, int] | None = None, focus: str | None = None,
                      area_m: tuple[float, float] | None = None) -> MergeResult:
    """Add each agent's autopilot log (``{"uav_0": path}``) to ``recording`` and write the figures.

    Every log is read and checked first (another vehicle, another day, no overlap in time:
    FlightLogError, nothing written). ``out`` defaults to ``recording`` (replaced atomically);
    ``figures_stem`` to ``<out without .rrd>.flightlog`` (``.json`` and ``.md``); ``sysids`` to the team's
    ``j + 1`` per ``uav_j``; ``area_m`` (area_x_m, area_y_m) to the area the recording draws (a lone
    controller's recording has none: then no distances to the sides).
    """
    from mav_sat.flightlog.align import align, area_tracks, check_log
    from mav_sat.flightlog.figures import team_figures, write_figures
    from mav_sat.flightlog.record import merge_logs_into_recording
    from mav_sat.flightlog.recording_view import read_view
    from mav_sat.onboard.frames import GeodeticOrigin

    src = Path(recording)
    view = read_view(src)
    if area_m is not None:
        view.area_m = area_m
    origin = GeodeticOrigin(*area_origin)
    read = {a: read_flight_log(p) for a, p in logs.items()}
    for a, log in read.items():
        want = (sysids or {}).get(a, int(a.rsplit("_", 1)[-1]) + 1 if a.rsplit("_", 1)[-1].isdigit() else None)
        check_log(log, view, a, want)
    tracks = {a: area_tracks(log, origin) for a, log in read.items()}
    alignments = {a: align(read[a], view, a, tracks[a]) for a in read}
    dst = Path(out) if out is not None else src
    merge_logs_into_recording(src, dst, read, tracks, alignments, view, focus=focus)
    figs = team_figures(read, tracks, alignments, view.area_m)
    stem = Path(figures_stem) if figures_stem is not None else dst.with_name(dst.stem + ".flightlog")
    paths = write_figures(figs, stem, f"Flight figures from the autopilots' own logs: {dst.name}")
    return MergeResult(recording=dst, alignments={a: al.summary() for a, al in alignments.items()}, figures=figs,
                       figures_paths=paths)
