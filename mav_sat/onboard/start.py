"""The team start: how a ground station starts an episode on every companion at one instant.

No autopilot announces episodes, and each has its own boot clock, so the start comes from the
team: a ground station sends it over the swarm link (mesh radio; the sitl's hub on loopback),
stamped in UNIX time, and each companion maps that instant onto its own autopilot's clock
(:class:`UnixClockMap`, from the autopilot's SYSTEM_TIME).

Wire format (one COMMAND_INT, built by pymavlink's ``command_int_send``, never by hand):

=================  ==========================================================================
target             system 0, component 0 (every companion)
command            ``TEAM_START_CMD`` = MAV_CMD_USER_1 (31010), a command id MAVLink leaves
                   to users (no autopilot acts on it)
frame              MAV_FRAME_MISSION (2): the x/y fields are not coordinates
param1             episode number (an integer >= 0, exact in float32 below 2**24)
param2             decision period dt (s) the start assumes (0: the policy's own)
x                  start time, whole UNIX seconds, as uint32 carried in int32 (good to 2106)
y                  microseconds of the start time (0 .. 999999)
=================  ==========================================================================

A companion that takes it answers COMMAND_ACK (command 31010, MAV_RESULT_ACCEPTED) to the
sender, so ``mav-sat start`` knows who has it and re-sends until all have (or its time runs out).
The same start sent again (same episode and instant) is the same start: receivers keep the first.

Imports: the standard library only (pymavlink objects are passed in).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

__all__ = ["TEAM_START_CMD", "MAV_FRAME_MISSION", "TeamStart", "UnixClockMap", "decode_team_start",
           "send_team_start", "ack_team_start"]

TEAM_START_CMD = 31010  # MAV_CMD_USER_1
MAV_FRAME_MISSION = 2
MAV_RESULT_ACCEPTED = 0
#: Largest episode number a float32 param1 carries exactly.
MAX_EPISODE = 2**24 - 1


@dataclass(frozen=True)
class TeamStart:
    """An episode start for the whole team.

    Attributes:
        episode: episode number (>= 0).
        start_unix_s: the instant decision 1 is taken, UNIX time (s).
        dt_s: decision period the sender assumes (s); 0 means the policy's own.
    """

    episode: int
    start_unix_s: float
    dt_s: float = 0.0

    def __post_init__(self) -> None:
        if not (isinstance(self.episode, int) and 0 <= self.episode <= MAX_EPISODE):
            raise ValueError(f"team start: episode must be an integer in 0..{MAX_EPISODE}, got {self.episode!r}")
        if not (math.isfinite(self.start_unix_s) and 0 < self.start_unix_s < 2**32):
            raise ValueError(f"team start: start time must be UNIX seconds in (0, 2**32), got {self.start_unix_s!r}")
        if not (math.isfinite(self.dt_s) and self.dt_s >= 0):
            raise ValueError(f"team start: dt must be >= 0 s, got {self.dt_s!r}")

    def fields(self) -> tuple[int, int]:
        """``(x, y)`` of the COMMAND_INT: whole seconds (uint32 in an int32) and microseconds."""
        whole = math.floor(self.start_unix_s)
        usec = min(999_999, int(round((self.start_unix_s - whole) * 1e6)))
        x = whole - 2**32 if whole >= 2**31 else whole
        return int(x), usec


def send_team_start(conn: Any, start: TeamStart, target_system: int = 0, target_component: int = 0) -> None:
    """Send ``start`` on the pymavlink connection ``conn`` (broadcast by default)."""
    x, y = start.fields()
    conn.mav.command_int_send(target_system, target_component, MAV_FRAME_MISSION, TEAM_START_CMD, 0, 0,
                              float(start.episode), float(start.dt_s), 0.0, 0.0, x, y, 0.0)


def decode_team_start(msg: Any) -> TeamStart | None:
    """The team start carried by ``msg`` (a pymavlink COMMAND_INT), or None if it is not a valid one."""
    if msg.get_type() != "COMMAND_INT" or msg.command != TEAM_START_CMD or msg.frame != MAV_FRAME_MISSION:
        return None
    ep, dt = float(msg.param1), float(msg.param2)
    if not (math.isfinite(ep) and ep == int(ep) and math.isfinite(dt)) or not 0 <= msg.y <= 999_999:
        return None
    try:
        return TeamStart(int(ep), (int(msg.x) & 0xFFFFFFFF) + int(msg.y) * 1e-6, dt)
    except ValueError:
        return None


def ack_team_start(conn: Any, msg: Any, result: int = MAV_RESULT_ACCEPTED) -> None:
    """Answer the team start ``msg`` with COMMAND_ACK addressed to its sender."""
    conn.mav.command_ack_send(TEAM_START_CMD, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())


class UnixClockMap:
    """UNIX time <-> the autopilot's boot clock, from its SYSTEM_TIME messages.

    ``SYSTEM_TIME`` pairs ``time_unix_usec`` (0 while the autopilot has no UNIX time: ArduPilot
    before GPS time) with ``time_boot_ms``. The latest valid pair gives the offset
    ``unix_s - boot_s``; real autopilots run their boot clock at real time, so an instant
    ``u`` in UNIX time is boot time ``u - offset``.
    """

    def __init__(self) -> None:
        self.offset_s: float | None = None
        self.samples = 0

    def update(self, time_unix_usec: int, time_boot_ms: int) -> bool:
        """Take one SYSTEM_TIME; False (ignored) when it carries no UNIX time."""
        if time_unix_usec <= 0:
            return False
        self.offset_s = time_unix_usec * 1e-6 - time_boot_ms * 1e-3
        self.samples += 1
        return True

    @property
    def ready(self) -> bool:
        return self.offset_s is not None

    def to_boot_s(self, unix_s: float) -> float:
        """Autopilot boot time (s) of UNIX instant ``unix_s``; ``RuntimeError`` before any SYSTEM_TIME."""
        if self.offset_s is None:
            raise RuntimeError("no SYSTEM_TIME with UNIX time from the autopilot yet")
        return unix_s - self.offset_s
