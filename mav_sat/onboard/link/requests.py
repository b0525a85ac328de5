"""Requests to the autopilot that are answered later: the link's non-blocking command API.

A request (connect, arm, take off, a mode, offboard, RTL, LAND, parameters) returns a
:class:`Pending` at once; the link advances it every time it is polled (``VehicleLink.poll``
calls :meth:`Pending.service` of every open request after reading what came), and the caller
looks at it on a later tick: ``done``, then ``error`` (a :class:`~mav_sat.onboard.link.base.LinkError`
with the reason, :class:`~mav_sat.onboard.link.base.CommandRefused` for a refusal) or ``value``.
Nothing here waits. :meth:`VehicleLink.wait` drives one to its end for tools and tests that may
block.

The command protocol (MAVLink's, ``mavlink-devguide/en/services/command.md``): a COMMAND_LONG
goes out with ``confirmation`` 0 and is matched by the COMMAND_ACK that carries its command id;
with no acknowledgement within ``ACK_TIMEOUT_S`` it is sent again with ``confirmation`` one
higher, at most ``MAX_SENDS`` times, and then fails with "no COMMAND_ACK ... after N sends". A
result IN_PROGRESS (5) is an answer that is not final: the request waits on, without repeating,
for up to ``IN_PROGRESS_TIMEOUT_S``. Neither firmware treats a copy with ``confirmation`` > 0
differently (PX4 copies it into its ``vehicle_command``, ``mavlink_receiver.cpp``, and acts on
every copy; ArduPilot turns a COMMAND_LONG into a COMMAND_INT, which has no such field,
in GCS_MAVLINK::handle_command_long): a repeat of a command whose first copy was accepted but
whose acknowledgement was lost is acted on again, so the requests that are not idempotent say
how they tell (a take-off refused because the vehicle is climbing already).

:class:`RequestQueue` is the part of every link that keeps its open requests, hands each
COMMAND_ACK to the request of its command id and advances them at every poll.

Imports: the standard library and ``mav_sat.onboard.link.errors`` (the backends bring the
MAVLink library).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

from mav_sat.onboard.link.errors import LinkError, LinkStopped

__all__ = ["ACK_TIMEOUT_S", "IN_PROGRESS_TIMEOUT_S", "MAX_SENDS", "MAV_RESULT_NAMES", "Pending", "CommandRequest",
           "Sequence", "answered", "failed", "Cancelled", "RequestQueue"]

#: A copy not acknowledged within this (wall s) is sent again ...
ACK_TIMEOUT_S = 1.0
#: ... at most this many copies in all (confirmation 0 .. MAX_SENDS - 1).
MAX_SENDS = 5
#: After a COMMAND_ACK IN_PROGRESS the final answer may take this long (wall s).
IN_PROGRESS_TIMEOUT_S = 10.0
MAV_RESULT_ACCEPTED, MAV_RESULT_IN_PROGRESS = 0, 5
MAV_RESULT_NAMES = {0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED", 4: "FAILED",
                    5: "IN_PROGRESS", 6: "CANCELLED"}
#: MAV_RESULT TEMPORARILY_REJECTED, DENIED, FAILED: refusals that may pass later.
RETRIABLE_RESULTS = (1, 2, 4)


class Cancelled(Exception):
    """A request given up by its caller (:meth:`Pending.cancel`)."""


class Pending:
    """A request under way. ``what`` names it in every message; ``done`` once it has an
    answer or gave up; then ``error`` (None: it succeeded) and ``value`` (what it returns).
    Subclasses override :meth:`service` (one step: send again, read what came; never waits)."""

    def __init__(self, what: str) -> None:
        self.what = what
        self.done = False
        self.error: Exception | None = None
        self.value: Any = None
        self.sends = 0  #: copies sent so far (commands), or requests (parameters)

    @property
    def ok(self) -> bool:
        return self.done and self.error is None

    def finish(self, value: Any = None) -> None:
        if not self.done:
            self.done, self.value = True, value

    def fail(self, error: Exception) -> None:
        if not self.done:
            self.done, self.error = True, error

    def service(self, now_wall_s: float) -> None:
        """Advance the request (the link calls it at every poll)."""

    def cancel(self) -> None:
        """Give the request up (nothing more is sent for it); its caller moved on."""
        self.fail(Cancelled(f"{self.what}: cancelled"))

    def result(self) -> Any:
        """The value of a finished request; raises its error (a bug to ask before ``done``)."""
        if not self.done:
            raise RuntimeError(f"{self.what}: asked for the result of a request still under way")
        if self.error is not None:
            raise self.error
        return self.value

    def __repr__(self) -> str:
        state = "pending" if not self.done else ("ok" if self.error is None else f"failed: {self.error}")
        return f"<{type(self).__name__} {self.what}: {state}, {self.sends} sent>"


def answered(what: str, fn: Callable[[], Any]) -> Pending:
    """A request answered at once: ``fn()``'s value, or the exception it raised (for a link
    whose answers are immediate, e.g. a test's double)."""
    p = Pending(what)
    try:
        p.finish(fn())
    except Exception as exc:  # noqa: BLE001 - the request's error, looked at by its caller
        p.fail(exc)
    return p


def failed(what: str, error: Exception) -> Pending:
    """A request that failed before anything was sent (the backend cannot do it)."""
    p = Pending(what)
    p.fail(error)
    return p


class CommandRequest(Pending):
    """One MAV_CMD under the command protocol (module docstring).

    Args:
        what: its name in messages ("arming", "takeoff", "mode GUIDED", ...).
        command: the MAV_CMD id (the COMMAND_ACK is matched by it).
        send: ``send(confirmation)`` puts one COMMAND_LONG copy on the wire.
        refused: ``refused(result, message)`` builds the error of a refusal (result != ACCEPTED).
        no_answer: ``no_answer(message)`` builds the error of a command never acknowledged.
        on_refusal: optional ``on_refusal(req, now_wall_s) -> bool``: called while a refusal is
            held back; True accepts the request after all, False keeps it pending (its own bound),
            None fails it with the refusal (a take-off refused because it is climbing already).
        ack_timeout_s, max_sends: the repeat rule.
        now_wall_s: the time of the first copy (``time.monotonic()`` by default).
    """

    def __init__(self, what: str, command: int, send: Callable[[int], None],
                 refused: Callable[[int, str], Exception], no_answer: Callable[[str], Exception],
                 on_refusal: Callable[[Any, float], bool | None] | None = None,
                 ack_timeout_s: float = ACK_TIMEOUT_S, max_sends: int = MAX_SENDS,
                 now_wall_s: float | None = None) -> None:
        super().__init__(what)
        self.command = command
        self._send = send
        self._refused = refused
        self._no_answer = no_answer
        self._on_refusal = on_refusal
        self.ack_timeout_s = ack_timeout_s
        self.max_sends = max_sends
        self.first_wall_s = time.monotonic() if now_wall_s is None else now_wall_s
        self.next_wall_s = -math.inf
        self.results: list[int] = []  #: every COMMAND_ACK result that came for it, in order
        self.refusal: Exception | None = None
        self.refused_wall_s = math.inf  #: when the refusal came
        self._send_copy(self.first_wall_s)

    def _send_copy(self, now: float) -> None:
        self._send(self.sends)  # confirmation = how many copies went before
        self.sends += 1
        self.next_wall_s = now + self.ack_timeout_s

    def on_ack(self, result: int, now_wall_s: float) -> None:
        """A COMMAND_ACK with this request's command id came."""
        if self.done:
            return
        self.results.append(int(result))
        if result == MAV_RESULT_IN_PROGRESS:  # answered, not final: wait on without repeating
            self.next_wall_s = now_wall_s + IN_PROGRESS_TIMEOUT_S
            return
        if result == MAV_RESULT_ACCEPTED:
            self.finish(result)
            return
        name = MAV_RESULT_NAMES.get(int(result), "unknown")
        self.refused_wall_s = now_wall_s
        self.refusal = self._refused(int(result), f"{self.what} refused: MAV_RESULT {result} ({name})")
        if self._on_refusal is None:
            self.fail(self.refusal)
        else:
            self.service(now_wall_s)

    def service(self, now_wall_s: float) -> None:
        if self.done:
            return
        if self.refusal is not None:  # held back: is it accepted after all?
            verdict = self._on_refusal(self, now_wall_s) if self._on_refusal is not None else None
            if verdict:
                self.finish(MAV_RESULT_ACCEPTED)
            elif verdict is None:
                self.fail(self.refusal)
            return
        if now_wall_s < self.next_wall_s:
            return
        if self.sends >= self.max_sends:
            waited = now_wall_s - self.first_wall_s
            last = ("; the last answer was IN_PROGRESS" if self.results and self.results[-1] == MAV_RESULT_IN_PROGRESS
                    else "")
            self.fail(self._no_answer(f"no COMMAND_ACK for {self.what} (command {self.command}) after {self.sends} "
                                    f"sends over {waited:.1f} s{last}"))
            return
        self._send_copy(now_wall_s)


class Sequence(Pending):
    """Requests one after another: ``steps`` are callables that start the next request given
    the previous one's value (the first gets None), or return None to skip; the sequence ends
    with the last request's value, or with the first error."""

    def __init__(self, what: str, steps: list[Callable[[Any], Pending | None]]) -> None:
        super().__init__(what)
        self._steps = list(steps)
        self.current: Pending | None = None
        self._advance(None)
        self.service(time.monotonic())  # steps answered at once run on at once

    def _advance(self, value: Any) -> None:
        while self._steps:
            try:
                nxt = self._steps.pop(0)(value)
            except Exception as exc:  # noqa: BLE001 - a step that cannot start fails the sequence
                self.fail(exc)
                return
            if nxt is not None:
                self.current = nxt
                return
        self.finish(value)

    def cancel(self) -> None:
        if self.current is not None:
            self.current.cancel()
        self._steps = []
        super().cancel()

    def service(self, now_wall_s: float) -> None:
        while not self.done and self.current is not None:
            cur = self.current
            cur.service(now_wall_s)
            self.sends = max(self.sends, cur.sends)
            if not cur.done:
                return
            if cur.error is not None:
                self.fail(cur.error)
                return
            self.current = None
            self._advance(cur.value)


class RequestQueue:
    """The requests a link has under way (a mixin of ``VehicleLink``): ``poll`` reads, hands each
    COMMAND_ACK over (``_acks``, filled while reading) and calls :meth:`_service_requests`.
    Subclasses provide ``poll(timeout_s)`` and ``should_stop()``."""

    def __init__(self) -> None:
        #: requests under way, advanced at every poll (``_service_requests``)
        self.requests: list[Pending] = []
        self._acks: list[tuple[int, int]] = []  # (command, result) read in this poll

    poll: Callable[[float], Any]
    should_stop: Callable[[], bool]

    def track(self, req: Pending) -> Pending:
        """Keep ``req`` among the requests the link advances at every poll; an open command
        request of the same command id is superseded (its answer would be this one's)."""
        if isinstance(req, CommandRequest):
            for old in self.requests:
                if isinstance(old, CommandRequest) and old.command == req.command and not old.done:
                    old.fail(LinkError(f"{old.what}: superseded by a new request of command {req.command}"))
        if not req.done:
            self.requests.append(req)
        return req

    def _service_requests(self, now_wall_s: float | None = None) -> None:
        """Deliver the COMMAND_ACKs that came, then advance every open request (resend,
        give up); forget the finished ones. Called at the end of every poll."""
        now = time.monotonic() if now_wall_s is None else now_wall_s
        acks, self._acks = self._acks, []
        for cmd, result in acks:
            for cmd_req in self._open_commands(cmd):
                cmd_req.on_ack(result, now)
        for req in list(self.requests):
            req.service(now)
        self.requests = [r for r in self.requests if not r.done]

    def _open_commands(self, cmd: int) -> list[CommandRequest]:
        """The open command requests of command id ``cmd`` (the steps of a sequence are tracked
        themselves)."""
        return [r for r in self.requests if isinstance(r, CommandRequest) and r.command == cmd and not r.done]

    def wait(self, req: Pending, bound_s: float = 120.0) -> Any:
        """Poll until ``req`` is done (requests bound themselves; ``bound_s`` wall s is only a
        guard) and return its value or raise its error: the blocking form, for tools and tests.
        Raises LinkStopped when ``should_stop`` says so."""
        self.track(req)
        deadline = time.monotonic() + bound_s
        while not req.done:
            if self.should_stop():
                raise LinkStopped(f"stopped while waiting for {req.what}")
            if time.monotonic() >= deadline:
                raise LinkError(f"{req.what}: no answer within {bound_s:.0f} s")
            self.poll(0.02)
        return req.result()


class FirstHeartbeat(Pending):
    """Done at the autopilot's first HEARTBEAT (read by the link's polls: ``state.heartbeat_wall_s``),
    then the link's ``_connected()`` check; the link's ``_no_heartbeat(timeout_s)`` error after the
    timeout. Both backends' connect ends with it."""

    def __init__(self, link: Any, timeout_s: float) -> None:
        super().__init__("the first HEARTBEAT")
        self.link, self.timeout_s = link, timeout_s
        self.deadline_wall_s = time.monotonic() + timeout_s

    def service(self, now_wall_s: float) -> None:
        if self.done:
            return
        if self.link.state.heartbeat_wall_s is not None:
            try:
                self.link._connected()
            except LinkError as exc:
                self.fail(exc)
                return
            self.finish()
        elif now_wall_s >= self.deadline_wall_s:
            self.fail(self.link._no_heartbeat(self.timeout_s))
