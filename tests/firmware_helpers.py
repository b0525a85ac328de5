"""Small pymavlink helpers shared by the real-firmware tests (no assertions here; every wait bounded)."""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable
from typing import Any

from pymavlink import mavutil

M = mavutil.mavlink


def request_interval(conn: Any, msg_id: int, rate_hz: float, timeout_s: float = 5.0) -> int | None:
    """MAV_CMD_SET_MESSAGE_INTERVAL (511) for ``msg_id``; the COMMAND_ACK result, or None if none came."""
    interval_us = -1 if rate_hz == 0 else int(1e6 / rate_hz)
    return command_long(conn, M.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, interval_us, timeout_s=timeout_s)


def command_long(conn: Any, command: int, *params: float, timeout_s: float = 5.0, resend_s: float = 1.0) -> int | None:
    """Send COMMAND_LONG (re-sent every ``resend_s``) until its COMMAND_ACK comes; the result, or None."""
    p = [float(x) for x in params] + [0.0] * (7 - len(params))
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        conn.mav.command_long_send(conn.target_system, conn.target_component, command, 0, *p)
        resend_at = min(deadline, time.monotonic() + resend_s)
        while time.monotonic() < resend_at:
            ack = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=max(0.01, resend_at - time.monotonic()))
            if ack is not None and ack.command == command:
                if ack.result == M.MAV_RESULT_IN_PROGRESS:
                    continue
                return int(ack.result)
    return None


def collect(conn: Any, seconds: float, types: Iterable[str] | None = None) -> list[Any]:
    """Every message (of ``types``, if given) that arrives in the next ``seconds`` of wall time."""
    wanted = set(types) if types is not None else None
    out = []
    end = time.monotonic() + seconds
    while (left := end - time.monotonic()) > 0:
        msg = conn.recv_match(blocking=True, timeout=min(left, 0.5))
        if msg is not None and (wanted is None or msg.get_type() in wanted):
            out.append(msg)
    return out


def wait_for(conn: Any, type_: str, timeout_s: float, pred: Callable[[Any], bool] = lambda m: True,
             tick: Callable[[], None] | None = None) -> Any:
    """The first ``type_`` message that satisfies ``pred`` within ``timeout_s``, or None.

    ``tick`` runs about every 0.05 s while waiting (e.g. to keep streaming setpoints).
    """
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if tick is not None:
            tick()
        msg = conn.recv_match(type=type_, blocking=True, timeout=0.05)
        if msg is not None and pred(msg):
            return msg
    return None


def armed(hb: Any) -> bool:
    return bool(hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)


def offset_m(lat0_e7: int, lon0_e7: int, north_m: float, east_m: float) -> tuple[int, int]:
    """(lat, lon) in degE7 of the point ``north_m``/``east_m`` from (lat0, lon0) (spherical, metre-level)."""
    r = 6378137.0
    lat = lat0_e7 + north_m / r * 180 / math.pi * 1e7
    lon = lon0_e7 + east_m / (r * math.cos(math.radians(lat0_e7 / 1e7))) * 180 / math.pi * 1e7
    return int(round(lat)), int(round(lon))


def horizontal_m(lat_a_e7: int, lon_a_e7: int, lat_b_e7: int, lon_b_e7: int) -> float:
    """Horizontal distance in metres between two degE7 points (equirectangular; fine below a few km)."""
    r = 6378137.0
    dlat = math.radians((lat_b_e7 - lat_a_e7) / 1e7)
    dlon = math.radians((lon_b_e7 - lon_a_e7) / 1e7) * math.cos(math.radians(lat_a_e7 / 1e7))
    return r * math.hypot(dlat, dlon)


def send_global_target(conn: Any, lat_e7: int, lon_e7: int, rel_alt_m: float) -> None:
    """Position-only SET_POSITION_TARGET_GLOBAL_INT in frame 6 (MAV_FRAME_GLOBAL_RELATIVE_ALT_INT).

    type_mask 0x0DF8: ignore velocity, acceleration, yaw and yaw rate; use lat, lon, alt only.
    """
    conn.mav.set_position_target_global_int_send(
        0, conn.target_system, conn.target_component, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 0x0DF8,
        lat_e7, lon_e7, rel_alt_m, 0, 0, 0, 0, 0, 0, 0, 0)
