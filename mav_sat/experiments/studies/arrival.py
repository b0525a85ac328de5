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
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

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
