"""Arrival error: how far behind the policy's lattice a real autopilot flies.

The policy moves a vehicle 0, 1 or 3 m every ``dt_s``; the controller sends each new cell as a
position-only setpoint (SET_POSITION_TARGET_LOCAL_NED, type_mask 0x0DF8) and streams it until
the next decision. The *arrival error* of decision ``k`` is the horizontal distance between the
cell commanded at decision ``k`` and the position the autopilot itself reports
(LOCAL_POSITION_NED) when decision ``k + 1`` is made, ``dt_s`` later on the autopilot's clock.

:func:`policy_moves` takes the moves the shipped policy makes (agent ``j``, greedy, in the
simulator, on seeded episodes); :func:`fly_moves` flies them through plain pymavlink on any
autopilot (PX4 OFFBOARD, ArduCopter GUIDED, or the project's fake) and measures the errors.
The moves are flown around the point where the vehicle hovers after takeoff (area x = east,
y = north), so the EKF origin does not matter here. The tool ``tools/arrival_error.py`` runs it
on real PX4 SIH, real ArduCopter and the fake and writes ``results/arrival_error.json``.

The *excursion* is how far the reported position ever went outside the box of the cells
commanded so far (per axis, m): the overshoot a geofence margin must absorb, since a cell on
the area's edge is the extreme of every box that contains it. :func:`edge_moves` is the
worst case the policy's moves allow: 3 m moves every step along each axis (3 m/s, the
fastest the lattice goes), then a stop, in all four directions; ``tools/arrival_error.py
--pattern edge`` flies it (``results/edge_overshoot.json``).

Imports: numpy, pymavlink (through the connection passed in), ``mav_sat.learning``, ``mav_sat.policy``.

``python tools/arrival_error.py`` (:func:`main`):
Arrival error of the policy's lattice moves on real PX4 SIH, real ArduCopter and the fake.

For each autopilot: start it (real firmware in a network namespace of its own, the fake as
``python -m mav_sat.sitl`` on free loopback ports), take off to 10 m, fly agent 0's first ``--steps``
moves of ``policies/n4_d.npz`` (greedy, seeded episodes) one per second of autopilot time with
position-only setpoints, and measure at each next decision the distance between the commanded
cell and the position the autopilot reports (mav_sat.experiments.studies.arrival). Writes
results/<name>.json and .md (mav_sat.experiments.harness.provenance; a dirty tree is refused).

    nice -n 19 python tools/arrival_error.py
    nice -n 19 python tools/arrival_error.py --only arducopter --param WPNAV_ACCEL=800 --name arrival_error_ac_tuned
    nice -n 19 python tools/arrival_error.py --pattern edge      # results/edge_overshoot.json

Every result also gives the *excursion*: how far the reported position went outside the box of
the cells commanded so far (the overshoot a fence margin must absorb; ``--pattern edge`` flies
full-speed 3 m runs that stop, in all four directions, its worst case).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mav_sat._util.cli_options import HelpFormatter
from mav_sat.experiments.harness import provenance
from mav_sat.experiments.harness.firmware import FirmwareInstance, find_firmware
from mav_sat.experiments.harness.netns import NetNamespace
from mav_sat.onboard.link.pymavlink_link import mavlink2_connection

M_SET_MESSAGE_INTERVAL = 511
M_DO_SET_MODE = 176
M_ARM_DISARM = 400
M_NAV_TAKEOFF = 22
POSITION_ONLY_MASK = 0x0DF8
MAV_FRAME_LOCAL_NED = 1
LOCAL_POSITION_NED_ID = 32
EXTENDED_SYS_STATE_ID = 245
PX4_AUTOPILOT = 12
ARDUPILOT_AUTOPILOT = 3


def edge_moves(run_steps: int = 8, stop_steps: int = 4) -> list[tuple[float, float]]:
    """West ``run_steps`` x 3 m, stop, east twice as far (past the start), stop, then the same
    south and north: four full-speed (3 m/s) approaches to a new extreme, each followed by
    ``stop_steps`` decisions of "stay", in which the overshoot shows."""
    out: list[tuple[float, float]] = []
    for d in ((-3.0, 0.0), (3.0, 0.0), (0.0, -3.0), (0.0, 3.0)):
        n = run_steps if d[0] + d[1] < 0 else 2 * run_steps
        out += [d] * n + [(0.0, 0.0)] * stop_steps
    return out


def policy_moves(policy_path: str, agent: int, steps: int, seed: int = 12345) -> list[tuple[float, float]]:
    """The first ``steps`` moves ``(dx_m, dy_m)`` (area frame) of agent ``agent`` flying the policy
    greedily in the simulator on episodes sampled from ``seed`` (episode after episode)."""
    from mav_sat.learning.episodes import sample_episodes
    from mav_sat.learning.training import greedy_scores
    from mav_sat.policy import load_policy

    pol = load_policy(policy_path)
    sc = pol.scenario
    n_ep = max(1, math.ceil(steps / sc.horizon_steps))
    eps = sample_episodes(sc, n_ep, seed)
    _, pos, _, _ = greedy_scores(sc, pol.coder, pol.weights, eps.trajectories(sc), pol.empty_distance_m,
                                 record=True)
    moves = np.diff(np.asarray(pos)[:, :, agent, :], axis=1).reshape(-1, 2)  # (E*T, 2)
    return [(float(dx), float(dy)) for dx, dy in moves[:steps]]


@dataclass
class ArrivalRun:
    """The measurement of one flight.

    Attributes:
        errors_m: arrival error of each decision (m), in order.
        step_m: length of the move commanded at that decision (0, 1 or 3 m; diagonal moves
            do not occur in the paper's action set).
        settle_m: distance from the last cell 3 s (autopilot time) after the last decision.
        takeoff_wall_s: wall time from the first arming attempt to hovering at the altitude (s).
        excursion_m: the largest distance (m) the reported position went outside the box of
            the cells commanded so far, along either axis (see the module docstring).
    """

    errors_m: list[float] = field(default_factory=list)
    step_m: list[float] = field(default_factory=list)
    settle_m: float = math.nan
    takeoff_wall_s: float = math.nan
    excursion_m: float = 0.0

    def stats(self) -> dict[str, Any]:
        err, step = np.asarray(self.errors_m), np.asarray(self.step_m)

        def pct(x: np.ndarray) -> dict[str, Any]:
            if x.size == 0:
                return {"n": 0, "p50_m": None, "p99_m": None, "max_m": None}
            return {"n": int(x.size), "p50_m": round(float(np.percentile(x, 50)), 3),
                    "p99_m": round(float(np.percentile(x, 99)), 3), "max_m": round(float(x.max()), 3)}

        return {"all": pct(err), "after_0m": pct(err[step < 0.5]),
                "after_1m": pct(err[(step > 0.5) & (step < 2)]), "after_3m": pct(err[step >= 2]),
                "settle_3s_m": round(self.settle_m, 3), "takeoff_s": round(self.takeoff_wall_s, 1),
                "excursion_max_m": round(self.excursion_m, 3),
                "errors_m": [round(e, 3) for e in self.errors_m], "step_m": self.step_m}


class _Vehicle:
    """Plain pymavlink view of one autopilot: latest local position and autopilot time."""

    def __init__(self, conn: Any, sysid: int) -> None:
        self.conn = conn
        self.sysid = sysid
        self.ned: tuple[float, float, float] | None = None
        self.time_s: float | None = None
        self.autopilot: int | None = None
        self.armed = False
        self.acks: dict[int, int] = {}
        #: ``[n_min, n_max, e_min, e_max]`` of the cells commanded so far (None: not measuring)
        self.box: list[float] | None = None
        self.excursion_m = 0.0

    def command_cell(self, n: float, e: float) -> None:
        """Widen the commanded box by the cell ``(n, e)`` (local NED, m)."""
        if self.box is None:
            self.box = [n, n, e, e]
        else:
            b = self.box
            b[0], b[1], b[2], b[3] = min(b[0], n), max(b[1], n), min(b[2], e), max(b[3], e)

    def _measure(self) -> None:
        if self.box is None or self.ned is None:
            return
        n, e = self.ned[0], self.ned[1]
        b = self.box
        self.excursion_m = max(self.excursion_m, b[0] - n, n - b[1], b[2] - e, e - b[3])

    def pump(self, timeout_s: float = 0.02) -> None:
        msg = self.conn.recv_match(blocking=True, timeout=timeout_s)
        while msg is not None:
            if msg.get_type() != "BAD_DATA" and msg.get_srcSystem() == self.sysid and msg.get_srcComponent() == 1:
                t = msg.get_type()
                if t == "LOCAL_POSITION_NED":
                    self.ned = (float(msg.x), float(msg.y), float(msg.z))
                    self.time_s = msg.time_boot_ms / 1000.0
                    self._measure()
                elif t == "HEARTBEAT":
                    self.autopilot = int(msg.autopilot)
                    self.armed = bool(msg.base_mode & 128)
                elif t == "COMMAND_ACK":
                    self.acks[int(msg.command)] = int(msg.result)
            msg = self.conn.recv_match(blocking=False)

    def command(self, cmd: int, *params: float, timeout_s: float = 2.0) -> int | None:
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        self.acks.pop(cmd, None)
        self.conn.mav.command_long_send(self.sysid, 1, cmd, 0, *p)
        deadline_wall_s = time.monotonic() + timeout_s
        while time.monotonic() < deadline_wall_s and cmd not in self.acks:
            self.pump(0.05)
        return self.acks.get(cmd)

    def setpoint(self, n: float, e: float, d: float) -> None:
        self.conn.mav.set_position_target_local_ned_send(
            0, self.sysid, 1, MAV_FRAME_LOCAL_NED, POSITION_ONLY_MASK, n, e, d, 0, 0, 0, 0, 0, 0, 0, 0)


def _wait(v: _Vehicle, until: Any, timeout_s: float, tick: Any = None, what: str = "") -> None:
    deadline_wall_s = time.monotonic() + timeout_s
    next_tick_wall_s = 0.0
    while not until():
        if time.monotonic() > deadline_wall_s:
            raise TimeoutError(f"arrival: {what} within {timeout_s} s")
        if tick is not None and time.monotonic() >= next_tick_wall_s:
            tick()
            next_tick_wall_s = time.monotonic() + 0.05
        v.pump(0.02)


def fly_moves(conn: Any, sysid: int, moves_m: list[tuple[float, float]], dt_s: float = 1.0,
              altitude_m: float = 10.0, ready_timeout_s: float = 120.0) -> ArrivalRun:
    """Take off, fly ``moves_m`` one per ``dt_s`` of autopilot time, measure each arrival error.

    ``conn`` is a pymavlink connection to the autopilot's companion/API link; ArduPilot (its
    HEARTBEAT says) is flown in GUIDED after a NAV_TAKEOFF, anything else in PX4 OFFBOARD
    (setpoints streamed before the switch, armed in offboard).
    """
    v = _Vehicle(conn, sysid)
    for mid, hz in ((LOCAL_POSITION_NED_ID, 20.0), (EXTENDED_SYS_STATE_ID, 2.0)):
        v.command(M_SET_MESSAGE_INTERVAL, mid, 1e6 / hz)
    _wait(v, lambda: v.ned is not None and v.autopilot is not None, ready_timeout_s,
          tick=lambda: v.command(M_SET_MESSAGE_INTERVAL, LOCAL_POSITION_NED_ID, 5e4, timeout_s=0.5),
          what="no LOCAL_POSITION_NED")
    assert v.ned is not None
    n0, e0, d0 = v.ned
    d_hover = d0 - altitude_m
    run = ArrivalRun()
    arm_start_wall_s = time.monotonic()
    deadline_wall_s = arm_start_wall_s + ready_timeout_s
    ardupilot = v.autopilot == ARDUPILOT_AUTOPILOT
    while not v.armed:  # the EKF / GPS may need a while before arming is allowed
        if time.monotonic() > deadline_wall_s:
            raise TimeoutError(f"arrival: vehicle {sysid} could not be armed within {ready_timeout_s} s")
        if ardupilot:
            v.command(M_DO_SET_MODE, 1, 4)  # GUIDED
            if v.command(M_ARM_DISARM, 1) == 0:
                v.command(M_NAV_TAKEOFF, 0, 0, 0, math.nan, 0, 0, altitude_m)
        else:
            for _ in range(10):
                v.setpoint(n0, e0, d_hover)
                v.pump(0.05)
            v.command(M_DO_SET_MODE, 1, 6)  # OFFBOARD
            v.setpoint(n0, e0, d_hover)
            v.command(M_ARM_DISARM, 1)
        for _ in range(20):
            v.pump(0.05)
            if not ardupilot:
                v.setpoint(n0, e0, d_hover)
    if ardupilot:
        _wait(v, lambda: v.ned is not None and v.ned[2] < d_hover + 0.5, 60.0, what="takeoff")
        v.command(M_DO_SET_MODE, 1, 4)
    target = (n0, e0, d_hover)
    _wait(v, lambda: v.ned is not None and math.dist(v.ned, target) < 0.3, 60.0,
          tick=lambda: v.setpoint(*target), what=f"hover at {altitude_m} m")
    run.takeoff_wall_s = time.monotonic() - arm_start_wall_s
    assert v.time_s is not None
    t0 = v.time_s + 0.5
    cell = (n0, e0)
    v.command_cell(*cell)
    for k in range(len(moves_m) + 1):
        t_dec = t0 + k * dt_s
        _wait(v, lambda t=t_dec: v.time_s is not None and v.time_s >= t, 10.0 * dt_s + 10.0,
              tick=lambda c=cell: v.setpoint(c[0], c[1], d_hover), what="autopilot clock")
        assert v.ned is not None
        if k > 0:
            run.errors_m.append(math.hypot(v.ned[0] - cell[0], v.ned[1] - cell[1]))
        if k == len(moves_m):
            break
        dx, dy = moves_m[k]
        run.step_m.append(round(math.hypot(dx, dy), 3))
        cell = (cell[0] + dy, cell[1] + dx)  # area y = north, x = east
        v.command_cell(*cell)
        v.setpoint(cell[0], cell[1], d_hover)
    t_end = t0 + len(moves_m) * dt_s + 3.0
    _wait(v, lambda: v.time_s is not None and v.time_s >= t_end, 20.0,
          tick=lambda: v.setpoint(cell[0], cell[1], d_hover), what="settling")
    assert v.ned is not None
    run.settle_m = math.hypot(v.ned[0] - cell[0], v.ned[1] - cell[1])
    run.excursion_m = v.excursion_m
    return run


KINDS = ("px4-sih", "arducopter", "fake-px4", "fake-ardupilot")


def _connect(url: str, sysid: int, netns: NetNamespace | None, timeout_s: float = 60.0) -> Any:
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            if netns is not None:
                with netns.entered():
                    conn = mavlink2_connection(url, 245, 190, None, autoreconnect=False)
            else:
                conn = mavlink2_connection(url, 245, 190, None, autoreconnect=False)
            break
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.3)
    hb = None
    while hb is None and time.monotonic() < deadline:
        m = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=1.0)
        if m is not None and m.get_srcSystem() == sysid and m.get_srcComponent() == 1:
            hb = m
    if hb is None:
        raise TimeoutError(f"no HEARTBEAT from system {sysid} on {url} within {timeout_s} s")
    return conn


def _params(pairs: list[str]) -> dict[str, float]:
    out = {}
    for p in pairs:
        name, _, val = p.partition("=")
        try:
            out[name.strip()] = float(val)
        except ValueError:
            raise ValueError(f"--param must be NAME=VALUE, got {p!r}") from None
    return out


def measure(kind: str, moves: list[tuple[float, float]], params: dict[str, float]) -> dict[str, Any]:
    if kind.startswith("fake-"):
        from mav_sat.sitl.testing import SitlProcess

        persona = kind.split("-", 1)[1]
        with SitlProcess(["--vehicles", "1", "--persona", persona, "--speedup", "1", "--no-start-when-ready",
                          "--autostart-delay-s", "100000"]) as sitl:
            conn = _connect(f"udpin:127.0.0.1:{sitl.ports.offboard_base}", 1, None)
            try:
                return {"kind": kind, "params": params, **fly_moves(conn, 1, moves).stats()}
            finally:
                conn.close()
    fw, why = find_firmware(kind)
    if fw is None:
        return {"kind": kind, "skipped": why}
    with NetNamespace() as ns:
        inst = FirmwareInstance(fw, ns, 9, params=params).start()
        try:
            conn = _connect(inst.companion_url, inst.sysid, ns)
            try:
                return {"kind": kind, "params": params, **fly_moves(conn, inst.sysid, moves).stats()}
            finally:
                conn.close()
        finally:
            inst.stop()


def _p50_p99(stats: dict) -> str:
    """Stored in mm already (``measure``): printed as stored; no such moves: "none"."""
    if not stats.get("n"):
        return "none"
    return f"p50 {stats['p50_m']:g} / p99 {stats['p99_m']:g} m"


def _line(r: dict) -> str:
    text = (f"{r['kind']} {r.get('params') or 'defaults'}: all {_p50_p99(r['all'])}; after 1 m steps "
            f"{_p50_p99(r['after_1m'])}, after 3 m steps {_p50_p99(r['after_3m'])}; 3 s after the last "
            f"{'-' if r['settle_3s_m'] is None else format(r['settle_3s_m'], 'g')} m")
    if r.get("excursion_max_m") is not None:  # results before the edge pattern have none
        text += f"; largest excursion outside the commanded cells' box {r['excursion_max_m']:g} m"
    return text


def summary_lines(doc: dict) -> list[str]:
    """The .md's lines of a stored result (``tools/render_results.py`` re-renders from them)."""
    return [_line(r) for r in doc["figures"]["results"] if "all" in r]


#: The first line of ``python tools/...``'s help.
CLI_DESCRIPTION = "Arrival error of the policy's lattice moves on real PX4 SIH, real ArduCopter and the fake."


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=CLI_DESCRIPTION, formatter_class=HelpFormatter)
    p.add_argument("--policy", default="policies/n4_d.npz", help="policy file whose moves are flown")
    p.add_argument("--agent", type=int, default=0, help="the team member K whose moves are flown")
    p.add_argument("--steps", type=int, default=30, help="decisions flown")
    p.add_argument("--seed", type=int, default=12345, help="seed of the sampled episodes the moves come from")
    p.add_argument("--only", action="append", choices=KINDS, help="measure only these autopilots (repeatable)")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="autopilot parameter at start (real firmware only; repeat)")
    p.add_argument("--pattern", choices=("policy", "edge"), default="policy",
                   help="policy: the policy's first --steps moves; edge: full-speed 3 m runs that stop "
                        "(mav_sat.experiments.studies.arrival.edge_moves)")
    p.add_argument("--name", default=None,
                   help="result name: results/<name>.json and .md (default arrival_error, or edge_overshoot "
                        "with --pattern edge)")
    provenance.add_result_options(p)
    args = p.parse_args(argv)
    if args.name is None:
        args.name = "edge_overshoot" if args.pattern == "edge" else "arrival_error"
    run = provenance.start_cli(args.name, args, argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    moves = edge_moves() if args.pattern == "edge" else policy_moves(args.policy, args.agent, args.steps, args.seed)
    try:
        params = _params(args.param)
    except ValueError as exc:
        p.error(str(exc))  # one line and exit 2, like every bad option
    results = []
    for kind in args.only or KINDS:
        logging.info("measuring %s", kind)
        res = measure(kind, moves, params if not kind.startswith("fake-") else {})
        logging.info("%s: %s", kind, {k: res.get(k) for k in ("all", "after_1m", "after_3m", "settle_3s_m",
                                                              "excursion_max_m")})
        results.append(res)
    config = {"what": "arrival error: |commanded cell - reported position| at the next decision; excursion: "
                      "largest distance outside the box of the cells commanded so far",
              "pattern": args.pattern,
              "policy": args.policy, "agent": args.agent, "steps": args.steps, "seed": args.seed, "params": params}
    figures = {"results": results}
    provenance.write_result(run, figures, summary_lines({"figures": figures, "config": config}), args.results, config)
    print(json.dumps([{k: r.get(k) for k in ("kind", "params", "all", "after_1m", "after_3m", "settle_3s_m",
                                              "excursion_max_m", "skipped")} for r in results], indent=1))
    return 0
