"""The pymavlink backend's requests that are more than one command (:mod:`mav_sat.onboard.link.requests`):
the first HEARTBEAT, parameter reads and writes (PARAM_REQUEST_READ / PARAM_SET, sent again
until answered, bounded) and PX4's offboard start (a setpoint stream, then the switch).

Every message leaves through the link's pymavlink connection (``link.conn.mav.*_send``).
Imports: the standard library and ``mav_sat.onboard.link`` only.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

from mav_sat.onboard.link.errors import LinkError
from mav_sat.onboard.link.modes import APM_GUIDED, PX4
from mav_sat.onboard.link.requests import CommandRequest, Pending
from mav_sat.onboard.link.state import encode_param_value

__all__ = ["Offboard", "ParamRead", "ParamSet"]


#: PARAM_REQUEST_READ / PARAM_SET are sent again this often while unanswered (wall s).
PARAM_RESEND_S = 0.5


class ParamRead(Pending):
    """PARAM_REQUEST_READ for each name, again for the missing ones every PARAM_RESEND_S, until
    all came or ``timeout_s``: then done with those that came (the others left out)."""

    def __init__(self, link: Any, names: tuple[str, ...], timeout_s: float) -> None:
        super().__init__("parameters " + ", ".join(names))
        self.link, self.names = link, tuple(names)
        for n in self.names:
            link.state.params.pop(n, None)
        self.deadline_wall_s = time.monotonic() + timeout_s
        self.next_wall_s = -math.inf
        self.service(time.monotonic())

    def service(self, now_wall_s: float) -> None:
        if self.done:
            return
        s = self.link.state
        missing = [n for n in self.names if n not in s.params]
        if not missing or now_wall_s >= self.deadline_wall_s:
            self.finish({n: s.params[n] for n in self.names if n in s.params})
            return
        if now_wall_s >= self.next_wall_s:
            for n in missing:
                self.link.conn.mav.param_request_read_send(s.sysid, 1, n.encode("ascii"), -1)
                self.link.sent["PARAM_REQUEST_READ"] += 1
            self.sends += 1
            self.next_wall_s = now_wall_s + PARAM_RESEND_S


class ParamSet(Pending):
    """PARAM_SET (its type read first when unknown), again every PARAM_RESEND_S until PARAM_VALUE
    shows each value; fails naming those not confirmed within ``timeout_s``."""

    def __init__(self, link: Any, values: dict[str, float], timeout_s: float) -> None:
        super().__init__("setting " + ", ".join(values))
        self.link, self.values, self.timeout_s = link, dict(values), timeout_s
        unknown = tuple(n for n in values if n not in link.state.param_types)
        self.reading: Pending | None = ParamRead(link, unknown, timeout_s) if unknown else None
        self.deadline_wall_s = math.inf
        self.next_wall_s = -math.inf
        self.service(time.monotonic())

    def service(self, now_wall_s: float) -> None:
        if self.done:
            return
        s = self.link.state
        if self.reading is not None:
            self.reading.service(now_wall_s)
            if not self.reading.done:
                return
            self.reading = None
            absent = [n for n in self.values if n not in s.param_types]
            if absent:
                self.fail(LinkError(f"system {s.sysid} has no parameter(s) {', '.join(absent)} (no PARAM_VALUE "
                                    "for them)"))
                return
        if self.deadline_wall_s == math.inf:
            self.deadline_wall_s = now_wall_s + self.timeout_s
        todo = {n: v for n, v in self.values.items()
                if not math.isclose(s.params.get(n, math.nan), v, rel_tol=1e-6, abs_tol=1e-6)}
        if not todo:
            self.finish()
            return
        if now_wall_s >= self.deadline_wall_s:
            left = ", ".join(f"{n} = {v:g}" for n, v in todo.items())
            self.fail(LinkError(f"system {s.sysid} did not confirm {left} within {self.timeout_s} s (PARAM_SET)"))
            return
        if now_wall_s >= self.next_wall_s:
            for n, v in todo.items():
                t = s.param_types[n]
                self.link.conn.mav.param_set_send(s.sysid, 1, n.encode("ascii"),
                                                  encode_param_value(v, t, self.link.flavour == PX4), t)
                self.link.sent["PARAM_SET"] += 1
            self.sends += 1
            self.next_wall_s = now_wall_s + PARAM_RESEND_S


#: PX4 wants a setpoint stream (> 2 Hz) before OFFBOARD: this long of it first (wall s) ...
OFFBOARD_PRESTREAM_S = 0.6
#: ... at this period (wall s); the switch is asked again until this bound (wall s).
OFFBOARD_STREAM_PERIOD_S = 0.05
OFFBOARD_BOUND_S = 5.0


class Offboard(Pending):
    """PX4 offboard start: the target streams every OFFBOARD_STREAM_PERIOD_S from the first poll
    on; after OFFBOARD_PRESTREAM_S the switch to OFFBOARD (two copies a try) is asked, again
    after a refusal or silence, until OFFBOARD_BOUND_S; the stream goes on meanwhile."""

    def __init__(self, link: Any, send: Callable[[], None]) -> None:
        super().__init__("offboard")
        self.link, self.send = link, send
        now = time.monotonic()
        self.switch_wall_s = now + OFFBOARD_PRESTREAM_S
        self.deadline_wall_s = now + OFFBOARD_PRESTREAM_S + OFFBOARD_BOUND_S
        self.next_send_wall_s = -math.inf
        self.mode: CommandRequest | None = None
        self.service(now)

    def service(self, now_wall_s: float) -> None:
        if self.done:
            return
        if now_wall_s >= self.next_send_wall_s:
            self.send()
            self.next_send_wall_s = now_wall_s + OFFBOARD_STREAM_PERIOD_S
        if now_wall_s < self.switch_wall_s:
            return
        if self.mode is not None and self.mode.done:
            if self.mode.error is None:
                self.finish()
                return
            if now_wall_s >= self.deadline_wall_s:
                self.fail(self.mode.error)
                return
            self.mode = None
        if self.mode is None:
            self.mode = self.link.request_mode(6, 0, APM_GUIDED, max_sends=2)
            self.sends += 1

    def cancel(self) -> None:
        if self.mode is not None:
            self.mode.cancel()
        super().cancel()
