"""Full onboard decision latency, p50 / p99, on the controller's own code path.

One decision as ``mav_sat.onboard.controller.loop.FlightController`` makes it at each step:

    tracker   ``Tracker.step`` on the latest decoded scan (the scan of the decision time, which
              the decision waits for)
    features  known targets (own detected tracks + peers' reports, merged) and the state
              features (``DecisionMaker.decide`` -> ``team_features``)
    policy    ``Policy.greedy_action`` over the legal actions (inside ``decide``)
    setpoint  lattice cell -> geofence clamp -> local NED -> SET_POSITION_TARGET_LOCAL_NED
              packed by pymavlink's generated encoder (not sent)

``features``+``policy`` are timed together as ``decide``; ``total_cpu`` is the whole decision
in thread CPU time (insensitive to other processes preempting this one on a loaded host).
The peers' points are fused into the tracker after the setpoint is sent (off the critical
path, as the controller does). Scene: the shipped N=4 D policy, the agent 4 m from both of the paper's hovering targets
(two tracks in view), 10 % dropouts, three peers reporting both targets. Scans are built
and decoded beforehand (the decoder runs when a scan arrives, not at the decision).
Wall clock ``perf_counter_ns``, GC on.

    python tools/bench_latency.py [--decisions 3000] [--policy policies/n4_d.npz] [--json]

Target: p99 of the total <= 1 ms.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from mav_sat.onboard.controller.decision import DecisionMaker  # noqa: E402
from mav_sat.onboard.controller.lattice import LatticeCell  # noqa: E402
from mav_sat.onboard.controller.loop import PEER_POINT_COV, placement_for_home  # noqa: E402
from mav_sat.onboard.geofence import Geofence  # noqa: E402
from mav_sat.onboard.ranging import decode_obstacle_distance  # noqa: E402
from mav_sat.onboard.swarm import merge_points  # noqa: E402
from mav_sat.onboard.tracker import Tracker, TrackerConfig  # noqa: E402
from mav_sat.policy import load_policy  # noqa: E402
from sitl.sensor_model import RangingSensorModel  # noqa: E402

PIECES = ("tracker", "decide", "setpoint", "total", "total_cpu")


class _Null:
    def write(self, _buf: bytes) -> None:
        pass


def run(n: int, policy_path: str) -> dict[str, dict[str, float]]:
    policy = load_policy(policy_path)
    sc = policy.scenario
    fence = Geofence.from_scenario(sc, 2.0, 30.0)
    dm = DecisionMaker(policy, 0, fence, 10.0)
    lattice = LatticeCell(tuple(sc.agent_start_m))
    place = placement_for_home(47.397742, 8.545594, 488.0, tuple(sc.agent_start_m))
    mav = mavlink2.MAVLink(_Null(), 1, 192)
    tracker = Tracker(TrackerConfig.from_scenario(sc))
    own = np.array([24.0, 21.0])
    targets = np.array([[21.0, 25.0], [28.0, 21.0]]) + np.array([[0.0, -0.5], [-0.2, 0.0]])
    sensor = RangingSensorModel(max_range_m=sc.detection_radius_m, sigma_range_m=0.1, dropout_prob=0.1)
    rng = np.random.default_rng(0)
    scans = []
    for _ in range(n + 50):
        fields = sensor.obstacle_distance_fields(own, targets, rng)
        scans.append(decode_obstacle_distance(**fields).returns)
    peers = [(24.0, 28.0), (30.0, 22.0), (20.0, 20.0)]
    peer_pts = [tuple(t + rng.normal(0, 0.2, 2)) for t in targets for _ in range(3)]
    lattice.reset((24.0, 21.0))
    t_s = 0.0
    for i in range(50):  # confirm the tracks first
        t_s += 0.1
        tracker.step(t_s, own, scans[i])
    out = {p: np.empty(n) for p in PIECES}
    for i in range(n):
        t_s += 0.1
        c0 = time.thread_time_ns()
        t0 = time.perf_counter_ns()
        tracker.step(t_s, own, scans[50 + i])
        own_pts = [(float(t.x[0]), float(t.x[2])) for t in tracker.tracks if t.detected]
        t1 = time.perf_counter_ns()
        peer_merged = merge_points(peer_pts, 2.0)
        known = dm.known_targets(own_pts, peer_merged)
        d = dm.decide(lattice.at_decision((own[0], own[1])), peers, known)
        t2 = time.perf_counter_ns()
        lattice.reset((24.0, 21.0))  # stay in the scene
        n_m, e_m, d_m = place.area_to_ned(d.setpoint.x_m, d.setpoint.y_m, d.setpoint.altitude_m)
        mav.set_position_target_local_ned_send(i, 1, 1, 1, 0x0DF8, float(n_m), float(e_m), float(d_m),
                                               0, 0, 0, 0, 0, 0, 0, 0)
        t3 = time.perf_counter_ns()
        out["total_cpu"][i] = time.thread_time_ns() - c0
        # after the setpoint (not timed, as in the controller): peers' points refine own tracks
        tracker.update_points(t_s, peer_merged, PEER_POINT_COV, initiate=False)
        out["tracker"][i], out["decide"][i], out["setpoint"][i] = t1 - t0, t2 - t1, t3 - t2
        out["total"][i] = t3 - t0
    return {p: {"p50_ms": float(np.percentile(v, 50)) / 1e6, "p99_ms": float(np.percentile(v, 99)) / 1e6,
                "max_ms": float(v.max()) / 1e6} for p, v in out.items()}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--decisions", type=int, default=3000)
    ap.add_argument("--policy", default=str(ROOT / "policies" / "n4_d.npz"))
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    res = run(a.decisions, a.policy)
    if a.json:
        print(json.dumps(res))
    else:
        for p, r in res.items():
            print(f"{p:9s} p50 {r['p50_ms']:.3f} ms   p99 {r['p99_ms']:.3f} ms   max {r['max_ms']:.3f} ms")
        ok = res["total"]["p99_ms"] <= 1.0
        print(f"target p99 <= 1 ms: {'met' if ok else 'NOT met'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
