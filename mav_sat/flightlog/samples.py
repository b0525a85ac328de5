"""Small flight logs from real firmware: one short armed flight, trimmed to what the readers use.

:func:`fly_sample` starts one autopilot (``mav_sat.experiments.harness.firmware``) in a network namespace of its
own, flies ``mav-sat fly --start now --steps K`` on it with a recording (``uav_0.rrd``), lets the
controller land, stops the autopilot and keeps its log; :func:`trim_ulog` / :func:`trim_dataflash`
make a copy with only the topics / messages :mod:`~mav_sat.flightlog.ulog` and
:mod:`~mav_sat.flightlog.dataflash` read, the fast ones thinned to ``rate_hz``, written with the
formats' own libraries (pyulog's ``write_ulog``; DataFlash messages copied byte for byte from
pymavlink's ``DFReader``). The checked-in samples (tests/data/flightlog/README.md) and the
firmware-tier tests are made with them.

Imports: the standard library, numpy, :mod:`mav_sat.experiments`; pyulog / pymavlink inside the functions.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["SAMPLE_AREA_ORIGIN", "Sample", "fly_sample", "trim_dataflash", "trim_ulog"]

REPO_ROOT = Path(__file__).resolve().parents[2]
#: The area origin of the samples (PX4 SIH's default home); the vehicle's home is the agent start.
SAMPLE_AREA_ORIGIN = (47.397742, 8.545594, 488.0)
#: ULog topics kept at full rate in a trimmed copy (their timing is what the figures measure).
ULOG_FULL_RATE = ("vehicle_status", "failsafe_flags", "offboard_control_mode", "trajectory_setpoint")


@dataclass(frozen=True)
class Sample:
    """A short flight: the controller's recording, the autopilot's log, and how it went."""

    recording: Path
    log: Path
    stack: str
    fly_exit_code: int | None
    wall_s: float


def fly_sample(stack: str, out_dir: Path, instance: int, steps: int = 6, speedup: float = 1.0,
               timeout_s: float = 240.0, policy: Path | None = None) -> Sample:
    """Fly one short flight on ``stack`` (``px4-sih`` / ``arducopter``) at ``instance``; the recording and
    the untrimmed log go to ``out_dir`` (``uav_0.rrd``, ``uav_0.ulg|.bin``). Bounded by ``timeout_s``."""
    from mav_sat.experiments.harness.firmware import FirmwareInstance, find_firmware
    from mav_sat.experiments.harness.netns import NetNamespace, stop_process
    from mav_sat.flightlog.files import keep_logs
    from mav_sat.learning.scenario import Scenario
    from mav_sat.onboard.frames import GeodeticOrigin, area_to_geodetic

    fw, why = find_firmware(stack)
    if fw is None:
        raise RuntimeError(why)
    out_dir.mkdir(parents=True, exist_ok=True)
    sc = Scenario(n_agents=4)
    home = tuple(float(v) for v in area_to_geodetic(*sc.agent_start_m, 0.0, GeodeticOrigin(*SAMPLE_AREA_ORIGIN)))
    origin_arg = ",".join(repr(v) for v in SAMPLE_AREA_ORIGIN)
    rec = out_dir / "uav_0.rrd"
    start_wall_s = time.monotonic()
    with NetNamespace() as ns:
        inst = FirmwareInstance(fw, ns, instance, speedup=speedup, home=home, sysid_override=1,  # type: ignore[arg-type]
                                workdir=out_dir / f"work_{stack}")
        inst.start()
        code = None
        try:
            argv = [sys.executable, "-m", "mav_sat.cli", "fly", "--policy",
                    str(policy or REPO_ROOT / "policies" / "n4_d.npz"), "--agent", "0",
                    "--autopilot", inst.companion_url, "--swarm", "none", "--ranging", "none", "--start", "now",
                    "--steps", str(steps), "--altitude-m", "10", f"--area-origin={origin_arg}", "--json",
                    "--arm", "--set-failsafe-params",  # the go; the lost-companion failsafe its checks ask for
                    "--save", str(rec)]
            env = {**os.environ, "PYTHONPATH": str(REPO_ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
            with open(out_dir / "fly.log", "w") as err:
                fly = ns.popen(argv, cwd=REPO_ROOT, env=env, stdout=subprocess.DEVNULL, stderr=err)
                try:
                    code = fly.wait(timeout=timeout_s)
                except subprocess.TimeoutExpired:
                    stop_process(fly, 10.0)
        finally:
            inst.stop(timeout_s=10.0, keep_workdir=True)
        work = out_dir / f"work_{stack}"
        kept = keep_logs(work, stack, out_dir, "uav_0")
        shutil.rmtree(work, ignore_errors=True)
    if not kept:
        raise RuntimeError(f"{stack} wrote no flight log (fly exit code {code}; see {out_dir / 'fly.log'})")
    return Sample(recording=rec, log=kept[0], stack=stack, fly_exit_code=code, wall_s=time.monotonic() - start_wall_s)


def _thin(t_s: np.ndarray, rate_hz: float) -> np.ndarray:
    """Indices keeping at most one sample per ``1 / rate_hz`` s."""
    slot = np.floor(t_s * rate_hz).astype(np.int64)
    return np.nonzero(np.concatenate([[True], np.diff(slot) > 0]))[0]


def trim_ulog(src: Path, dst: Path, rate_hz: float = 10.0) -> Path:
    """``src`` with only :data:`mav_sat.flightlog.ulog.TOPICS`, all but :data:`ULOG_FULL_RATE` thinned to
    ``rate_hz``, written with pyulog."""
    from pyulog import ULog

    from mav_sat.flightlog.ulog import TOPICS

    ulog = ULog(str(src), message_name_filter_list=list(TOPICS))
    for d in ulog.data_list:
        if d.name in ULOG_FULL_RATE:
            continue
        keep = _thin(np.asarray(d.data["timestamp"], dtype=np.float64) * 1e-6, rate_hz)
        d.data = {k: v[keep] for k, v in d.data.items()}
    dst.parent.mkdir(parents=True, exist_ok=True)
    ulog.write_ulog(str(dst))
    return dst


def trim_dataflash(src: Path, dst: Path, rate_hz: float = 10.0) -> Path:
    """``src`` with only the formats and :data:`mav_sat.flightlog.dataflash.MESSAGES` (POS, XKF1, ATT, SIM,
    BAT, VIBE thinned to ``rate_hz``; XKF1 of core 0 and VIBE of IMU 0 only), each message copied as its own bytes."""
    from pymavlink import DFReader

    from mav_sat.flightlog.dataflash import MESSAGES

    thin = {"POS", "XKF1", "ATT", "SIM", "BAT", "VIBE"}
    keep_types = set(MESSAGES) | {"FMT", "FMTU", "UNIT", "MULT"}
    reader = DFReader.DFReader_binary(str(src), zero_time_base=True)
    last_slot: dict[str, int] = {}
    out = bytearray()
    while True:
        m = reader.recv_msg()
        if m is None:
            break
        kind = m.get_type()
        if kind not in keep_types:
            continue
        if (kind == "XKF1" and getattr(m, "C", 0) != 0) or (kind == "VIBE" and getattr(m, "IMU", 0) != 0):
            continue
        if kind in thin:
            slot = int(m.TimeUS * 1e-6 * rate_hz)
            if last_slot.get(kind) == slot:
                continue
            last_slot[kind] = slot
        out += m.get_msgbuf()
    dst.parent.mkdir(parents=True, exist_ok=True)
    dst.write_bytes(bytes(out))
    return dst
