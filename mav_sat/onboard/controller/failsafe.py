"""Failsafe state machine for a lost autopilot link (pure logic, no I/O).

States and transitions (``update`` is called every loop iteration)::

    OK ──heartbeat lost──▶ HOLD ──failsafe_delay_s──▶ FAILSAFE (command RTL or LAND)
     ▲                      │                           │
     └──── link back ───────┘                           ├─ link back, on_recovery=resume ─▶ OK (re-take)
                                                        └─ link back, on_recovery=stay ───▶ stays FAILSAFE

"Lost": no HEARTBEAT for ``timeout_s`` of autopilot time (or, when the autopilot sends
nothing at all, of wall time) *and* for ``timeout_wall_s`` of wall time, so a sped-up sitl
and a real vehicle are judged alike and packet loss does not trip it. The hold lasts
``delay_s`` in autopilot time or wall time, whichever elapses first: bounded in real time.
Every transition is returned as an event name and counted.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

__all__ = ["Failsafe", "OK", "HOLD", "FAILSAFE"]

OK, HOLD, FAILSAFE = "ok", "hold", "failsafe"


@dataclass
class Failsafe:
    """Attributes:
        timeout_s: heartbeat silence in autopilot time that counts as lost (s).
        timeout_wall_s: minimum heartbeat silence in wall time (s).
        delay_s: hold this long before the failsafe (s).
        action: ``"rtl"`` or ``"land"``.
        on_recovery: ``"resume"`` or ``"stay"``.
        state: current state.
        events: transitions so far, by name.
    """

    timeout_s: float = 5.0
    timeout_wall_s: float = 1.0
    delay_s: float = 3.0
    action: str = "rtl"
    on_recovery: str = "resume"
    state: str = OK
    events: Counter[str] = field(default_factory=Counter)
    _since_ap: float = 0.0
    _since_wall: float = 0.0

    def lost(self, hb_ap_age_s: float, hb_wall_age_s: float, rx_wall_age_s: float) -> bool:
        """Whether the link counts as lost (see module docstring)."""
        if hb_wall_age_s <= self.timeout_wall_s:
            return False
        # Autopilot time only advances while something arrives; when nothing does, wall time judges.
        return hb_ap_age_s > self.timeout_s or (rx_wall_age_s > self.timeout_wall_s
                                                 and hb_wall_age_s > self.timeout_s)

    def update(self, hb_ap_age_s: float, hb_wall_age_s: float, rx_wall_age_s: float,
               ap_now_s: float, wall_now_s: float) -> str:
        """Advance; returns the event of this call ("" when nothing changed)."""
        lost = self.lost(hb_ap_age_s, hb_wall_age_s, rx_wall_age_s)
        event = ""
        if self.state == OK and lost:
            self.state, event = HOLD, "heartbeat_lost"
            self._since_ap, self._since_wall = ap_now_s, wall_now_s
        elif self.state == HOLD:
            if not lost:
                self.state, event = OK, "link_recovered"
            elif ap_now_s - self._since_ap >= self.delay_s or wall_now_s - self._since_wall >= self.delay_s:
                self.state, event = FAILSAFE, f"failsafe_{self.action}"
        elif self.state == FAILSAFE and not lost:
            if self.on_recovery == "resume":
                self.state, event = OK, "resumed"
            elif not self.events["recovered_staying_safe"]:
                event = "recovered_staying_safe"
        if event:
            self.events[event] += 1
        return event
