"""The vehicle links' errors: what a link could not do, each saying what was expected, what
came, and what to check. Re-exported by :mod:`mav_sat.onboard.link.base`.

Standard library only.
"""

from __future__ import annotations

__all__ = ["CommandRefused", "LinkError", "LinkStopped", "NoHeartbeat"]


class LinkStopped(Exception):
    """A wait of the link (connect, wait_healthy) was ended by ``should_stop`` (a signal)."""


class LinkError(RuntimeError):
    """The link cannot do what was asked (no vehicle, command denied, timeout); the message
    says what was expected, what came, and what to check."""


class NoHeartbeat(LinkError):
    """No HEARTBEAT of the expected autopilot came within the connect timeout: there is no
    vehicle on the link (``mav-sat fly`` exits 4, mav_sat.errors.ExitCode.NO_VEHICLE)."""


class CommandRefused(LinkError):
    """The autopilot answered a command with a refusal.

    Attributes:
        what: the command ("arming", "takeoff", ...).
        result: the MAV_RESULT (pymavlink) or the backend's result name (mavsdk).
        retriable: a refusal that may pass later (MAV_RESULT TEMPORARILY_REJECTED, DENIED or
            FAILED: PX4 refuses arming for a few seconds after boot and after a landing while
            its pre-flight checks run; ArduPilot's failing pre-arm checks give FAILED).
    """

    def __init__(self, message: str, what: str, result: int | str, retriable: bool) -> None:
        super().__init__(message)
        self.what, self.result, self.retriable = what, result, retriable
