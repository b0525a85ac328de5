"""What an autopilot's own flight log says, independent of its format: :class:`FlightLog`.

Both readers (:mod:`mav_sat.flightlog.ulog` for PX4, :mod:`mav_sat.flightlog.dataflash` for
ArduPilot) fill the same record, so the aligner, the figures and the recording never look at a
format again.

Time: every ``t_s`` is the autopilot's **boot clock** in seconds (PX4 ``hrt_absolute_time``, ArduPilot
``TimeUS``: microseconds since boot, run with simulated time in SITL); it is the clock of the
``time_boot_ms`` the autopilot puts in its MAVLink messages, which the controller takes as its own
(``mav_sat.onboard.link.base``). ``boot_utc_s`` maps it to UTC: ``utc = boot_utc_s + t_s``.

Frames: positions are geodetic (``lat_deg``, ``lon_deg``, ``alt_m`` AMSL: the estimate as the
autopilot's EKF gives it globally); setpoints and the local estimate are local NED (m) about the
EKF origin ``ekf_origin`` (lat, lon, alt AMSL), as the autopilot holds them. Attitude: roll, pitch,
yaw in degrees (yaw from north, clockwise).

Imports: numpy and the standard library only.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from mav_sat.errors import UserError

__all__ = ["FlightLog", "FlightLogError", "Series", "TimedEvent"]


class FlightLogError(UserError, ValueError):
    """A flight log that cannot be used: truncated, foreign, of another vehicle or another day
    (one line, exit 2)."""


@dataclass(frozen=True)
class Series:
    """Samples on the boot clock: ``t_s`` (n,) increasing and, per field, an (n,) array."""

    t_s: np.ndarray
    fields: dict[str, np.ndarray]

    def __post_init__(self) -> None:
        n = self.t_s.shape[0]
        for name, v in self.fields.items():
            if v.shape[0] != n:
                raise ValueError(f"series field {name!r} has {v.shape[0]} samples, the time {n}")

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    def __getitem__(self, name: str) -> np.ndarray:
        return self.fields[name]

    @classmethod
    def empty(cls, *names: str) -> Series:
        return cls(np.zeros(0), {n: np.zeros(0) for n in names})

    def between(self, t0_s: float, t1_s: float) -> Series:
        keep = (self.t_s >= t0_s) & (self.t_s <= t1_s)
        return Series(self.t_s[keep], {k: v[keep] for k, v in self.fields.items()})

    def at(self, t_s: np.ndarray, name: str) -> np.ndarray:
        """``name`` linearly interpolated at ``t_s`` (NaN outside the samples)."""
        if len(self) == 0:
            return np.full(np.shape(t_s), np.nan)
        return np.interp(t_s, self.t_s, self.fields[name], left=np.nan, right=np.nan)


@dataclass(frozen=True)
class TimedEvent:
    """Something the autopilot logged at ``t_s`` (boot clock): a mode, an arming, a failsafe."""

    t_s: float
    kind: Literal["mode", "armed", "disarmed", "failsafe", "text"]
    text: str


@dataclass
class FlightLog:
    """One autopilot's flight log, read by its own library.

    Attributes:
        path: the file.
        autopilot: ``px4`` or ``ardupilot``.
        sysid: the MAVLink system id the autopilot flew with (PX4 ``MAV_SYS_ID``, ArduPilot
            ``SYSID_THISMAV``), or None if the log does not say.
        boot_utc_s: UTC (UNIX s) at boot-clock 0, or None; ``utc_source`` says where it came from.
        t_first_s, t_last_s: the log's span on the boot clock.
        ekf_origin: the EKF origin (lat_deg, lon_deg, alt_m AMSL) of the local frame, or None.
        position: the estimate: ``lat_deg``, ``lon_deg``, ``alt_m`` (AMSL).
        local: the estimate in the local frame: ``north_m``, ``east_m``, ``down_m`` (about ``ekf_origin``).
        velocity: ``vn_m_s``, ``ve_m_s``, ``vd_m_s`` (NED).
        attitude: ``roll_deg``, ``pitch_deg``, ``yaw_deg``.
        setpoints: position setpoints as the autopilot received them: ``north_m``, ``east_m``,
            ``down_m`` about ``ekf_origin`` (PX4 ``trajectory_setpoint`` while in OFFBOARD; ArduPilot
            ``GUIP``, the GUIDED target).
        setpoint_receipts: boot times (s) at which the autopilot logged a received offboard
            setpoint (PX4 ``offboard_control_mode``, which the logger keeps at most every 0.1 s;
            ArduPilot ``GUIP``, logged on each new target).
        truth: the simulator's own state inside the autopilot, if logged (PX4 SIH
            ``vehicle_global_position_groundtruth``, ArduPilot SITL ``SIM``): ``lat_deg``,
            ``lon_deg``, ``alt_m``.
        battery: ``voltage_v``, ``remaining`` (0..1, NaN if unknown).
        vibration: ``accel_m_s2``, the autopilot's own vibration metric of its first IMU (PX4
            ``vehicle_imu_status.accel_vibration_metric``; ArduPilot ``VIBE``, the largest of
            ``VibeX/Y/Z``): the two are computed differently, ``vibration_source`` says which.
        modes: each mode change (``kind`` "mode", ``text`` the mode's name).
        arming: each arming and disarming (``kind`` "armed" / "disarmed").
        failsafes: failsafe events (``kind`` "failsafe").
        messages: the autopilot's text messages (``kind`` "text").
        offboard_loss_timeout_s: PX4's ``COM_OF_LOSS_T`` (s), None elsewhere (ArduPilot's GUIDED
            targets never time out).
        position_frame: one line naming the frame of ``position`` / ``local`` / ``setpoints``.
        time_base: one line naming the boot clock and where ``boot_utc_s`` came from.
    """

    path: Path
    autopilot: Literal["px4", "ardupilot"]
    sysid: int | None
    boot_utc_s: float | None
    utc_source: str
    t_first_s: float
    t_last_s: float
    ekf_origin: tuple[float, float, float] | None
    position: Series
    local: Series
    velocity: Series
    attitude: Series
    setpoints: Series
    setpoint_receipts: np.ndarray
    truth: Series
    battery: Series
    modes: list[TimedEvent] = field(default_factory=list)
    arming: list[TimedEvent] = field(default_factory=list)
    failsafes: list[TimedEvent] = field(default_factory=list)
    messages: list[TimedEvent] = field(default_factory=list)
    vibration: Series = field(default_factory=lambda: Series.empty("accel_m_s2"))
    vibration_source: str = ""
    offboard_loss_timeout_s: float | None = None
    position_frame: str = ""
    time_base: str = ""

    def armed_spans(self) -> list[tuple[float, float]]:
        """``(t_armed_s, t_disarmed_s)`` of each armed span (the log's end if never disarmed)."""
        out: list[tuple[float, float]] = []
        start: float | None = None
        for ev in self.arming:
            if ev.kind == "armed" and start is None:
                start = ev.t_s
            elif ev.kind == "disarmed" and start is not None:
                out.append((start, ev.t_s))
                start = None
        if start is not None:
            out.append((start, self.t_last_s))
        return out

    def utc_span(self) -> tuple[float, float] | None:
        """The log's span in UTC (UNIX s), or None without a UTC time base."""
        if self.boot_utc_s is None:
            return None
        return self.boot_utc_s + self.t_first_s, self.boot_utc_s + self.t_last_s

    def mode_at(self, t_s: float) -> str | None:
        """The mode the autopilot was in at boot time ``t_s`` (None before the first)."""
        name = None
        for ev in self.modes:
            if ev.t_s > t_s:
                break
            name = ev.text
        return name


def transitions(t_s: np.ndarray, values: np.ndarray) -> list[tuple[float, int]]:
    """``(t, value)`` at the first sample and wherever ``values`` changes."""
    out: list[tuple[float, int]] = []
    prev: int | None = None
    for t, v in zip(t_s.tolist(), values.tolist(), strict=True):
        if prev is None or int(v) != prev:
            out.append((float(t), int(v)))
            prev = int(v)
    return out
