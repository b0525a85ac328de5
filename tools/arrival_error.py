"""Arrival error of the policy's lattice moves on real PX4 SIH, real ArduCopter and the fake.

For each autopilot: start it (real firmware in a network namespace of its own, the fake as
``python -m sitl`` on free loopback ports), take off to 10 m, fly agent 0's first ``--steps``
moves of ``policies/n4_d.npz`` (greedy, seeded episodes) one per second of autopilot time with
position-only setpoints, and measure at each next decision the distance between the commanded
cell and the position the autopilot reports (mav_sat.experiments.arrival). Writes one JSON file.

    nice -n 19 python tools/arrival_error.py --out results/arrival_error.json
    python tools/arrival_error.py --only arducopter --param WPNAV_JERK=5 --out results/arrival_ac_jerk5.json
"""

from __future__ import annotations

import argparse
import json
import logging
import platform
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from mav_sat._util.fileio import atomic_write_text
from mav_sat.experiments.arrival import fly_moves, policy_moves
from mav_sat.experiments.firmware import FirmwareInstance, find_firmware
from mav_sat.experiments.netns import NetNamespace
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
            raise SystemExit(f"--param must be NAME=VALUE, got {p!r}") from None
    return out


def measure(kind: str, moves: list[tuple[float, float]], params: dict[str, float]) -> dict[str, Any]:
    if kind.startswith("fake-"):
        from sitl.testing import SitlProcess

        persona = kind.split("-", 1)[1]
        with SitlProcess(["--vehicles", "1", "--autopilot", persona, "--speedup", "1", "--no-start-when-ready",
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


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--policy", default="policies/n4_d.npz")
    p.add_argument("--agent", type=int, default=0)
    p.add_argument("--steps", type=int, default=30)
    p.add_argument("--seed", type=int, default=12345)
    p.add_argument("--only", action="append", choices=KINDS, help="measure only these (repeat)")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="autopilot parameter at start (real firmware only; repeat)")
    p.add_argument("--out", default="results/arrival_error.json")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    moves = policy_moves(args.policy, args.agent, args.steps, args.seed)
    params = _params(args.param)
    results = []
    for kind in args.only or KINDS:
        logging.info("measuring %s", kind)
        res = measure(kind, moves, params if not kind.startswith("fake-") else {})
        logging.info("%s: %s", kind, {k: res.get(k) for k in ("all", "after_1m", "after_3m", "settle_3s_m")})
        results.append(res)
    commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()
    doc = {"what": "arrival error: |commanded cell - reported position| at the next decision (dt 1 s)",
           "policy": args.policy, "agent": args.agent, "steps": args.steps, "seed": args.seed,
           "command": " ".join(["tools/arrival_error.py", *(argv if argv is not None else sys.argv[1:])]),
           "commit": commit, "host": platform.node(), "results": results}
    atomic_write_text(Path(args.out), json.dumps(doc, indent=1) + "\n")
    print(json.dumps([{k: r.get(k) for k in ("kind", "params", "all", "after_1m", "after_3m", "settle_3s_m",
                                              "skipped")} for r in results], indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
