"""Onboard decision latency on the controller's own code path, beside the wait designed into it.

A real :class:`~mav_sat.onboard.controller.loop.FlightController` (configuration, the shipped
policy, its DecisionMaker, tracker and peer table) with real pymavlink links on loopback: the
autopilot link (``PymavlinkLink``) sends its setpoints to a UDP socket of this benchmark, the
swarm link (``SwarmLink``) its own target reports to another. The autopilot's clock is this
benchmark's: ``VehicleState.time_s`` and the position are set at every tick, as the link sets
them when telemetry comes. Per decision ``k`` at ``t_k`` (autopilot time):

* the controller's episode step (:func:`mav_sat.onboard.controller.protocol.episode_step`, which
  decides through :func:`~mav_sat.onboard.controller.protocol.decide`) runs every ``--tick-ms``
  (its loop polls the link every 10 ms);
* the ranging scan of ``t_k`` arrives ``--scan-delay-ms`` after ``t_k``: OBSTACLE_DISTANCE
  decoded and handed to the controller's scan handler (``protocol.on_scan``: tracker step), as
  the link's pump does;
* the peers' reports for ``k`` enter the peer table ``--report-delay-ms`` after ``t_k``, the
  way the swarm link's receive path puts them in (``PeerTable.add_report`` / ``mark``; their
  decoding is not timed);
* the controller decides as soon as its inputs are in, or when its waits run out
  (``scan_wait_s``, ``report_wait_s`` of :class:`~mav_sat.onboard.controller.config.ControllerConfig`).

Figures (milliseconds):

    wait         autopilot time from t_k to the decision: the designed wait for the scan and
                 the reports the decision is taken on (bounded by scan_wait_s / report_wait_s)
    scan         decode + the controller's scan handler, on the scan's arrival (wall clock)
    step         the controller's episode step that decided: peers' reports -> known targets
                 -> features -> policy -> lattice -> geofence -> setpoint sent by pymavlink,
                 then (after the setpoint) the peers' points fused into the own tracks
    compute      scan + every episode step of the decision from t_k on (the waiting ones
                 too: one of them sends the own reports to the swarm once the scan is in),
                 wall clock; compute_cpu: the same in thread CPU time (insensitive to other
                 processes preempting this one)
    controller   the controller's own measurement of its decision (``latencies_s``): from
                 the peers' reports to the setpoint sent, the critical path inside the step

Scene: the shipped N=4 D policy as agent 0, the paper's two targets hovering at their POIs,
10 % dropouts, three peers reporting both targets. Wall clock ``perf_counter_ns``, GC on.

    python tools/bench_latency.py [--decisions 3000] [--policy policies/n4_d.npz]

Target: p99 of the compute <= 1 ms. Writes results/bench_latency.json and .md.
"""

from __future__ import annotations

import argparse
import socket
import time
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from mav_sat._util.cli_options import HelpFormatter
from mav_sat.experiments.harness import provenance
from mav_sat.experiments.studies.tracker_eval import PAPER_POIS
from mav_sat.onboard.controller import ControllerConfig, protocol
from mav_sat.onboard.controller.loop import FlightController, placement_for_home
from mav_sat.onboard.controller.phase import Phase
from mav_sat.onboard.link.base import Scan
from mav_sat.onboard.link.pymavlink_link import PymavlinkLink
from mav_sat.onboard.ranging import RANGING_COMPONENT_ID, decode_obstacle_distance
from mav_sat.onboard.swarm import SwarmLink, icao_address, report_key
from mav_sat.policy import load_policy
from mav_sat.sitl.sensor_model import RangingSensorModel

ROOT = Path(__file__).resolve().parents[2]

PIECES = ("wait", "scan", "step", "compute", "compute_cpu", "controller")
HOME = (47.397742, 8.545594, 488.0)


def _sink() -> tuple[socket.socket, int]:
    """A loopback UDP socket that receives what a link sends (so nothing is sent into the void)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.setblocking(False)
    return s, s.getsockname()[1]


def _drain(s: socket.socket, parser: Any, counts: dict[str, int]) -> None:
    while True:
        try:
            data = s.recv(65536)
        except BlockingIOError:
            return
        for m in parser.parse_buffer(data) or []:
            counts[m.get_type()] = counts.get(m.get_type(), 0) + 1


class _Scene:
    """The controller under test and the world around it (targets, peers, scans)."""

    def __init__(self, policy_path: str, seed: int) -> None:
        self.policy = load_policy(policy_path)
        self.sc = self.policy.scenario
        # a team needs its area's corner; the placement below is what the benchmark flies
        self.cfg = ControllerConfig(policy=policy_path, agent=0, ranging="", swarm="",
                                    area_origin=",".join(map(str, HOME)))
        self.ap_sink, ap_port = _sink()
        self.swarm_sink, swarm_port = _sink()
        self.link = PymavlinkLink(f"udpout:127.0.0.1:{ap_port}", sysid=1, flavour="px4")
        self.link.open()
        self.ctl = FlightController(self.cfg, self.policy, self.link)
        self.ctl.use_ranging = True  # the scans come through this benchmark, not a link
        self.placement = placement_for_home(*HOME, tuple(self.sc.agent_start_m))
        self.ctl.placement = self.placement
        self.ctl.swarm = SwarmLink(f"udpout:127.0.0.1:{swarm_port}", 1, self.ctl.peers, self.placement)
        self.rng = np.random.default_rng(seed)
        self.sensor = RangingSensorModel(max_range_m=self.sc.detection_radius_m, sigma_range_m=0.1,
                                         dropout_prob=0.1)
        self.mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=RANGING_COMPONENT_ID)
        self.parser = mavlink2.MAVLink(None)
        self.peer_xy = {2: (24.0, 28.0), 3: (30.0, 22.0), 4: (20.0, 20.0)}
        self.received: dict[str, int] = {}

    def set_clock(self, now_s: float, xy: tuple[float, float]) -> None:
        st = self.link.state
        n, e, d = self.placement.area_to_ned(xy[0], xy[1], self.cfg.altitude_m)
        st.ned, st.ned_time_s, st.time_s = (float(n), float(e), float(d)), now_s, now_s
        st.heartbeat_time_s, st.heartbeat_wall_s = now_s, time.monotonic()
        for s, p in self.peer_xy.items():
            self.ctl.peers.update_position(s, (p[0], p[1], self.cfg.altitude_m), now_s)

    def scan_message(self, xy: tuple[float, float], t_s: float) -> Any:
        f = self.sensor.obstacle_distance_fields(np.asarray(xy), PAPER_POIS, self.rng)
        f["time_usec"] = int(t_s * 1e6)
        m = self.mav.obstacle_distance_encode(**f)
        return self.parser.decode(bytearray(m.pack(self.mav)))  # what the link hands over

    def peer_reports(self, key: int, now_s: float) -> None:
        for s in self.peer_xy:
            for j, (x, y) in enumerate(PAPER_POIS + self.rng.normal(0.0, 0.2, PAPER_POIS.shape)):
                self.ctl.peers.add_report(s, icao_address(s, j + 1), float(x), float(y), now_s)
            self.ctl.peers.mark(s, key, now_s)

    def drain(self) -> None:
        _drain(self.ap_sink, self.parser, self.received)
        _drain(self.swarm_sink, self.parser, self.received)

    def close(self) -> None:
        self.ctl.close()
        self.ap_sink.close()
        self.swarm_sink.close()


def run(decisions: int, policy_path: str, scan_delay_ms: float = 5.0, report_delay_ms: float = 20.0,
        tick_ms: float = 10.0, seed: int = 0, warmup: int = 30) -> dict[str, Any]:
    """Fly ``warmup + decisions`` decisions of the scene; per-decision figures in ms."""
    sc_ = _Scene(policy_path, seed)
    ctl, sc = sc_.ctl, sc_.sc
    dt_s, tick_s = sc.dt_s, tick_ms / 1000.0
    out: dict[str, list[float]] = {p: [] for p in PIECES}
    t0_s, episode, k = 100.0, 0, sc.horizon_steps + 1
    xy = (float(sc.agent_start_m[0]), float(sc.agent_start_m[1]))
    try:
        while len(out["wait"]) < decisions + warmup:
            if k > sc.horizon_steps:  # a new episode, from the start cell, announced before its start
                episode += 1
                t0_s += (sc.horizon_steps + 2) * dt_s
                xy = (float(sc.agent_start_m[0]), float(sc.agent_start_m[1]))
                sc_.set_clock(t0_s - 1.0, xy)
                ctl.phase = Phase.READY
                protocol.on_announcement(ctl, "EP_START", episode, t0_s)
                k = 1
            t_k = t0_s + (k - 1) * dt_s
            msg = sc_.scan_message(xy, t_k)
            scan_at, report_at = t_k + scan_delay_ms / 1000.0, t_k + report_delay_ms / 1000.0
            scan_ns = cpu_ns = all_ns = all_cpu = 0
            scanned = reported = False
            steps = ctl.stats["steps_flown"]
            lat_before = len(ctl.latencies_s)
            now = t_k
            decided_at = None
            while decided_at is None or not (scanned and reported):
                if now > t_k + 1.0:
                    raise RuntimeError(f"no decision within 1 s of t_k={t_k:.2f} s: the scene is broken")
                sc_.set_clock(now, xy)
                if not scanned and now >= scan_at - 1e-9:
                    c0, w0 = time.thread_time_ns(), time.perf_counter_ns()
                    protocol.on_scan(ctl, Scan(t_k, decode_obstacle_distance(msg).returns))
                    scan_ns, cpu_ns = time.perf_counter_ns() - w0, time.thread_time_ns() - c0
                    scanned = True
                if not reported and now >= report_at - 1e-9:
                    sc_.peer_reports(report_key(episode, k), now)
                    reported = True
                if decided_at is None:
                    c0, w0 = time.thread_time_ns(), time.perf_counter_ns()
                    protocol.episode_step(ctl)
                    decide_ns, decide_cpu = time.perf_counter_ns() - w0, time.thread_time_ns() - c0
                    all_ns, all_cpu = all_ns + decide_ns, all_cpu + decide_cpu
                    if ctl.stats["steps_flown"] != steps:
                        decided_at = now
                now += tick_s
            now = decided_at
            out["wait"].append((now - t_k) * 1000.0)
            out["scan"].append(scan_ns / 1e6)
            out["step"].append(decide_ns / 1e6)
            out["compute"].append((scan_ns + all_ns) / 1e6)
            out["compute_cpu"].append((cpu_ns + all_cpu) / 1e6)
            out["controller"].append(ctl.latencies_s[lat_before] * 1000.0 if len(ctl.latencies_s) > lat_before
                                     else float("nan"))
            sp = ctl.setpoint
            if sp is not None:
                xy = (sp[0], sp[1])  # the vehicle is at its new cell by the next decision
            k += 1
            sc_.drain()
        sc_.drain()
        received = dict(sc_.received)
        tracks = ctl.tracker.n_births
    finally:
        sc_.close()
    arrays = {p: np.asarray(v[warmup:]) for p, v in out.items()}
    return {"pieces": arrays, "received": received, "tracker_births": tracks,
            "scan_wait_s": sc_.cfg.scan_wait_s, "report_wait_s": sc_.cfg.report_wait_s,
            "episodes": episode, "stats": dict(ctl.stats)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0], formatter_class=HelpFormatter)
    ap.add_argument("--decisions", type=int, default=3000, help="decisions timed")
    ap.add_argument("--policy", default=None,
                    help="the policy that decides (default: policies/n4_d.npz of this repository)")
    ap.add_argument("--scan-delay-ms", type=float, default=5.0, help="scan arrival after its decision time")
    ap.add_argument("--report-delay-ms", type=float, default=20.0, help="peers' reports' arrival after it")
    ap.add_argument("--tick-ms", type=float, default=10.0, help="the loop's period (autopilot time)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the targets' paths and the sensor noise")
    provenance.add_result_options(ap)
    a = ap.parse_args(argv)
    a.policy = a.policy or str(ROOT / "policies" / "n4_d.npz")
    if a.decisions < 1:
        ap.error(f"--decisions must be >= 1, got {a.decisions}")
    run_ = provenance.start_cli("bench_latency", a, argv)
    res = run(a.decisions, a.policy, a.scan_delay_ms, a.report_delay_ms, a.tick_ms, a.seed)
    figures: dict[str, Any] = {}
    lines = [f"{a.decisions} decisions of the controller (agent 0, {Path(a.policy).name}, 3 peers, 2 hovering "
             f"targets), scan {a.scan_delay_ms:g} ms and reports {a.report_delay_ms:g} ms after each decision "
             f"time, loop tick {a.tick_ms:g} ms"]
    for p, v in res["pieces"].items():
        figures[p] = {"p50_ms": float(np.percentile(v, 50)), "p99_ms": float(np.percentile(v, 99)),
                      "max_ms": float(v.max()), "mean_ms": float(v.mean())}
        lines.append(f"{p:11s} p50 {figures[p]['p50_ms']:.3f} ms, p99 {figures[p]['p99_ms']:.3f} ms, "
                     f"max {figures[p]['max_ms']:.3f} ms")
    figures["designed_wait_ms"] = {"scan": res["scan_wait_s"] * 1000.0, "reports": res["report_wait_s"] * 1000.0}
    figures["setpoints_received"] = res["received"].get("SET_POSITION_TARGET_LOCAL_NED", 0)
    figures["tracker_births"] = res["tracker_births"]
    figures["target_p99_ms"], figures["target_met"] = 1.0, figures["compute"]["p99_ms"] <= 1.0
    lines.append(f"designed wait bounds: scan {figures['designed_wait_ms']['scan']:.0f} ms, reports "
                 f"{figures['designed_wait_ms']['reports']:.0f} ms after the decision time; "
                 f"{figures['setpoints_received']} setpoints received over loopback")
    lines.append(f"target compute p99 <= 1 ms: {'met' if figures['target_met'] else 'NOT met'}")
    print("\n  ".join(lines))
    config = {"decisions": a.decisions, "policy": a.policy, "scan_delay_ms": a.scan_delay_ms,
              "report_delay_ms": a.report_delay_ms, "tick_ms": a.tick_ms, "seed": a.seed, "warmup": 30}
    print(f"-> {provenance.write_result(run_, figures, lines, a.results, config)}")
    return 0

