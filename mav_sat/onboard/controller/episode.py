"""The episode clock: when decision ``k`` of an episode happens, on the autopilot's clock.

As in the learning simulator, decision ``k`` (``k = 1 .. horizon_steps``) of an episode that
starts at autopilot time ``t0`` (s) is taken at::

    t_k = t0 + (k - 1) * dt_s                                  (decision_time_s)

and the step under way at time ``now`` (s) is::

    k(now) = floor((now - t0) / dt_s + 1e-9) + 1               (step_at)

(the 1e-9 keeps a time exactly on ``t_k`` in step ``k``). The episode is over once every
decision was taken and ``now >= t0 + horizon_steps * dt_s``.

:class:`EpisodeClock` is the bookkeeping of one controller (pure logic, no I/O): the episode
flown, its start, the next decision, whether this decision's reports were sent, and the
episodes already finished, and the times of each decision
(:class:`~mav_sat.onboard.controller.timing.DecisionTimes`). Standard library only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from mav_sat.onboard.controller.timing import DecisionTimes

__all__ = ["EpisodeClock", "decision_time_s", "step_at"]


def decision_time_s(start_s: float, k: int, dt_s: float) -> float:
    """Autopilot time (s) of decision ``k`` (from 1) of an episode starting at ``start_s``:
    ``start_s + (k - 1) * dt_s``."""
    return start_s + (k - 1) * dt_s


def step_at(start_s: float, now_s: float, dt_s: float) -> int:
    """The step under way at autopilot time ``now_s`` (s) of an episode starting at ``start_s``:
    ``floor((now_s - start_s) / dt_s + 1e-9) + 1`` (1 at the start; < 1 before it)."""
    return int(math.floor((now_s - start_s) / dt_s + 1e-9)) + 1


@dataclass
class EpisodeClock:
    """Attributes:
        dt_s: the scenario's time step (s).
        horizon_steps: decisions per episode (T).
        episode: the episode flown (or last flown), None before the first.
        start_s: its start, autopilot time (s).
        k_next: the next decision to take (from 1; ``> horizon_steps`` when all were taken).
        reported: this decision's own detections went to the swarm already.
        finished: episodes flown to their end (a late repeat of their EP_START is ignored).
        times: per decision, its lateness, waits and compute time.
        looked_wall_s: decision key -> wall time (``time.monotonic()``) this controller first
            looked at it (the start of its waits; the last few decisions).
    """

    dt_s: float
    horizon_steps: int
    episode: int | None = None
    start_s: float = 0.0
    k_next: int = 1
    reported: bool = False
    finished: set[int] = field(default_factory=set)
    times: DecisionTimes = field(default_factory=DecisionTimes)
    looked_wall_s: dict[int, float] = field(default_factory=dict)

    def looked_wall(self, key: int, wall_s: float) -> float:
        """The wall time decision ``key`` was first looked at (``wall_s`` if now)."""
        if key not in self.looked_wall_s:
            for old in [k for k in self.looked_wall_s if k < key - 5]:
                del self.looked_wall_s[old]
            self.looked_wall_s[key] = wall_s
        return self.looked_wall_s[key]

    def decision_time_s(self, k: int | None = None) -> float:
        """Autopilot time (s) of decision ``k`` (default: the next one) of this episode."""
        return decision_time_s(self.start_s, self.k_next if k is None else k, self.dt_s)

    def end_s(self, start_s: float | None = None) -> float:
        """Autopilot time (s) the episode starting at ``start_s`` (default: this one) ends."""
        return (self.start_s if start_s is None else start_s) + self.horizon_steps * self.dt_s

    def is_past(self, start_s: float, now_s: float) -> bool:
        """An episode announced to start at ``start_s`` is already over at ``now_s``."""
        return now_s >= self.end_s(start_s)

    def all_decided(self) -> bool:
        return self.k_next > self.horizon_steps

    def begin(self, episode: int, start_s: float, now_s: float) -> None:
        """Fly ``episode`` from ``start_s``: the first decision is 1, or the step under way
        when it started already (a rejoin)."""
        self.episode, self.start_s = episode, start_s
        self.reported = False
        self.k_next = 1 if now_s < start_s else step_at(start_s, now_s, self.dt_s)

    def skip_to_now(self, now_s: float) -> None:
        """After a gap (link lost and back): the next decision is the step under way, the
        missed ones are gone."""
        self.k_next = max(self.k_next, step_at(self.start_s, now_s, self.dt_s))
        self.reported = False

    def advance(self) -> None:
        """Decision ``k_next`` was taken."""
        self.k_next += 1
        self.reported = False

    def finish(self) -> int | None:
        """The episode ended; returns it (None if there was none)."""
        if self.episode is not None:
            self.finished.add(self.episode)
        return self.episode
