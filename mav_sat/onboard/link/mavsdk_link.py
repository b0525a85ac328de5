"""The mavsdk backend of :class:`~mav_sat.onboard.link.base.VehicleLink` (the ``mavsdk`` extra, 4.x).

mavsdk's asyncio API runs on its own event loop in a background thread. Every request (connect,
arm, take-off, modes, offboard, RTL, LAND, parameters) runs its awaitable on that loop
(``run_coroutine_threadsafe``) and returns a :class:`~mav_sat.onboard.link.requests.Pending` over
the future (``mavsdk_requests.Future``): each ``poll`` looks whether it is done, bounded in wall time; the
controller's loop never waits on it. mavsdk repeats an unacknowledged command itself (its
command sender: 4 copies 0.5 s apart, then TIMEOUT, which fails the request with its reason).
Commands go through the Action plugin (arm, disarm, takeoff with ``set_takeoff_altitude``,
land, return_to_launch, hold; ArduCopter is switched to GUIDED before arming, as by the
pymavlink link, with DO_SET_MODE through MavlinkDirect's ``send_command``) and setpoints
through Offboard (``set_position_global`` with the altitude relative to home before
``start()``, as mavsdk requires; mavsdk then streams the setpoint itself). A setpoint is handed
to mavsdk's loop without waiting for it: the decision loop never blocks on a setpoint. A
bounded call that times out raises ``LinkError`` whatever the timeout class
(``concurrent.futures.TimeoutError``, ``asyncio.TimeoutError`` and the builtin ``TimeoutError``
are three different classes on Python 3.10). mavsdk sends the companion's HEARTBEAT itself,
once a second: configured as a companion computer (``ComponentType.COMPANION_COMPUTER``:
MAV_TYPE_ONBOARD_CONTROLLER, always sent) with the vehicle's system id and
MAV_COMP_ID_ONBOARD_COMPUTER (191), as PX4 expects of a mission computer on the vehicle (mavsdk
fixes its ids before it hears anything: with ``sysid`` 0, "learn it", it speaks as system 1,
both firmwares' default). Telemetry rates are asked for with the Telemetry plugin's
``set_rate_*``.

What the controller must see raw (positions with their ``time_boot_ms`` -- the decision
clock --, the ranging sensor's OBSTACLE_DISTANCE, the world's NAMED_VALUE_INT, HEARTBEAT)
comes from ``MavlinkDirect.subscribe_message`` as JSON fields, wrapped into objects with
pymavlink's attribute names so that the same validation (``base.check_message``) applies.
A self-pipe makes arrivals visible to ``select`` like a socket. The connection string may be a
mavsdk URL or pymavlink's form; :func:`~mav_sat.onboard.link.validate.connection_for` checks it
and writes it as a mavsdk URL (``udpin:127.0.0.1:14540`` -> ``udpin://127.0.0.1:14540``).

MAVLink 2 signing is not offered by mavsdk's Python API: with a key this backend refuses
to start (use the pymavlink backend).
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import json
import logging
import math
import os
import queue
import threading
from typing import Any

from mav_sat.onboard.link.base import (
    APM_GUIDED,
    ARDUPILOT,
    TELEMETRY_RATES_HZ,
    Announcement,
    CommandRefused,
    LinkError,
    NoHeartbeat,
    Scan,
    VehicleLink,
)
from mav_sat.onboard.link.mavsdk_requests import Future
from mav_sat.onboard.link.requests import FirstHeartbeat, Pending, Sequence, answered
from mav_sat.onboard.link.validate import connection_for

log = logging.getLogger(__name__)

#: Raw messages the controller reads through MavlinkDirect.
SUBSCRIBED = ("HEARTBEAT", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "HOME_POSITION",
              "EXTENDED_SYS_STATE", "OBSTACLE_DISTANCE", "NAMED_VALUE_INT", "ATTITUDE", "SYSTEM_TIME",
              "GPS_GLOBAL_ORIGIN")
MAX_QUEUE = 5000
#: mavsdk ActionResult names of refusals that may pass later (it folds MAV_RESULT
#: TEMPORARILY_REJECTED and DENIED into COMMAND_DENIED).
RETRIABLE_ACTION_RESULTS = ("COMMAND_DENIED", "COMMAND_DENIED_LANDED_STATE_UNKNOWN", "BUSY", "FAILED")
#: MAV_CMD_DO_SET_MODE.
MAV_CMD_DO_SET_MODE = 176
#: MAV_COMP_ID_ONBOARD_COMPUTER: the companion's component id on the autopilot link.
COMPANION_COMPONENT_ID = 191
#: Every timeout class a bounded wait on another loop's future can raise (distinct on 3.10).
TIMEOUTS = (concurrent.futures.TimeoutError, asyncio.TimeoutError, TimeoutError)


class DirectMessage:
    """A MavlinkDirect message with pymavlink's interface (attributes = MAVLink fields)."""

    def __init__(self, name: str, sysid: int, compid: int, fields: dict[str, Any]) -> None:
        self.__dict__.update(fields)
        self._type, self._sys, self._comp = name, sysid, compid

    def get_type(self) -> str:
        return self._type

    def get_srcSystem(self) -> int:  # noqa: N802 - pymavlink's name
        return self._sys

    def get_srcComponent(self) -> int:  # noqa: N802 - pymavlink's name
        return self._comp


def _global(lat_deg: float, lon_deg: float, rel_alt_m: float, yaw_rad: float | None) -> Any:
    """mavsdk's PositionGlobalYaw, altitude relative to home. mavsdk always sends a yaw: the
    current heading (from ATTITUDE) is kept, so the nose is not forced north; north before
    the first ATTITUDE."""
    from mavsdk.asyncio.plugins.offboard import PositionGlobalYaw

    yaw_deg = 0.0 if yaw_rad is None else math.degrees(yaw_rad) % 360.0
    return PositionGlobalYaw(float(lat_deg), float(lon_deg), float(rel_alt_m), yaw_deg,
                             PositionGlobalYaw.AltitudeType.REL_HOME)


class MavsdkLink(VehicleLink):
    """mavsdk link to one autopilot (see module docstring)."""

    def __init__(self, url: str, sysid: int, flavour: str | None = None,
                 signing_key: bytes | None = None) -> None:
        super().__init__(connection_for("mavsdk", url), sysid, flavour, signing_key)
        if signing_key is not None:
            raise LinkError("the mavsdk backend cannot sign MAVLink 2 traffic; use --backend pymavlink "
                            "with --signing-key")
        try:
            import mavsdk  # noqa: F401
        except ImportError as exc:
            raise LinkError("the mavsdk backend needs the mavsdk extra: pip install 'mav_sat[mavsdk]'") from exc
        self._yaw_hold: float | None = None
        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self._loop.run_forever, name="mavsdk", daemon=True)
        self._thread.start()
        self._queue: queue.Queue[DirectMessage] = queue.Queue(MAX_QUEUE)
        self._rfd, self._wfd = os.pipe()
        os.set_blocking(self._rfd, False)
        os.set_blocking(self._wfd, False)
        self._mavsdk: Any = None
        self._system: Any = None
        self._tasks: list[Any] = []
        self._param_kinds: dict[str, str] = {}
        self._own_sysid = sysid or 1
        self.overflow = 0

    # -- plumbing --------------------------------------------------------------------------
    def _call(self, coro: Any, timeout_s: float) -> Any:
        fut = asyncio.run_coroutine_threadsafe(coro, self._loop)
        try:
            return fut.result(timeout_s)
        except TIMEOUTS as exc:
            fut.cancel()
            raise LinkError(f"mavsdk call timed out after {timeout_s} s on {self.url}") from exc

    def _request(self, coro: Any, what: str, bound_s: float) -> Pending:
        """Run ``coro`` on mavsdk's loop; the request is done with its value or error, or fails
        after ``bound_s`` wall s (the coroutine is then cancelled)."""
        return self.track(Future(what, asyncio.run_coroutine_threadsafe(coro, self._loop), bound_s, self.url))

    def _fire(self, coro: Any, what: str) -> None:
        fut = asyncio.run_coroutine_threadsafe(coro, self._loop)

        def done(f: Any) -> None:
            if not f.cancelled() and f.exception() is not None:
                log.warning("mavsdk %s failed: %s", what, f.exception())
        fut.add_done_callback(done)

    async def _subscribe(self, direct: Any, name: str) -> None:
        async for m in direct.subscribe_message(name):
            try:
                fields = json.loads(m.fields_json)
            except (ValueError, TypeError):
                self.state.dropped["bad_json"] += 1
                continue
            msg = DirectMessage(m.message_name, int(m.system_id), int(m.component_id), fields)
            try:
                self._queue.put_nowait(msg)
            except queue.Full:
                self.overflow += 1
                continue
            try:
                os.write(self._wfd, b"x")
            except BlockingIOError:
                pass

    # -- lifecycle -------------------------------------------------------------------------
    def request_connect(self, timeout_s: float) -> Pending:
        from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
        from mavsdk.asyncio.plugins.action import ActionAsync
        from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync
        from mavsdk.asyncio.plugins.offboard import OffboardAsync
        from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

        async def setup() -> None:
            cfg = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
            cfg.system_id = self.state.sysid or 1
            self._own_sysid = cfg.system_id
            cfg.component_id = COMPANION_COMPONENT_ID
            self._mavsdk = Mavsdk(cfg)
            await self._mavsdk.add_any_connection(self.url)
            system = await self._mavsdk.first_autopilot(timeout_s)
            if system is None:
                raise NoHeartbeat(f"no autopilot on {self.url} within {timeout_s} s; "
                                "is the autopilot (sitl) running?")
            got = await system.get_system_id()
            if self.state.sysid == 0:
                self.state.sysid = int(got)
            if got != self.state.sysid:
                raise LinkError(f"autopilot on {self.url} is system {got}, expected {self.state.sysid}")
            self._system = system
            self.action, self.offboard = ActionAsync(system), OffboardAsync(system)
            self.telemetry, self.direct = TelemetryAsync(system), MavlinkDirectAsync(system)
            for name in SUBSCRIBED:
                self._tasks.append(asyncio.ensure_future(self._subscribe(self.direct, name)))

        def heartbeat(_: Any) -> Pending:
            return FirstHeartbeat(self, timeout_s)
        return self.track(Sequence("connecting", [lambda _: self._request(setup(), "connecting", timeout_s + 5.0),
                                                  heartbeat]))

    def _connected(self) -> None:
        fl = self.state.flavour
        if self.flavour is not None and fl is not None and fl != self.flavour:
            raise LinkError(f"vehicle on {self.url} is a {fl} autopilot, configured for {self.flavour}")
        self.flavour = self.flavour or fl

    def _no_heartbeat(self, timeout_s: float) -> NoHeartbeat:
        return NoHeartbeat(f"no HEARTBEAT from system {self.state.sysid} on {self.url} within {timeout_s} s")

    def close(self) -> None:
        if not self._thread.is_alive():
            return

        async def shutdown() -> None:
            for t in self._tasks:
                t.cancel()
            if self._mavsdk is not None:
                self._mavsdk.destroy()
        try:
            self._call(shutdown(), 5.0)
        except Exception:  # noqa: BLE001 - best effort on the way out
            pass
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(5.0)
        for fd in (self._rfd, self._wfd):
            try:
                os.close(fd)
            except OSError:
                pass

    def fileno(self) -> int:
        return self._rfd

    def poll(self, timeout_s: float) -> list[Scan | Announcement]:
        events: list[Scan | Announcement] = []
        try:
            first = self._queue.get(timeout=timeout_s) if timeout_s > 0 else self._queue.get_nowait()
        except queue.Empty:
            self._service_requests()
            return events
        try:
            os.read(self._rfd, 65536)
        except BlockingIOError:
            pass
        msgs = [first]
        while True:
            try:
                msgs.append(self._queue.get_nowait())
            except queue.Empty:
                break
        for m in msgs:
            ev = self._accept(m)
            if ev is not None:
                events.append(ev)
        self._service_requests()
        return events

    # -- telemetry and commands ------------------------------------------------------------
    def request_telemetry(self, rates_hz: dict[str, float] = TELEMETRY_RATES_HZ) -> None:
        tel = self.telemetry
        self._fire(tel.set_rate_position_velocity_ned(rates_hz.get("LOCAL_POSITION_NED", 10.0)), "rate ned")
        self._fire(tel.set_rate_position(rates_hz.get("GLOBAL_POSITION_INT", 5.0)), "rate position")
        self._fire(tel.set_rate_landed_state(rates_hz.get("EXTENDED_SYS_STATE", 2.0)), "rate landed")
        self._fire(tel.set_rate_attitude_euler(rates_hz.get("ATTITUDE", 10.0)), "rate attitude")

    def _send_heartbeat(self) -> None:
        """mavsdk sends the companion's HEARTBEAT once a second itself (ONBOARD_CONTROLLER, see
        the module docstring)."""

    def _action(self, coro: Any, what: str, bound_s: float = 10.0) -> Pending:
        """An Action-plugin call as a request; its ActionError becomes :class:`CommandRefused`."""
        from mavsdk.asyncio.plugins.action import ActionError

        async def run() -> None:
            try:
                await coro
            except ActionError as exc:
                res = getattr(exc, "result", None)  # an ActionResult (older APIs: one inside it)
                res = getattr(res, "result", res) if not hasattr(res, "name") else res
                name = str(getattr(res, "name", res))
                raise CommandRefused(f"{what} refused by system {self.state.sysid}: {exc}", what, name,
                                     name in RETRIABLE_ACTION_RESULTS) from exc
        return self._request(run(), what, bound_s)

    @property
    def companion_sysid(self) -> int:
        return int(self._own_sysid)

    def request_params(self, names: tuple[str, ...], timeout_s: float = 3.0) -> Pending:
        """Through mavsdk's Param plugin (it decodes each firmware's integer encoding itself):
        each name as a float, else as an integer; one that answers neither is left out."""
        from mavsdk.asyncio.plugins.param import ParamAsync, ParamError

        param = ParamAsync(self._system)

        async def read() -> dict[str, float]:
            out: dict[str, float] = {}
            for n in names:
                for kind, get in (("float", param.get_param_float), ("int", param.get_param_int)):
                    try:
                        out[n] = float(await get(n))
                        self._param_kinds[n] = kind
                        break
                    except ParamError:
                        continue
            return out
            self.state.params.update(out)
            return out
        # mavsdk asks each parameter for ~2.5 s before it gives up
        return self._request(read(), "parameters", max(timeout_s, 6.0 * len(names)))

    def request_set_params(self, values: dict[str, float], timeout_s: float = 3.0) -> Pending:
        from mavsdk.asyncio.plugins.param import ParamAsync, ParamError

        unknown = tuple(n for n in values if n not in self._param_kinds)

        def write_all(_: Any) -> Pending:
            absent = [n for n in values if n not in self._param_kinds]
            if absent:
                raise LinkError(f"system {self.state.sysid} has no parameter(s) {', '.join(absent)}")
            return self._request(write(), "setting parameters", max(timeout_s, 6.0 * len(values)))
        param = ParamAsync(self._system)

        async def write() -> None:
            for n, v in values.items():
                try:
                    if self._param_kinds[n] == "int":
                        await param.set_param_int(n, int(round(v)))
                    else:
                        await param.set_param_float(n, float(v))
                except ParamError as exc:
                    raise LinkError(f"system {self.state.sysid} refused {n} = {v:g}: {exc}") from exc
            self.state.params.update(values)
        return self.track(Sequence("setting parameters", [
            lambda _: self.request_params(unknown, timeout_s) if unknown else None, write_all]))

    def request_arm(self) -> Pending:
        """Arm; ArduCopter first goes to GUIDED, as the pymavlink link does (its throttle checks
        are skipped only for MAVLink arming in GUIDED: never arm it in a manual-throttle mode)."""
        if self.state.armed:
            return answered("arming", lambda: None)

        def armed(_: Any) -> None:
            self.state.armed = True  # from the acknowledgement on (the next HEARTBEAT says it again)
        return self.track(Sequence("arming", [
            lambda _: self.request_mode(4, 3, APM_GUIDED) if self.flavour == ARDUPILOT else None,
            lambda _: self._action(self.action.arm(), "arming"), armed]))

    def request_disarm(self) -> Pending:
        def disarmed(_: Any) -> None:
            self.state.armed = False
        return self.track(Sequence("disarming", [lambda _: self._action(self.action.disarm(), "disarming"),
                                                 disarmed]))

    def request_mode(self, px4_main: int, px4_sub: int, apm_mode: int) -> Pending:
        """MAV_CMD_DO_SET_MODE (custom mode) through MavlinkDirect's ``send_command``, which
        re-sends until the COMMAND_ACK (mavsdk's Action plugin has no mode of ArduPilot's own);
        a result other than ACCEPTED fails it with :class:`CommandRefused`."""
        from mavsdk.asyncio.plugins.mavlink_direct import MavlinkMessage

        if self.flavour == ARDUPILOT:
            params = [1.0, float(apm_mode), 0.0]
        else:
            params = [1.0, float(px4_main), float(px4_sub)]
        fields = {"target_system": self.state.sysid, "target_component": 1, "command": MAV_CMD_DO_SET_MODE,
                  "confirmation": 0, "param1": params[0], "param2": params[1], "param3": params[2],
                  "param4": 0.0, "param5": 0.0, "param6": 0.0, "param7": 0.0}
        msg = MavlinkMessage("COMMAND_LONG", self.state.sysid or 1, COMPANION_COMPONENT_ID, self.state.sysid, 1,
                             json.dumps(fields))
        what = f"mode {apm_mode if self.flavour == ARDUPILOT else (px4_main, px4_sub)}"

        async def run() -> None:
            ack = await self.direct.send_command(msg)
            try:
                result = int(json.loads(ack.fields_json).get("result", -1))
            except (AttributeError, TypeError, ValueError):
                result = -1
            if result != 0:
                raise CommandRefused(f"{what} refused by system {self.state.sysid}: MAV_RESULT {result}", what,
                                     result, result in (1, 2, 4))
        return self._request(run(), what, 10.0)

    def request_takeoff(self, altitude_m: float) -> Pending:
        if not (math.isfinite(altitude_m) and altitude_m > 0):
            raise ValueError(f"takeoff altitude must be > 0 m, got {altitude_m!r}")
        return self.track(Sequence("takeoff", [
            lambda _: self._action(self.action.set_takeoff_altitude(float(altitude_m)), "set takeoff altitude"),
            lambda _: self._action(self.action.takeoff(), "takeoff")]))

    def request_offboard_global(self, lat_deg: float, lon_deg: float, rel_alt_m: float) -> Pending:
        target = _global(lat_deg, lon_deg, rel_alt_m, self._held_yaw())
        return self._request_offboard(self.offboard.set_position_global(target))

    def request_offboard(self, north_m: float, east_m: float, down_m: float) -> Pending:
        from mavsdk.asyncio.plugins.offboard import PositionNedYaw

        return self._request_offboard(self.offboard.set_position_ned(PositionNedYaw(north_m, east_m, down_m, 0.0)))

    def _request_offboard(self, first_setpoint: Any) -> Pending:
        from mavsdk.asyncio.plugins.offboard import OffboardError

        async def run() -> None:
            await first_setpoint
            try:
                await self.offboard.start()
            except OffboardError as exc:
                raise LinkError(f"offboard refused by system {self.state.sysid}: {exc}") from exc
        return self._request(run(), "offboard", 10.0)

    def request_rtl(self) -> Pending:
        return self._action(self.action.return_to_launch(), "RTL")

    def request_land(self) -> Pending:
        return self._action(self.action.land(), "LAND")

    def send_position_ned(self, north_m: float, east_m: float, down_m: float) -> None:
        from mavsdk.asyncio.plugins.offboard import PositionNedYaw

        self._fire(self.offboard.set_position_ned(PositionNedYaw(float(north_m), float(east_m),
                                                                 float(down_m), 0.0)), "setpoint")
        self.sent["SET_POSITION_TARGET_LOCAL_NED"] += 1

    def _held_yaw(self) -> float | None:
        """The heading to hold: the one at offboard start (a constant: no slow spin)."""
        if self._yaw_hold is None:
            self._yaw_hold = self.state.yaw_rad
        return self._yaw_hold

    def send_position_global(self, lat_deg: float, lon_deg: float, rel_alt_m: float,
                             vel_ned_m_s: tuple[float, float, float] | None = None) -> None:
        """Fire and forget (mavsdk streams the last setpoint itself); mavsdk's global setpoint
        has no velocity feed-forward, so ``vel_ned_m_s`` is not sent."""
        target = _global(lat_deg, lon_deg, rel_alt_m, self._held_yaw())
        self._fire(self.offboard.set_position_global(target), "setpoint")
        self.sent["SET_POSITION_TARGET_GLOBAL_INT"] += 1

    def hold(self) -> None:
        self._fire(self.action.hold(), "hold")

    def return_to_launch(self) -> None:
        self._fire(self.action.return_to_launch(), "return to launch")

    def land(self) -> None:
        self._fire(self.action.land(), "land")

