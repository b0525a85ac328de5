"""Arrival error of the policy's lattice moves on real PX4 SIH, real ArduCopter and the fake.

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
import sys
import time
from typing import Any

from mav_sat._util.cli_options import HelpFormatter
from mav_sat.experiments.harness import provenance
from mav_sat.experiments.harness.firmware import FirmwareInstance, find_firmware
from mav_sat.experiments.harness.netns import NetNamespace
from mav_sat.experiments.studies.arrival import edge_moves, fly_moves, policy_moves
from mav_sat.onboard.link.pymavlink_link import mavlink2_connection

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


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0], formatter_class=HelpFormatter)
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


if __name__ == "__main__":
    from mav_sat.errors import run_command

    sys.exit(run_command("tools/arrival_error.py", 0, main))  # the exit codes of mav_sat.errors.ExitCode
