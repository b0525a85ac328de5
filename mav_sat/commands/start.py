"""``mav-sat start``: a ground station starts (or ends) an episode on the whole team, stamped in UNIX time.

Sends the team command of mav_sat.onboard.start (COMMAND_INT 31010: START of episode e
at a UNIX instant, or END) over the swarm link, every ``--resend-s`` seconds, until every vehicle
``1..--vehicles`` has acknowledged it, or until ``--timeout-s`` seconds after the start instant.
Without ``--vehicles`` it sends until the start instant and waits for no one. Several ``--swarm``
URLs send to several links (e.g. one per companion where there is no mesh). ``--arm`` adds the
operator's go to the START: each companion waiting on the ground (``mav-sat fly`` without
``--arm``) arms its vehicle and takes off; without it no vehicle is ever armed. Exit 0 when
everyone expected acknowledged, 4 (no vehicle) otherwise: the line says who did not; those who
did act on it.
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from typing import Any

from mav_sat.errors import NoVehicle, UsageError

HELP = "start an episode on every companion at one UNIX instant (ground station, over the swarm link)"

log = logging.getLogger("mav_sat.start")


def add_arguments(p: argparse.ArgumentParser) -> None:
    from mav_sat.onboard.link.validate import CONNECTION_FORMS
    from mav_sat.onboard.start import GROUND_STATION_SYSID, SOURCE_SYSTEM_HELP

    p.add_argument("--swarm", action="append", required=True, metavar="URL",
                   help=f"connection string of the swarm link (repeat for several): {CONNECTION_FORMS}; e.g. "
                        "udpout:127.0.0.1:14699 (the sitl's hub) or a mesh radio's serial device")
    p.add_argument("--at", default="+3", metavar="WHEN",
                   help="start instant: UNIX seconds, +S (S seconds from now) or now")
    p.add_argument("--episode", type=int, default=0, help="episode number")
    p.add_argument("--decisions", type=int, default=0, metavar="K",
                   help="decisions in the episode (0: the scenario's horizon)")
    p.add_argument("--arm", action="store_true",
                   help="the operator's go: companions waiting on the ground arm and take off (START only; an "
                        "airborne vehicle is never armed or taken by it)")
    p.add_argument("--end", action="store_true",
                   help="END the episode now instead (with --episode -1: all done, return and land)")
    p.add_argument("--vehicles", type=int, default=0, metavar="N",
                   help="wait for the acknowledgements of vehicles 1..N (0: wait for none)")
    p.add_argument("--timeout-s", type=float, default=10.0, metavar="S",
                   help="keep sending this long (s) after the start instant while acknowledgements are missing")
    p.add_argument("--resend-s", type=float, default=0.5, metavar="S", help="re-send period (s)")
    p.add_argument("--signing-key", default="", metavar="FILE",
                   help="MAVLink 2 signing key file of the swarm (32 raw bytes or 64 hex digits); empty (the "
                        "default): no signing")
    p.add_argument("--source-system", type=int, default=GROUND_STATION_SYSID, help=SOURCE_SYSTEM_HELP)
    p.add_argument("--json", action="store_true", help="print one JSON object")


class _NoWire:
    """Takes a command and sends nothing (to run the team command's checks up front)."""

    def command_int_send(self, *_args: Any) -> None:
        pass


def parse_when(text: str, now_unix_s: float) -> float:
    """``now``, ``+S`` or absolute UNIX seconds -> UNIX seconds."""
    t = text.strip().lower()
    try:
        if t == "now":
            return now_unix_s
        if t.startswith("+"):
            return now_unix_s + float(t[1:])
        return float(t)
    except ValueError:
        raise UsageError(f"--at must be UNIX seconds, +S or now, got {text!r}") from None


def send_until_acknowledged(conns: list[Any], cmd: Any, vehicles: int, deadline_unix_s: float,
                            resend_s: float) -> tuple[set[int], int]:
    """Send the team command ``cmd`` on every connection until sysids ``1..vehicles`` acknowledged
    it, or (``vehicles == 0``) until its start instant; returns (who acknowledged, how many sends)."""
    from mav_sat.onboard.start import MAV_RESULT_ACCEPTED, TEAM_COMMAND, send_team_command

    want = set(range(1, vehicles + 1))
    acked: set[int] = set()
    sends = 0
    # with no one to wait for: until the start instant, and at least a few copies
    stop_at_unix_s = deadline_unix_s if vehicles else max(cmd.start_unix_s, time.time() + 2.5 * resend_s)
    next_send_unix_s = 0.0
    while True:
        now_unix_s = time.time()
        if (vehicles and want <= acked) or now_unix_s >= stop_at_unix_s:
            break
        if now_unix_s >= next_send_unix_s:
            for c in conns:
                send_team_command(c.mav, cmd.kind, cmd.episode, cmd.start_unix_s, cmd.n_decisions, arm=cmd.arm)
            sends += 1
            next_send_unix_s = now_unix_s + resend_s
        for c in conns:
            msg = c.recv_match(type="COMMAND_ACK", blocking=True,
                               timeout=min(0.05, max(0.001, stop_at_unix_s - now_unix_s)))
            if (msg is not None and msg.command == TEAM_COMMAND and msg.result == MAV_RESULT_ACCEPTED
                    and msg.result_param2 == cmd.episode and msg.target_system == c.mav.srcSystem):
                acked.add(msg.get_srcSystem())
    return acked, sends


def run(args: argparse.Namespace) -> int:
    from mav_sat._util.signing import load_signing_key
    from mav_sat.onboard.link.pymavlink_link import mavlink2_connection
    from mav_sat.onboard.link.validate import connection_for
    from mav_sat.onboard.start import END, START, TeamCommand, send_team_command

    now_unix_s = time.time()
    when = now_unix_s if args.end else parse_when(args.at, now_unix_s)
    if args.arm and args.end:
        raise UsageError("--arm goes with a START only: END never arms a vehicle")
    start = TeamCommand(END if args.end else START, args.episode, when, args.decisions, arm=args.arm)
    try:  # the team command's own checks (episode, UNIX time), before any socket is opened
        send_team_command(_NoWire(), start.kind, start.episode, start.start_unix_s, start.n_decisions,
                          arm=start.arm)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    for name in ("timeout_s", "resend_s"):
        v = getattr(args, name)
        if not v > 0:
            raise UsageError(f"--{name.replace('_', '-')} must be > 0 s, got {v}")
    if not 0 <= args.vehicles <= 254:
        raise UsageError(f"--vehicles must be in 0..254, got {args.vehicles}")
    if not 1 <= args.source_system <= 255:
        raise UsageError(f"--source-system must be in 1..255, got {args.source_system}")
    urls = [connection_for("pymavlink", u) for u in args.swarm]  # all checked before any is opened
    key = load_signing_key(args.signing_key) if args.signing_key else None
    conns = []
    try:
        for url in urls:
            try:
                conns.append(mavlink2_connection(url, args.source_system, 190, key, autoreconnect=False))
            except Exception as exc:  # noqa: BLE001 - pymavlink raises many kinds for a bad URL / busy port
                raise UsageError(f"cannot open swarm link {url!r}: {exc}") from exc
        acked, sends = send_until_acknowledged(conns, start, args.vehicles,
                                               max(start.start_unix_s, now_unix_s) + args.timeout_s, args.resend_s)
    finally:
        for c in conns:
            c.close()
    missing = sorted(set(range(1, args.vehicles + 1)) - acked)
    out = {"command": "end" if args.end else "start", "episode": start.episode, "arm": start.arm,
           "start_unix_s": start.start_unix_s, "sends": sends, "acknowledged": sorted(acked), "missing": missing}
    if args.json:
        print(json.dumps(out))
    else:
        what = "END of" if args.end else ("START (with the arm order) of" if args.arm else "START of")
        print(f"mav-sat start: {what} episode {start.episode} at UNIX {start.start_unix_s:.3f} "
              f"({start.start_unix_s - now_unix_s:+.1f} s), sent {sends} times; acknowledged by "
              f"{sorted(acked) or 'none'}" + (f"; NOT by {missing}" if missing else ""))
    if missing:
        raise NoVehicle(f"vehicle(s) {missing} did not acknowledge the {out['command']} of episode {start.episode} "
                        f"within {args.timeout_s} s after its start instant; is each companion's swarm link up?")
    return 0
