"""Decision-path latency: the pieces of one onboard decision, p50/p99 in microseconds.

One decision, as the controller runs it each scenario step (``tools/bench_latency.py`` times
the controller's own method end to end; this one splits it into pieces):

    decode    ``decode_obstacle_distance`` on a pymavlink OBSTACLE_DISTANCE message (in the
              controller this runs when the scan arrives, before the decision)
    tracker   ``Tracker.step`` on the decoded returns
    decide    the controller's :class:`~mav_sat.onboard.controller.decision.DecisionMaker` on
              the shipped policy (``--policy``): own detected tracks and the peers' merged
              reports -> known targets (``known_targets``), then ``decide``: state features,
              the policy's greedy legal action, the lattice cell, the geofence
    setpoint  the fenced setpoint -> local NED -> SET_POSITION_TARGET_LOCAL_NED packed by
              pymavlink's generated encoder (not sent)
    total     decode + tracker + decide + setpoint, timed around the whole decision
    cpu       the same decision in thread CPU time (insensitive to other load on the host;
              coarse: the kernel's clock may tick in tens of microseconds)
    fuse      after the setpoint, off the critical path as in the controller: the peers'
              points refine the own tracks (``Tracker.update_points``); not in the total

Scene: the paper's two targets hovering at their POIs 4 m from the sensor (both always in
view: two confirmed tracks), 10 % dropouts, ``--clutter`` false returns per scan (their
tentative tracks included), ``--peers`` peers each reporting both targets. Messages are built
beforehand and not timed. Wall-clock ``perf_counter_ns``, garbage collector left on (as on
the vehicle). Target for the full decision: p99 <= 1 ms.

    python tools/bench_decision.py [--decisions 5000] [--peers 3] [--clutter 0.2] [--no-gc]
    python tools/bench_decision.py --figures      # also print the tracking figures

Writes results/bench_decision.json and .md (mav_sat.experiments.harness.provenance).
"""

from __future__ import annotations

import argparse
import gc
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from mav_sat._util.cli_options import HelpFormatter
from mav_sat.experiments.harness import provenance
from mav_sat.experiments.studies.tracker_eval import PAPER_POIS, simulate, summary
from mav_sat.learning.scenario import Scenario
from mav_sat.onboard.controller.decision import DecisionMaker
from mav_sat.onboard.controller.protocol import PEER_POINT_COV
from mav_sat.onboard.frames import AreaPlacement, GeodeticOrigin
from mav_sat.onboard.geofence import Geofence
from mav_sat.onboard.ranging import RANGING_COMPONENT_ID, decode_obstacle_distance
from mav_sat.onboard.swarm import merge_points
from mav_sat.onboard.tracker import Tracker, TrackerConfig
from mav_sat.policy import load_policy
from mav_sat.sitl.sensor_model import RangingSensorModel

ROOT = Path(__file__).resolve().parents[2]

PIECES = ("decode", "tracker", "decide", "setpoint", "total", "cpu", "fuse")


class _Discard:
    """Where the packed setpoints go: nowhere (the bytes are built, not sent)."""

    def write(self, _buf: bytes) -> None:
        pass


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
    policy_path: str | Path = ROOT / "policies" / "n4_d.npz",
    warmup: int = 200,
    seed: int = 0,
) -> dict[str, np.ndarray]:
    """Time ``decisions`` decisions; returns per-piece durations in microseconds."""
    policy = load_policy(policy_path)
    scn = policy.scenario
    own = np.array([24.5, 23.0])  # 4 m from both POIs
    placement = AreaPlacement(GeodeticOrigin(47.397742, 8.545594, 488.0), home_area_m=scn.agent_start_m)
    fence = Geofence.from_scenario(scn, alt_min_m=5.0, alt_max_m=20.0)
    decider = DecisionMaker(policy, 0, fence, 10.0)
    cell = (24.0, 23.0)  # the lattice cell under the vehicle
    mav = mavlink2.MAVLink(_Discard(), srcSystem=1, srcComponent=191)
    tracker = Tracker(TrackerConfig.from_scenario(scn))
    rng = np.random.default_rng(seed + 1)
    total_n = warmup + decisions
    msgs = build_messages(total_n, own, clutter, seed)
    peers_area = [(10.0 + 5 * i, 40.0) for i in range(peers)]
    # each peer reports both targets
    peer_pts = [[tuple(p) for p in np.tile(PAPER_POIS, (peers, 1)) + rng.normal(0.0, 0.3, (2 * peers, 2))]
                for _ in range(total_n)]
    out = {p: np.empty(decisions) for p in PIECES}
    ns = time.perf_counter_ns
    cpu_ns = time.thread_time_ns
    for k in range(total_n):
        t_s = float(k)
        c0 = cpu_ns()
        t0 = ns()
        scan = decode_obstacle_distance(msgs[k])
        t1 = ns()
        tracker.step(t_s, own, scan.returns)
        t2 = ns()
        own_pts = [(float(t.x[0]), float(t.x[2])) for t in tracker.tracks if t.detected and t.confirmed]
        merged = [tuple(p) for p in merge_points(peer_pts[k], decider.merge_radius_m)]
        d = decider.decide(cell, peers_area, decider.known_targets(own_pts, merged))
        t3 = ns()
        north_m, east_m, down_m = placement.area_to_ned(d.setpoint.x_m, d.setpoint.y_m, d.setpoint.altitude_m)
        mav.set_position_target_local_ned_send(k, 1, 1, 1, 0x0DF8, float(north_m), float(east_m), float(down_m),
                                               0, 0, 0, 0, 0, 0, 0, 0)
        t4 = ns()
        c4 = cpu_ns()
        if merged:
            tracker.update_points(t_s, merged, PEER_POINT_COV, initiate=False)
        t5 = ns()
        if k >= warmup:
            i = k - warmup
            out["decode"][i] = (t1 - t0) / 1e3
            out["tracker"][i] = (t2 - t1) / 1e3
            out["decide"][i] = (t3 - t2) / 1e3
            out["setpoint"][i] = (t4 - t3) / 1e3
            out["total"][i] = (t4 - t0) / 1e3
            out["cpu"][i] = (c4 - c0) / 1e3
            out["fuse"][i] = (t5 - t4) / 1e3
    n_conf = sum(t.confirmed for t in tracker.tracks)
    if n_conf < 2:
        raise RuntimeError(f"scene broken: {n_conf} confirmed tracks at the end, expected 2")
    if decider.errors:
        raise RuntimeError(f"the decision failed {decider.errors} times: the scene is not what is meant to be timed")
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


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0], formatter_class=HelpFormatter)
    ap.add_argument("--decisions", type=int, default=5000, help="timed decisions (after 200 warm-up)")
    ap.add_argument("--peers", type=int, default=3, help="peers whose two target estimates are fused")
    ap.add_argument("--clutter", type=float, default=0.2, help="false returns per scan")
    ap.add_argument("--policy", default=None,
                    help="the policy that decides (default: policies/n4_d.npz of this repository)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the targets' paths and the sensor noise")
    ap.add_argument("--figures", action="store_true", help="also print the tracking figures")
    ap.add_argument("--no-gc", action="store_true", help="disable the garbage collector while timing")
    provenance.add_result_options(ap)
    args = ap.parse_args(argv)
    args.policy = args.policy or str(ROOT / "policies" / "n4_d.npz")
    run_ = provenance.start_cli("bench_decision", args, argv)
    if args.no_gc:
        gc.disable()
    try:
        t = run(args.decisions, args.peers, args.clutter, args.policy, seed=args.seed)
    finally:
        gc.enable()
    lines = [f"decision path, {args.decisions} decisions, {args.peers} peers, clutter {args.clutter}/scan, "
             f"policy {Path(args.policy).name} through the controller's DecisionMaker"]
    figures: dict[str, Any] = {}
    for p in PIECES:
        v = t[p]
        figures[p] = {"p50_us": float(np.percentile(v, 50)), "p99_us": float(np.percentile(v, 99)),
                      "max_us": float(v.max()), "mean_us": float(v.mean())}
        lines.append(f"{p:9s} p50 {figures[p]['p50_us']:9.1f} us, p99 {figures[p]['p99_us']:9.1f} us, "
                     f"max {figures[p]['max_us']:9.1f} us, mean {figures[p]['mean_us']:9.1f} us")
    p99 = figures["total"]["p99_us"]
    figures["target_p99_us"], figures["target_met"] = 1000.0, p99 <= 1000.0
    lines.append(f"target: total p99 <= 1000 us -> {'OK' if p99 <= 1000 else 'OVER'} ({p99:.0f} us)")
    print("\n  ".join(lines))
    if args.figures:
        print_figures()
    config = {k: getattr(args, k) for k in ("decisions", "peers", "clutter", "policy", "seed", "no_gc")}
    config["warmup"] = 200
    print(f"-> {provenance.write_result(run_, figures, lines, args.results, config)}")
    return 0

