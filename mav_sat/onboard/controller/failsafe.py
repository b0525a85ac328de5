"""The rules of the heartbeat-loss failsafe (pure logic, no I/O, no state of its own).

The states are phases of the one flight state machine (``controller.phase``: HOLD, FAILSAFE;
``controller.reactions`` acts)::

    airborne ──heartbeat lost──▶ HOLD ──failsafe_delay_s──▶ FAILSAFE (command RTL or LAND)
     ▲                             │                           │
     └──── link back ──────────────┘                           ├─ link back, on_recovery=resume ─▶ (re-take rule)
                                                               └─ link back, on_recovery=stay ───▶ DONE

"Lost" (:meth:`Failsafe.lost`): no HEARTBEAT for ``timeout_s`` of autopilot time (or, when the
autopilot sends nothing at all, of wall time) *and* for ``timeout_wall_s`` of wall time, so a
sped-up sitl and a real vehicle are judged alike and packet loss does not trip it. The hold
lasts ``delay_s`` in autopilot time or wall time, whichever elapses first
(:meth:`Failsafe.hold_over`): bounded in real time. Every event is counted in ``events``
(``heartbeat_lost``, ``link_recovered``, ``failsafe_rtl`` / ``failsafe_land``, ``resumed``,
``recovered_staying_safe``).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import Literal, get_args

__all__ = ["Failsafe", "FailsafeAction", "Recovery", "FAILSAFES", "RECOVERIES"]

#: What the failsafe commands: return to launch, or land where it is.
FailsafeAction = Literal["rtl", "land"]
#: What a link back after the failsafe does: fly on, or leave the vehicle to its failsafe.
Recovery = Literal["resume", "stay"]
FAILSAFES: tuple[FailsafeAction, ...] = get_args(FailsafeAction)
RECOVERIES: tuple[Recovery, ...] = get_args(Recovery)


@dataclass
class Failsafe:
    """Attributes:
        timeout_s: heartbeat silence in autopilot time that counts as lost (s).
        timeout_wall_s: minimum heartbeat silence in wall time (s).
        delay_s: hold this long before the failsafe (s).
        action: ``"rtl"`` or ``"land"``.
        on_recovery: ``"resume"`` or ``"stay"``.
        events: events so far, by name.
    """

    timeout_s: float = 5.0
    timeout_wall_s: float = 1.0
    delay_s: float = 3.0
    action: FailsafeAction = "rtl"
    on_recovery: Recovery = "resume"
    events: Counter[str] = field(default_factory=Counter)

    def lost(self, hb_ap_age_s: float, hb_wall_age_s: float, rx_wall_age_s: float) -> bool:
        """Whether the link counts as lost (see module docstring)."""
        if hb_wall_age_s <= self.timeout_wall_s:
            return False
        # Autopilot time only advances while something arrives; when nothing does, wall time judges.
        return hb_ap_age_s > self.timeout_s or (rx_wall_age_s > self.timeout_wall_s
                                                 and hb_wall_age_s > self.timeout_s)

    def hold_over(self, since_ap_s: float, since_wall_s: float, ap_now_s: float, wall_now_s: float) -> bool:
        """A hold that began at ``since_*`` has lasted ``delay_s`` (autopilot or wall time)."""
        return ap_now_s - since_ap_s >= self.delay_s or wall_now_s - since_wall_s >= self.delay_s

    @property
    def event(self) -> str:
        """The failsafe's own event name: ``failsafe_rtl`` or ``failsafe_land``."""
        return f"failsafe_{self.action}"
