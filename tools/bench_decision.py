"""Decision-path latency: the pieces of one onboard decision, p50/p99 in microseconds.

One decision, as the controller will run it each scenario step:

    decode    ``decode_obstacle_distance`` on a pymavlink OBSTACLE_DISTANCE message
    tracker   ``Tracker.step`` on the decoded returns, then one ``Tracker.update_points``
              with every peer's two target estimates (``source_ids`` = peer)
    policy    the DecisionHook: state features + greedy policy -> action index.
              Placeholder (always "stay") until the lead plugs the real one in with
              ``--hook module:function`` or ``main(hook=...)``
    setpoint  action -> lattice target (snap) -> geofence clamp -> local NED
    total     all of the above, timed around the whole decision
    cpu       the same decision in thread CPU time (insensitive to other load on the host;
              coarse: the kernel's clock may tick in tens of microseconds)

Scene: the paper's two targets hovering at their POIs 4 m from the sensor (both always in
view: two confirmed tracks), 10 % dropouts, ``--clutter`` false returns per scan (their
tentative tracks included). Messages are built beforehand and not timed. Wall-clock
``perf_counter_ns``, garbage collector left on (as on the vehicle).
Target for the full decision (tracker + features + policy + setpoint): p99 <= 1 ms.

    python tools/bench_decision.py [--decisions 5000] [--peers 3] [--clutter 0.2] [--no-gc]
    python tools/bench_decision.py --figures      # also print the tracking figures
    python tools/bench_decision.py --hook mypkg.mymod:decide

A hook is ``hook(own_pos_area, tracks, peers_area) -> int``: ``own_pos_area`` (2,) m,
``tracks`` the ``list[Track]`` after the update, ``peers_area`` (P, 2) peers' positions;
it returns an index into ``Scenario.action_deltas_m``.
"""

from __future__ import annotations

import argparse
import gc
import importlib
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from mav_sat.experiments.tracker_eval import PAPER_POIS, simulate, summary
from mav_sat.learning.scenario import Scenario
from mav_sat.onboard.frames import AreaPlacement, GeodeticOrigin
from mav_sat.onboard.geofence import Geofence
from mav_sat.onboard.ranging import RANGING_COMPONENT_ID, decode_obstacle_distance
from mav_sat.onboard.tracker import Track, Tracker, TrackerConfig
from sitl.sensor_model import RangingSensorModel

DecisionHook = Callable[[np.ndarray, list[Track], np.ndarray], int]
"""``hook(own_pos_area, tracks, peers_area) -> action index``: features + policy."""

PIECES = ("decode", "tracker", "policy", "setpoint", "total")


def stay_hook(own_pos_area: np.ndarray, tracks: list[Track], peers_area: np.ndarray) -> int:
    """Placeholder policy: always action 0 ("stay"). Replace with features + policy."""
    return 0


def load_hook(spec: str) -> DecisionHook:
    """``"package.module:function"`` -> the function."""
    mod, _, attr = spec.partition(":")
    if not mod or not attr:
        raise ValueError(f"--hook must look like package.module:function, got {spec!r}")
    fn = getattr(importlib.import_module(mod), attr)
    if not callable(fn):
        raise ValueError(f"--hook {spec!r} is not callable")
    return fn


def build_messages(n: int, own: np.ndarray, clutter: float, seed: int) -> list:
    """``n`` OBSTACLE_DISTANCE messages of the hovering scene, packed and re-parsed."""
    rng = np.random.default_rng(seed)
    sensor = RangingSensorModel(false_return_rate=clutter)
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=RANGING_COMPONENT_ID)
    parser = mavlink2.MAVLink(None)
    msgs = []
    for k in range(n):
        f = sensor.obstacle_distance_fields(own, PAPER_POIS, rng)
        f["time_usec"] = k * 1_000_000
        m = mav.obstacle_distance_encode(**f)
        msgs.append(parser.decode(bytearray(m.pack(mav))))  # what a pymavlink link hands over
    return msgs


def run(
    decisions: int = 5000,
    peers: int = 3,
    clutter: float = 0.2,
    hook: DecisionHook | None = None,
    warmup: int = 200,
    seed: int = 0,
) -> dict[str, np.ndarray]:
    """Time ``decisions`` decisions; returns per-piece durations in microseconds."""
    hook = hook if hook is not None else stay_hook
    scn = Scenario()
    own = np.array([24.5, 23.0])  # 4 m from both POIs
    placement = AreaPlacement(GeodeticOrigin(47.397742, 8.545594, 488.0), home_area_m=scn.agent_start_m)
    fence = Geofence.from_scenario(scn, alt_min_m=5.0, alt_max_m=20.0)
    deltas = scn.action_deltas_m
    alt_m = 10.0
    last_safe = (float(own[0]), float(own[1]), alt_m)
    tracker = Tracker(TrackerConfig.from_scenario(scn))
    rng = np.random.default_rng(seed + 1)
    total_n = warmup + decisions
    msgs = build_messages(total_n, own, clutter, seed)
    peers_area = np.array([[10.0 + 5 * i, 40.0] for i in range(peers)]).reshape(-1, 2)
    # each peer reports both targets: (2 * peers, 2) points, one call with source ids
    peer_pts = [np.tile(PAPER_POIS, (peers, 1)) + rng.normal(0.0, 0.3, (2 * peers, 2)) for _ in range(total_n)]
    peer_src = np.repeat(np.arange(peers), 2)
    peer_cov = np.eye(2) * 0.09
    out = {p: np.empty(decisions) for p in PIECES}
    out["cpu"] = np.empty(decisions)
    ns = time.perf_counter_ns
    cpu_ns = time.thread_time_ns
    for k in range(total_n):
        t_s = float(k)
        c0 = cpu_ns()
        t0 = ns()
        scan = decode_obstacle_distance(msgs[k])
        t1 = ns()
        tracks = tracker.step(t_s, own, scan)
        if peers:
            tracker.update_points(t_s, peer_pts[k], peer_cov, source_ids=peer_src)
            tracks = tracker.tracks
        t2 = ns()
        action = hook(own, tracks, peers_area)
        t3 = ns()
        target = own + deltas[action]
        sx, sy, _ = fence.snap_to_lattice(target[0], target[1], 1.0, scn.agent_start_m)
        x, y, a, _ = fence.clamp(sx, sy, alt_m, fallback=last_safe)
        last_safe = (x, y, a)
        north_m, east_m, down_m = placement.area_to_ned(x, y, a)
        t4 = ns()
        c4 = cpu_ns()
        if k >= warmup:
            i = k - warmup
            out["decode"][i] = (t1 - t0) / 1e3
            out["tracker"][i] = (t2 - t1) / 1e3
            out["policy"][i] = (t3 - t2) / 1e3
            out["setpoint"][i] = (t4 - t3) / 1e3
            out["total"][i] = (t4 - t0) / 1e3
            out["cpu"][i] = (c4 - c0) / 1e3
    n_conf = sum(t.confirmed for t in tracker.tracks)
    if n_conf < 2:
        raise RuntimeError(f"scene broken: {n_conf} confirmed tracks at the end, expected 2")
    return out


def print_figures() -> None:
    """The tracking figures of tests/test_tracker.py, on disjoint seed batches."""
    sensor = RangingSensorModel(sigma_range_m=0.5, dropout_prob=0.1, false_return_rate=0.2)
    cfg_10hz = TrackerConfig.from_scenario(Scenario(), scan_period_s=0.1)
    cases: list[tuple[str, int, dict[str, Any]]] = [
        ("crossing 1 Hz", 0, dict(hover=False, steps=70, sensor_at=(14.1, 34.3))),
        ("following 1 Hz", 100, dict(hover=True, steps=45, follow=(0, (2.0, 44.0)))),
        ("two at POIs 1 Hz", 200, dict(hover=True, steps=45, sensor_at=(24.5, 23.0))),
        ("following 10 Hz", 100, dict(hover=True, steps=400, follow=(0, (2.0, 44.0)),
                                      config=cfg_10hz, scan_period_s=0.1)),
        ("two at POIs 10 Hz", 200, dict(hover=True, steps=400, sensor_at=(24.5, 23.0),
                                        config=cfg_10hz, scan_period_s=0.1)),
    ]
    keys = ("rmse_m", "raw_rmse_m", "ospa_m", "ospa_steady_m", "lag_median", "lag_p90",
            "id_switches", "false_confirmed")
    print("tracking figures (RMSE/OSPA in m, lag in scans; 20 runs per 1 Hz batch, 3 per 10 Hz):")
    print(f"  {'case':18s} {'batch':>5s} " + " ".join(f"{k:>15s}" for k in keys))
    for name, offset, kw in cases:
        runs = 3 if "10 Hz" in name else 20
        for base in (0, 1000, 2000):
            res = [simulate(base + offset + s, sensor=sensor, **kw) for s in range(runs)]
            s = summary(res)
            print(f"  {name:18s} {base:5d} " + " ".join(f"{s[k]:15.3f}" for k in keys))


def main(argv: Sequence[str] | None = None, hook: DecisionHook | None = None) -> dict[str, np.ndarray]:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--decisions", type=int, default=5000, help="timed decisions (after 200 warm-up)")
    ap.add_argument("--peers", type=int, default=3, help="peers whose two target estimates are fused")
    ap.add_argument("--clutter", type=float, default=0.2, help="false returns per scan")
    ap.add_argument("--hook", default=None, help="features + policy as package.module:function")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--figures", action="store_true", help="also print the tracking figures")
    ap.add_argument("--no-gc", action="store_true", help="disable the garbage collector while timing")
    args = ap.parse_args(argv)
    if args.hook:
        hook = load_hook(args.hook)
    if args.no_gc:
        gc.disable()
    try:
        t = run(args.decisions, args.peers, args.clutter, hook, seed=args.seed)
    finally:
        gc.enable()
    name = "placeholder (stay)" if hook is None else getattr(hook, "__name__", repr(hook))
    print(f"decision path, {args.decisions} decisions, {args.peers} peers, clutter {args.clutter}/scan, "
          f"policy hook: {name}")
    print(f"  {'piece':9s} {'p50 us':>9s} {'p99 us':>9s} {'max us':>9s} {'mean us':>9s}")
    for p in (*PIECES, "cpu"):
        v = t[p]
        print(f"  {p:9s} {np.percentile(v, 50):9.1f} {np.percentile(v, 99):9.1f} {v.max():9.1f} {v.mean():9.1f}")
    p99 = float(np.percentile(t["total"], 99))
    print(f"  target: total p99 <= 1000 us -> {'OK' if p99 <= 1000 else 'OVER'} ({p99:.0f} us"
          f"{', policy hook is a placeholder' if hook is None else ''})")
    if args.figures:
        print_figures()
    return t


if __name__ == "__main__":
    main()
