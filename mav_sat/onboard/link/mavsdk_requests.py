"""The mavsdk backend's requests (:mod:`mav_sat.onboard.link.requests`): a coroutine run on
mavsdk's own loop, polled as a future and bounded in wall time, and the first HEARTBEAT.

Imports: the standard library and ``mav_sat.onboard.link`` only (no mavsdk: the futures come
from the link).
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import time
from typing import Any

from mav_sat.onboard.link.errors import LinkError
from mav_sat.onboard.link.requests import Pending

__all__ = ["Future", "TIMEOUTS"]

#: Every timeout class a future on another loop can raise (distinct on Python 3.10).
TIMEOUTS = (concurrent.futures.TimeoutError, asyncio.TimeoutError, TimeoutError)


class Future(Pending):
    """A coroutine running on mavsdk's loop: done with its value or its error (a LinkError; any
    other exception wrapped in one), or failed after ``bound_s`` wall s (then cancelled)."""

    def __init__(self, what: str, fut: concurrent.futures.Future[Any], bound_s: float, url: str) -> None:
        super().__init__(what)
        self.fut, self.bound_s, self.url = fut, bound_s, url
        self.deadline_wall_s = time.monotonic() + bound_s
        self.sends = 1

    def service(self, now_wall_s: float) -> None:
        if self.done:
            return
        if self.fut.done():
            if self.fut.cancelled():
                self.fail(LinkError(f"{self.what}: the mavsdk call was cancelled on {self.url}"))
                return
            exc = self.fut.exception()
            if exc is None:
                self.finish(self.fut.result())
            elif isinstance(exc, LinkError):
                self.fail(exc)
            elif isinstance(exc, TIMEOUTS):
                self.fail(LinkError(f"{self.what}: mavsdk timed out on {self.url}: {exc!r}"))
            else:
                self.fail(LinkError(f"{self.what} failed on {self.url}: {exc!r}"))
        elif now_wall_s >= self.deadline_wall_s:
            self.fut.cancel()
            self.fail(LinkError(f"{self.what}: no answer from mavsdk within {self.bound_s:g} s on {self.url}"))


    def cancel(self) -> None:
        self.fut.cancel()
        super().cancel()
