"""``mav-sat signing-setup``: put a MAVLink 2 signing key on an autopilot, as the key file's exact bytes.

Both PX4 (from v1.18) and ArduPilot take their key from one SETUP_SIGNING message (32 key bytes
and an initial timestamp). MAVProxy's ``signing setup WORD`` sends SHA-256 of the word it is
given, not the bytes of a key file, so an autopilot keyed that way and a companion reading
``signing_key = FILE`` disagree. This command sends the bytes that
:func:`mav_sat._util.signing.load_signing_key` reads (32 raw bytes or 64 hex digits), over
pymavlink, then checks the result: a *signed* request must be acknowledged, and it reports
whether the autopilot's own frames now carry a valid signature. Exit 0 when the signed request
was acknowledged; 4 (no vehicle) when no autopilot's HEARTBEAT came, or the signed request was
never acknowledged; 2 for bad input (the key file, a connection string, an armed vehicle).

Rules of the firmware (from their sources, seen on PX4 SIH and ArduCopter SITL):

* both ignore SETUP_SIGNING while armed: this command refuses to send it to an armed vehicle;
* the initial timestamp is "now" in signing time (10 us units since 2015-01-01 UTC); a receiver
  refuses a stream whose timestamp is more than a minute behind its own;
* ArduPilot always accepts unsigned frames on SERIAL0 (its USB port; TCP 5760 in SITL) and
  RADIO_STATUS; every other port refuses them once a key is set. PX4 refuses unsigned frames on
  every link once keyed; its blank key (``--disable``) must itself arrive signed with the old key.

Imports: pymavlink (inside the functions), ``mav_sat._util.signing``.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import dataclass
from typing import Any

from mav_sat.errors import NoVehicle, UsageError

HELP = "put a MAVLink 2 signing key on an autopilot (SETUP_SIGNING with the key file's exact bytes)"

#: MAVLink signing epoch: 2015-01-01T00:00:00Z as UNIX time (s).
SIGNING_EPOCH_UNIX_S = 1420070400
MSG_ID_AUTOPILOT_VERSION = 148
MAV_CMD_REQUEST_MESSAGE = 512
MAV_MODE_FLAG_SAFETY_ARMED = 128


def signing_timestamp(unix_s: float) -> int:
    """MAVLink 2 signing timestamp of UNIX time ``unix_s``: 10 us units since 2015-01-01 UTC."""
    return int((unix_s - SIGNING_EPOCH_UNIX_S) * 1e5)


@dataclass(frozen=True)
class SigningResult:
    """What :func:`setup_signing` saw.

    Attributes:
        sysid: the autopilot's system id.
        acknowledged: a signed REQUEST_MESSAGE was acknowledged (MAV_RESULT_ACCEPTED) afterwards.
        autopilot_signs: HEARTBEATs after the setup carried a valid signature with this key.
        statustext: what the autopilot said meanwhile (STATUSTEXT lines).
    """

    sysid: int
    acknowledged: bool
    autopilot_signs: bool
    statustext: tuple[str, ...]


def add_arguments(p: argparse.ArgumentParser) -> None:
    from mav_sat.onboard.link.validate import CONNECTION_FORMS
    from mav_sat.onboard.start import GROUND_STATION_SYSID, SOURCE_SYSTEM_HELP

    p.add_argument("--key", required=True, metavar="FILE",
                   help="signing key file (32 raw bytes or 64 hex digits), the one the companions use")
    p.add_argument("--autopilot", required=True, metavar="URL",
                   help=f"connection string of a link to the autopilot: {CONNECTION_FORMS}; use a secure one "
                        "(USB, a cable)")
    p.add_argument("--autopilot-sysid", type=int, default=-1,
                   help="the autopilot's MAVLink system id: -1 for the first autopilot heard on the link, or "
                        "the id itself (1..255)")
    p.add_argument("--source-system", type=int, default=GROUND_STATION_SYSID, help=SOURCE_SYSTEM_HELP)
    p.add_argument("--disable", action="store_true",
                   help="switch signing off instead (an all-zero key, sent signed with --key)")
    p.add_argument("--timeout-s", type=float, default=15.0, metavar="S",
                   help="wait at most this long (s) for the autopilot's HEARTBEAT, and as long for the check")
    p.add_argument("--json", action="store_true", help="print one JSON object")


def _first_heartbeat(conn: Any, sysid: int, timeout_s: float) -> Any:
    deadline_wall_s = time.monotonic() + timeout_s
    while (left_wall_s := deadline_wall_s - time.monotonic()) > 0:
        hb = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=min(left_wall_s, 0.5))
        if hb is None or hb.get_srcComponent() != 1 or hb.type == 6:  # 6: MAV_TYPE_GCS
            continue
        if sysid in (0, hb.get_srcSystem()):
            return hb
    who = f"system {sysid}" if sysid else "any autopilot"
    raise TimeoutError(f"no HEARTBEAT from {who} (component 1) within {timeout_s} s; is the autopilot "
                       "connected and the URL right?")


def setup_signing(conn: Any, key: bytes, sysid: int = 0, disable: bool = False, timeout_s: float = 15.0,
                  now_unix_s: float | None = None) -> SigningResult:
    """Send SETUP_SIGNING carrying ``key`` (or, with ``disable``, zeros) to the autopilot on ``conn``.

    ``conn`` is a pymavlink MAVLink 2 connection, not yet signing. Raises ``ValueError`` for a
    wrong key or an armed vehicle, ``TimeoutError`` when no autopilot answers.
    """
    if len(key) != 32:
        raise ValueError(f"a MAVLink 2 signing key has 32 bytes, got {len(key)}")
    hb = _first_heartbeat(conn, sysid, timeout_s)
    sysid = hb.get_srcSystem()
    if hb.base_mode & MAV_MODE_FLAG_SAFETY_ARMED:
        raise UsageError(f"system {sysid} is armed: autopilots ignore SETUP_SIGNING while armed; disarm first")
    now_unix_s = time.time() if now_unix_s is None else now_unix_s
    accept_all: Any = lambda _mav, _msg_id: True  # noqa: E731 - count signed and unsigned alike
    if disable:  # PX4 takes a blank key only when it comes signed with the key it has
        conn.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=accept_all)
        conn.mav.setup_signing_send(sysid, 1, [0] * 32, 0)
        conn.mav.signing.secret_key = None  # what follows goes unsigned, as the autopilot now expects
        conn.mav.signing.sign_outgoing = False
    else:
        conn.mav.setup_signing_send(sysid, 1, list(key), signing_timestamp(now_unix_s))
        conn.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=accept_all,
                           initial_timestamp=signing_timestamp(now_unix_s))
    conn.target_system, conn.target_component = sysid, 1
    texts: list[str] = []
    heartbeats: list[bool] = []
    acked = False
    deadline_wall_s = time.monotonic() + timeout_s
    next_send_wall_s = 0.0
    settle_until_wall_s = time.monotonic() + 0.5  # a HEARTBEAT already under way may still be unsigned
    while time.monotonic() < deadline_wall_s and not (acked and len(heartbeats) >= 2):
        if not acked and time.monotonic() >= next_send_wall_s:
            conn.mav.command_long_send(sysid, 1, MAV_CMD_REQUEST_MESSAGE, 0, MSG_ID_AUTOPILOT_VERSION,
                                       0, 0, 0, 0, 0, 0)
            next_send_wall_s = time.monotonic() + 1.0
        msg = conn.recv_match(blocking=True, timeout=0.2)
        if msg is None or msg.get_srcSystem() != sysid:
            continue
        t = msg.get_type()
        if t == "STATUSTEXT":
            texts.append(str(msg.text))
        elif t == "HEARTBEAT" and msg.get_srcComponent() == 1 and time.monotonic() >= settle_until_wall_s:
            heartbeats.append(bool(msg.get_signed()))
        elif t == "COMMAND_ACK" and msg.command == MAV_CMD_REQUEST_MESSAGE:
            acked = msg.result == 0
    return SigningResult(sysid, acked, bool(heartbeats) and all(heartbeats), tuple(texts))


def run(args: argparse.Namespace) -> int:
    from mav_sat._util.signing import load_signing_key
    from mav_sat.onboard.link.pymavlink_link import mavlink2_connection
    from mav_sat.onboard.link.validate import connection_for

    url = connection_for("pymavlink", args.autopilot)  # a malformed string: one line, exit 2
    key = load_signing_key(args.key)
    if not 1 <= args.source_system <= 255:
        raise UsageError(f"--source-system must be in 1..255, got {args.source_system}")
    if not (args.autopilot_sysid == -1 or 1 <= args.autopilot_sysid <= 255):
        raise UsageError(f"--autopilot-sysid must be -1 (the first autopilot heard) or in 1..255, "
                         f"got {args.autopilot_sysid}")
    if not args.timeout_s > 0:
        raise UsageError(f"--timeout-s must be > 0 s, got {args.timeout_s}")
    try:
        conn = mavlink2_connection(url, args.source_system, 190, None, autoreconnect=False)
    except Exception as exc:  # noqa: BLE001 - pymavlink raises many kinds for a bad URL / busy port
        raise UsageError(f"cannot open {args.autopilot!r}: {exc}") from exc
    try:
        res = setup_signing(conn, key, max(args.autopilot_sysid, 0), args.disable, args.timeout_s)
    except TimeoutError as exc:
        raise NoVehicle(str(exc)) from None
    finally:
        conn.close()
    ok = res.acknowledged
    out = {"sysid": res.sysid, "signing": "disabled" if args.disable else "enabled", "key_file": args.key,
           "signed_request_acknowledged": res.acknowledged, "autopilot_signs": res.autopilot_signs,
           "statustext": list(res.statustext), "ok": ok}
    if args.json:
        print(json.dumps(out))
    else:
        what = "signing disabled on" if args.disable else f"key {args.key} set on"
        print(f"mav-sat signing-setup: {what} system {res.sysid}; a signed request was "
              f"{'acknowledged' if res.acknowledged else 'NOT acknowledged'}; the autopilot "
              f"{'signs' if res.autopilot_signs else 'does not sign'} its frames on this link")
    if not ok:
        raise NoVehicle(f"system {res.sysid} never acknowledged the signed request within {args.timeout_s} s: "
                        "its key is not the key file's (or the link lost the reply)")
    return 0
