"""The real mavsdk (4.x) client flies the sitl: one vehicle, then 4 vehicles from 4 client
processes, in both personas.

Each client is this file run as a program (``python tests/test_sitl_mavsdk.py --port P``):
discover, health ok, set takeoff altitude, arm, take off, offboard (PX4) or GUIDED
(ArduPilot, through mavsdk's offboard plugin) to a NED setpoint within 0.3 m, land,
auto-disarm. It prints one JSON line with what it saw.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import subprocess
import sys
import time

import pytest

pytest.importorskip("mavsdk")

SPEEDUP = 10.0
TARGET_NED = (4.0, -3.0, -10.0)


# -- the client program ----------------------------------------------------------------------
async def _wait_for(pred, timeout_s: float, what: str):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = await pred()
        if value:
            return value
        await asyncio.sleep(0.05)
    raise TimeoutError(f"timed out after {timeout_s} s waiting for {what}")


async def fly(port: int, expect_sysid: int, persona: str) -> dict:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.offboard import OffboardAsync, PositionNedYaw
    from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState, TelemetryAsync

    out: dict = {"port": port}
    m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        await m.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await m.first_autopilot(10.0)
        if system is None:
            raise TimeoutError(f"no autopilot on udpin://127.0.0.1:{port} within 10 s")
        out["sysid"] = await system.get_system_id()
        tel, action, offboard = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)

        async def healthy():
            h = await tel.health()
            return h.is_global_position_ok and h.is_home_position_ok and h.is_armable and h.is_local_position_ok
        await _wait_for(healthy, 10, "health ok")
        out["health_ok"] = True
        await action.set_takeoff_altitude(10.0)
        out["takeoff_alt"] = await action.get_takeoff_altitude()
        await action.arm()

        async def armed():
            return await tel.armed()
        await _wait_for(armed, 5, "armed")
        await action.takeoff()

        async def at_alt():
            p = await tel.position_velocity_ned()
            return p.position.down_m < -9.0
        await _wait_for(at_alt, 20, "takeoff to 10 m")
        out["in_air"] = await tel.in_air()
        n, e, d = TARGET_NED
        await offboard.set_position_ned(PositionNedYaw(n, e, d, 0.0))
        await offboard.start()

        async def offboard_mode():  # PX4 OFFBOARD; mavsdk reports ArduPilot's GUIDED as OFFBOARD too
            return await tel.flight_mode() == FlightMode.OFFBOARD
        await _wait_for(offboard_mode, 5, "flight mode OFFBOARD")
        out["offboard_mode_seen"] = True

        async def arrived():
            p = (await tel.position_velocity_ned()).position
            err = math.dist((p.north_m, p.east_m, p.down_m), TARGET_NED)
            return err if err < 0.3 else None
        out["err_m"] = await _wait_for(arrived, 20, "reaching the setpoint")
        await asyncio.sleep(0.3)
        p = (await tel.position_velocity_ned()).position
        out["err_after_m"] = math.dist((p.north_m, p.east_m, p.down_m), TARGET_NED)
        await offboard.stop()
        await action.land()

        async def disarmed():
            return not await tel.armed()
        await _wait_for(disarmed, 40, "auto-disarm after landing")

        async def on_ground():
            return await tel.landed_state() == LandedState.ON_GROUND
        await _wait_for(on_ground, 5, "landed state ON_GROUND")
        out["landed_state"] = (await tel.landed_state()).name
        out["ok"] = out["sysid"] == expect_sysid and out["landed_state"] == LandedState.ON_GROUND.name
    finally:
        m.destroy()
    return out


async def ground_station(port: int, n: int, arm_sysid: int) -> dict:
    """mavsdk as a ground station on the shared GCS port: sees ``n`` systems, arms one."""
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        await m.add_any_connection(f"udpin://127.0.0.1:{port}")

        async def all_seen():
            systems = await m.get_systems()
            ids = sorted([await s.get_system_id() for s in systems if await s.has_autopilot()])
            return (ids, systems) if len(ids) >= n else None
        ids, systems = await _wait_for(all_seen, 10, f"{n} systems")
        by_id = {await s.get_system_id(): s for s in systems}
        target = by_id[arm_sysid]
        await ActionAsync(target).arm()
        tel = TelemetryAsync(target)

        async def armed():
            return await tel.armed()
        await _wait_for(armed, 5, "armed")
        others = [await TelemetryAsync(by_id[i]).armed() for i in ids if i != arm_sysid]
        return {"ok": True, "sysids": ids, "others_armed": others}
    finally:
        m.destroy()


def client_main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--port", type=int, required=True)
    ap.add_argument("--sysid", type=int, required=True)
    ap.add_argument("--persona", required=True)
    ap.add_argument("--gcs", type=int, default=0, help="act as a ground station expecting this many systems")
    a = ap.parse_args()
    try:
        job = ground_station(a.port, a.gcs, a.sysid) if a.gcs else fly(a.port, a.sysid, a.persona)
        res = asyncio.run(asyncio.wait_for(job, 90))
    except Exception as exc:  # report, do not hang: the test reads this line
        res = {"ok": False, "error": f"{type(exc).__name__}: {exc}"}
    print(json.dumps(res, default=str), flush=True)
    return 0 if res.get("ok") else 1


# -- the tests -------------------------------------------------------------------------------
def _run_clients(persona: str, n: int, tmp_path) -> list[dict]:
    from mav_sat.sitl.testing import SitlProcess

    # mavsdk 4.1 asks for no streams: an ArduCopter it flies has its stream-rate parameters set;
    # it arms in STABILIZE, which ArduCopter allows only with the throttle stick at zero
    sitl = SitlProcess(["--vehicles", str(n), "--persona", persona, "--speedup", str(SPEEDUP),
                        "--apm-streams", "configured", "--apm-throttle-low"],
                       log_path=tmp_path / "sitl.log")
    clients = []
    try:
        for i in range(n):
            clients.append(subprocess.Popen(
                [sys.executable, __file__, "--port", str(sitl.ports.offboard_base + i), "--sysid", str(i + 1),
                 "--persona", persona], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True))
        results = []
        for c in clients:
            try:
                out, _ = c.communicate(timeout=300)
            except subprocess.TimeoutExpired:
                c.kill()
                out, _ = c.communicate(timeout=5)
            lines = [ln for ln in out.splitlines() if ln.startswith("{")]
            results.append(json.loads(lines[-1]) if lines else {"ok": False, "error": "no output"})
        assert sitl.alive(), "sitl died during the flight"
    finally:
        for c in clients:
            if c.poll() is None:
                c.kill()
                c.wait(5)
        code, summary = sitl.stop()
    assert code == 0, f"sitl exit code {code}"
    vehicles = json.loads(summary)["vehicles"]
    for r, v in zip(results, vehicles, strict=True):
        r["sitl"] = v  # the sitl's view, to explain a failure
    return results


@pytest.mark.integration
@pytest.mark.parametrize("persona", ["px4", "ardupilot"])
def test_mavsdk_flies_one_vehicle(persona, tmp_path):
    (res,) = _run_clients(persona, 1, tmp_path)
    assert res.get("ok"), res
    assert res["err_m"] < 0.3
    assert res["err_after_m"] < 0.3
    assert abs(res["takeoff_alt"] - 10.0) < 1e-3


@pytest.mark.slow
@pytest.mark.integration
@pytest.mark.parametrize("persona", ["px4", "ardupilot"])
def test_mavsdk_flies_four_vehicles_each_from_its_own_process(persona, tmp_path):
    results = _run_clients(persona, 4, tmp_path)
    for i, res in enumerate(results):
        assert res.get("ok"), f"vehicle {i}: {res}"
        assert res["sysid"] == i + 1
        assert res["err_m"] < 0.3


@pytest.mark.slow
@pytest.mark.integration
def test_mavsdk_ground_station_on_the_shared_gcs_port_sees_all_and_arms_one(tmp_path):
    from mav_sat.sitl.testing import SitlProcess

    with SitlProcess(["--vehicles", "4", "--persona", "px4", "--speedup", "5"], log_path=tmp_path / "sitl.log") as s:
        c = subprocess.run([sys.executable, __file__, "--port", str(s.ports.gcs), "--sysid", "3", "--persona", "px4",
                            "--gcs", "4"], capture_output=True, text=True, timeout=300)
        lines = [ln for ln in c.stdout.splitlines() if ln.startswith("{")]
        res = json.loads(lines[-1]) if lines else {"ok": False, "error": c.stderr[-500:]}
        assert res.get("ok"), res
        assert res["sysids"] == [1, 2, 3, 4] and res["others_armed"] == [False, False, False]
        code, out = s.stop()
    assert code == 0
    armed = [v["armed"] for v in json.loads(out)["vehicles"]]
    assert armed == [False, False, True, False]


if __name__ == "__main__":
    sys.exit(client_main())
