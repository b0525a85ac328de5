"""The setpoint stream: the one way a position setpoint reaches the autopilot.

Every setpoint is fenced (:meth:`mav_sat.onboard.controller.decision.DecisionMaker.fence_point`,
then checked again by :meth:`mav_sat.onboard.geofence.Geofence.contains` as the last gate),
converted area frame -> geodetic through the area placement (:mod:`mav_sat.onboard.frames`),
and sent with ``VehicleLink.send_position_global`` (SET_POSITION_TARGET_GLOBAL_INT, altitude
above home). Geodetic, because a real autopilot's local NED frame has its origin at the EKF
origin, not at home (ArduPilot's HOME_POSITION says x = y = z = 0 whatever the offset), so
local targets would be off by the home-to-origin offset of each vehicle. The own position
is likewise GLOBAL_POSITION_INT (horizontal through the placement, altitude above home).
One setpoint alone may lie outside the fence: the return's, home at the agent's layer
(:meth:`SetpointStream.set_home`), so a home beside the area is reached in the layer.
Between new
setpoints the current one is re-sent every ``period_s`` of autopilot time and at least every
``wall_period_s`` of wall time, so an offboard timeout (in simulated time on a sped-up sitl)
is never hit.

The wall-time re-send has its own thread (:meth:`SetpointStream.start_sender`, on a link
with a ``send_lock``, the pymavlink one; mavsdk streams the last setpoint itself): the loop's
thread may be held up by a decision, a wait, a log write on a slow card, the recorder, and
the current setpoint still goes out every ``wall_period_s``. A lock orders the two threads:
once ``enabled`` is cleared, or :meth:`SetpointStream.close`, the sender sends nothing more.
(The sender shares the interpreter lock: Python code of the loop's yields to it every
``sys.getswitchinterval()``, 5 ms; only a host that gives the process no core at all stops it:
the controller's priority, docs/deploy.md.)

Counts (in the controller's ``stats``): ``setpoints_sent``, ``geofence_clamps``,
``setpoints_outside_fence`` (the last gate refused one: must stay 0). Once ``enabled`` is
cleared (someone else has the vehicle) nothing is sent any more. ``gaps``
(:class:`~mav_sat.onboard.controller.timing.SetpointGaps`) keeps the largest wall-time gap
between two setpoints as sent; clearing ``enabled`` ends a stream (the next send is not a gap).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import Counter
from collections.abc import Callable
from typing import Any

from mav_sat.onboard.controller.decision import DecisionMaker
from mav_sat.onboard.controller.timing import SetpointGaps
from mav_sat.onboard.frames import AreaPlacement
from mav_sat.onboard.geofence import ClampResult, Geofence
from mav_sat.onboard.link.base import VehicleLink

log = logging.getLogger(__name__)

__all__ = ["SetpointStream"]


class SetpointStream:
    """Own position in the area frame, and the current setpoint, streamed.

    Args:
        link: the autopilot link.
        fence: the geofence (the last gate).
        decider: its ``fence_point`` clamps a request at the flight altitude.
        stats: counters to add to.
        period_s: re-send at least this often in autopilot time (s).
        wall_period_s: ... and at least this often in wall time (s).
        sender: re-send it from a thread of its own (:meth:`start_sender`) where the link allows.

    Attributes:
        placement: the area placement (None until the controller knows home).
        setpoint: the current setpoint ``(x_m, y_m, altitude_m)``, area frame, or None.
        home_setpoint: the return's setpoint (:meth:`set_home`), the one allowed outside the fence.
        enabled: setpoints go out (cleared for good when the controller stops commanding).
        gaps: the wall-time gaps between setpoints as sent.
        where: ``() -> str``, what the controller does (phase, decision), named with the largest gap.
        guard: the horizontal separation guard (``controller.deconflict``): plan ``(x, y,
            altitude)`` in, the point to fly ``(x, y)`` out, at every send of the loop's of a
            setpoint other than home's (the sender thread re-sends the point last flown); None:
            the plan is flown.
        flown: the last point sent ``(x_m, y_m, altitude_m)`` (after the guard), or None.
    """

    def __init__(self, link: VehicleLink, fence: Geofence, decider: DecisionMaker, stats: Counter[str],
                 period_s: float, wall_period_s: float, sender: bool = True) -> None:
        self.link = link
        self.fence = fence
        self.decider = decider
        self.stats = stats
        self.period_s = period_s
        self.wall_period_s = wall_period_s
        self.placement: AreaPlacement | None = None
        self.setpoint: tuple[float, float, float] | None = None
        self.home_setpoint: tuple[float, float, float] | None = None
        self._enabled = True
        self._lock = threading.RLock()
        self._sender: threading.Thread | None = None
        self.use_sender = sender
        self._closed = threading.Event()
        self.gaps = SetpointGaps()
        self.where: Any = lambda: ""
        self.guard: Callable[[float, float, float], tuple[float, float]] | None = None
        self.flown: tuple[float, float, float] | None = None
        self._sent_ap_s = -math.inf
        self._sent_wall_s = -math.inf
        self._own_cache: tuple[Any, Any] = (None, None)
        self._geo_cache: tuple[Any, Any] = (None, None)

    @property
    def enabled(self) -> bool:
        return self._enabled

    @enabled.setter
    def enabled(self, value: bool) -> None:
        with self._lock:  # once cleared, the sender thread sends nothing more
            if not value:
                self.gaps.restart()
                self.flown = None  # the next stream starts with the loop's own send
            self._enabled = bool(value)

    # -- the sender thread -----------------------------------------------------------------
    def start_sender(self) -> bool:
        """Start the thread that re-sends the current setpoint every ``wall_period_s`` of wall
        time whatever the loop's thread does (module docstring); only on a link with a
        ``send_lock`` (sends from two threads are safe on it). Returns whether it runs."""
        if (self._sender is not None or not self.use_sender or getattr(self.link, "send_lock", None) is None
                or self._closed.is_set()):
            return self._sender is not None
        self._sender = threading.Thread(target=self._send_forever, name="setpoint-sender", daemon=True)
        self._sender.start()
        return True

    def _send_forever(self) -> None:
        while not self._closed.is_set():
            with self._lock:
                due_wall_s = self._sent_wall_s + self.wall_period_s - time.monotonic()
                if due_wall_s <= 0 and self._enabled and self.setpoint is not None:
                    try:
                        self.send(by_sender=True)
                    except Exception as exc:  # noqa: BLE001 - e.g. the link closed under it: the loop goes on
                        log.warning("setpoint sender stopped: %r", exc)
                        return
                    due_wall_s = self.wall_period_s
            self._closed.wait(min(max(due_wall_s, 0.005), self.wall_period_s))

    def close(self) -> None:
        """Stop the sender thread (before the link closes)."""
        self._closed.set()
        if self._sender is not None:
            self._sender.join(timeout=2.0)

    # -- frames ----------------------------------------------------------------------------
    def own_area(self) -> tuple[float, float, float] | None:
        """Own position ``(x_m, y_m, altitude_m)``, area frame, altitude above home, from
        GLOBAL_POSITION_INT (cached per message: the loop asks often); None before the first
        one or the placement."""
        geo = self.link.state.geodetic
        if geo is None or self.placement is None:
            return None
        if self._own_cache[0] is not geo:
            self._own_cache = (geo, self.pose_area(geo[0], geo[1], geo[3]))
        return self._own_cache[1]

    def pose_area(self, lat_deg: float, lon_deg: float, rel_alt_m: float) -> tuple[float, float, float]:
        """A geodetic position (altitude above home) in the area frame ``(x_m, y_m, altitude_m)``."""
        assert self.placement is not None
        x, y, _ = self.placement.geodetic_to_area(lat_deg, lon_deg, 0.0)
        return (float(x), float(y), float(rel_alt_m))

    def to_global(self, x: float, y: float) -> tuple[float, float]:
        """Area frame ``(x_m, y_m)`` -> ``(lat_deg, lon_deg)``."""
        assert self.placement is not None
        key = (x, y)
        cache = self._geo_cache  # one read: the sender thread may call this too
        if cache[0] != key:
            lat, lon, _ = self.placement.area_to_geodetic(x, y, 0.0)
            cache = self._geo_cache = (key, (float(lat), float(lon)))
        return cache[1]

    # -- setpoints -------------------------------------------------------------------------
    def set(self, x: float, y: float) -> None:
        """Fence ``(x, y)`` at the flight altitude, make it the setpoint and send it now."""
        self.put(self.decider.fence_point(x, y))

    def put(self, c: ClampResult) -> None:
        """Make the already fenced ``c`` the setpoint and send it now."""
        if c.clamped:
            self.stats["geofence_clamps"] += 1
        self.setpoint = (c.x_m, c.y_m, c.altitude_m)
        self.send()

    def set_home(self, x: float, y: float, altitude_m: float) -> None:
        """The return's setpoint: home ``(x, y)`` (area frame) at ``altitude_m`` (this agent's
        layer, inside the altitude band), sent now. Home may lie outside the area's fence (the
        pre-flight check bounds its distance to ``max_home_distance_m``): the last gate lets this
        one point through, and only it, so the vehicle reaches its own home in its own layer."""
        a = min(max(altitude_m, self.fence.alt_min_m), self.fence.alt_max_m)
        self.home_setpoint = (float(x), float(y), float(a))
        self.setpoint = self.home_setpoint
        self.send()

    def send(self, by_sender: bool = False) -> None:
        """Send the current setpoint (if any, only inside the fence or home, and only while
        enabled). ``by_sender``: the sender thread's re-send of the point last flown, exactly as
        the loop sent it (counted as ``setpoints_by_sender``): the sender keeps the stream alive
        and never moves the target, so it never runs the separation guard, whose peers the
        loop's thread updates."""
        with self._lock:
            sp = self.setpoint
            if sp is None or not self._enabled:
                return
            if by_sender:
                if self.flown is None:
                    return
                x, y, a = self.flown
            else:
                x, y, a = sp
                home = sp == self.home_setpoint
                if self.guard is not None and not home:
                    x, y = self.guard(x, y, a)  # the separation guard: inside the fence, apart from the peers
                if not self.fence.contains(x, y, a) and not home:  # the last gate
                    self.stats["setpoints_outside_fence"] += 1
                    return
                self.flown = (x, y, a)
            self.link.send_position_global(*self.to_global(x, y), a)
            self.stats["setpoints_sent"] += 1
            if by_sender:
                self.stats["setpoints_by_sender"] += 1
            self.gaps.sent(self.where())
            self._sent_ap_s = self.link.state.time_s or 0.0
            self._sent_wall_s = time.monotonic()
        if self._sender is None:
            self.start_sender()

    def hold_here(self, ap_now_s: float) -> None:
        """Stream a hold at the vehicle's current position (fenced), while the controller waits
        for the operator to hand an airborne vehicle over (phase WAIT_HANDOVER): the setpoint
        follows the vehicle, so the switch to OFFBOARD / GUIDED finds it holding where it is.

        Harmless outside OFFBOARD / GUIDED, read from the firmwares' sources:

        * PX4 (``src/modules/mavlink/mavlink_receiver.cpp``,
          ``handle_message_set_position_target_global_int``): every target publishes
          ``offboard_control_mode`` (the signal PX4 needs, fresh at > 2 Hz, before it accepts a
          switch to OFFBOARD), but the ``trajectory_setpoint`` only "once in OFFBOARD"
          (``vehicle_status.nav_state == NAVIGATION_STATE_OFFBOARD``).
        * ArduCopter (``ArduCopter/GCS_MAVLink_Copter.cpp``,
          ``handle_message_set_position_target_global_int``): returns at once unless
          ``copter.flightmode->in_guided_mode()``.
        """
        here = self.own_area()
        if here is None:
            return
        c = self.fence.clamp(here[0], here[1], here[2])
        self.setpoint = (c.x_m, c.y_m, c.altitude_m)
        self.stream(ap_now_s)

    def stream(self, ap_now_s: float) -> None:
        """Re-send the current setpoint when ``period_s`` of autopilot time (``ap_now_s``) or
        ``wall_period_s`` of wall time passed since the last one."""
        if (ap_now_s - self._sent_ap_s >= self.period_s
                or time.monotonic() - self._sent_wall_s >= self.wall_period_s):
            self.send()
