"""``mav-sat signing-setup`` on real firmware: the key file's exact bytes reach the autopilot, after
which a client signed with that key is served and an unsigned (or wrongly keyed) client is refused.

One autopilot per stack, in a namespace of its own (firmware_fixtures), for the whole sequence on it:
signing set-up, the refusals, then a signed flight (``mav-sat fly --signing-key``) on the same keyed
autopilot (sysid 1, the flight's agent 0, with the parameters the pre-flight checks ask for). The
command runs in-process (``mav_sat.cli.main``) with its socket made inside that namespace.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import time

import pytest
from firmware_fixtures import _start, connect
from firmware_helpers import M, command_long, wait_for

from mav_sat.cli import main
from mav_sat.onboard.link.pymavlink_link import mavlink2_connection

pytestmark = pytest.mark.firmware

KEY = bytes(range(0x40, 0x60))  # 32 bytes; written as 64 hex digits, as a user's key file would be
OTHER_KEY = bytes(32 - i for i in range(32))


def _key_file(tmp_path):
    path = tmp_path / "signing.key"
    path.write_text(KEY.hex() + "\n")
    return path


def _client(inst, url, key=None, timeout_s=30.0):
    """A MAVLink 2 client inside ``inst``'s namespace, signing with ``key`` (and then accepting only
    frames signed with it), after a HEARTBEAT from the autopilot; None if none came."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            with inst.netns.entered():
                conn = mavlink2_connection(url, 245, 190, key, autoreconnect=False)
            break
        except OSError:  # ArduCopter's TCP server not listening yet
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)
    conn.target_system, conn.target_component = inst.sysid, 1
    return conn


def _served(conn, sysid):
    """Whether the autopilot answers a REQUEST_MESSAGE (AUTOPILOT_VERSION) from ``conn``."""
    return command_long(conn, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                        timeout_s=4.0) == M.MAV_RESULT_ACCEPTED


def _signing_setup(inst, key_file, url):
    out = io.StringIO()
    with inst.netns.entered(), contextlib.redirect_stdout(out):
        code = main(["signing-setup", "--key", str(key_file), "--autopilot", url, "--json", "--timeout-s", "20"])
    return code, json.loads(out.getvalue().strip().splitlines()[-1])


#: Speed-ups of this module's autopilots: nothing here asserts a time (every wait is a wall-time bound
#: that returns when its event comes), and both simulators are self-clocked, so a busy host slows their
#: simulated time rather than skipping it (ArduPilot's SITL sleeps only while ahead of the target rate,
#: SIM_Aircraft.cpp sync_frame_time; PX4's SIH in lockstep advances a fixed step per loop and waits for
#: the controllers, sih.cpp lockstep_loop). ArduCopter's GUIDED targets never time out; PX4's offboard
#: loss (COM_OF_LOSS_T, simulated time) comes 0.5 s of wall time after a stall at x2. Shown reliable by
#: repeated runs beside two busy processes (README "Tests"). MAV_SAT_*_SPEEDUP overrides them.
SPEEDUP = {"arducopter": 2.0, "px4-sih": 2.0}


def _speedup(kind: str) -> float:
    env = "MAV_SAT_PX4_SPEEDUP" if kind == "px4-sih" else "MAV_SAT_ARDUCOPTER_SPEEDUP"
    return float(os.environ.get(env, SPEEDUP[kind]))


@pytest.fixture
def arducopter():
    """ArduCopter for the signing sequence: sysid 1, the checked parameters (firmware_flight)."""
    from firmware_flight import checked_params

    yield from _start("arducopter", _speedup("arducopter"), sysid_override=1, params=checked_params("arducopter"))


@pytest.fixture
def px4_sih():
    """PX4 SIH for the signing sequence: sysid 1, the checked parameters (firmware_flight)."""
    from firmware_flight import checked_params

    yield from _start("px4-sih", _speedup("px4-sih"), sysid_override=1, params=checked_params("px4-sih"))


def test_arducopter_signing_setup_sends_the_key_files_bytes_refuses_unsigned_clients_and_flies_signed(
        arducopter, tmp_path):
    boot = connect(arducopter)  # SERIAL0: ArduCopter boots on once its first client is there
    gcs = _client(arducopter, arducopter.gcs_url)
    assert wait_for(gcs, "HEARTBEAT", 20) is not None
    assert _served(gcs, arducopter.sysid), "before any key, an unsigned client on SERIAL1 is served"
    gcs.close()
    boot.close()

    code, out = _signing_setup(arducopter, _key_file(tmp_path), arducopter.companion_url)
    assert code == 0 and out["ok"] and out["sysid"] == arducopter.sysid, out

    # ArduPilot keeps the key in its parameter storage: the file's 32 bytes, unchanged
    eeprom = arducopter.workdir / "eeprom.bin"
    assert KEY in eeprom.read_bytes()

    unsigned = _client(arducopter, arducopter.gcs_url)
    assert wait_for(unsigned, "HEARTBEAT", 20) is not None  # telemetry still flows ...
    assert not _served(unsigned, arducopter.sysid), "an unsigned client must be refused on SERIAL1"
    unsigned.close()

    wrong = _client(arducopter, arducopter.gcs_url, OTHER_KEY)
    assert not _served(wrong, arducopter.sysid), "a client signing with another key must be refused"
    wrong.close()

    signed = _client(arducopter, arducopter.gcs_url, KEY)
    hb = wait_for(signed, "HEARTBEAT", 20)  # only frames signed with KEY get through this client
    assert hb is not None and hb.get_signed(), "ArduCopter signs its frames with the key once keyed"
    assert _served(signed, arducopter.sysid)
    signed.close()

    _signed_flight(arducopter, "arducopter", tmp_path)


def test_px4_sih_signing_setup_stores_the_key_files_bytes_refuses_unsigned_clients_and_flies_signed(
        px4_sih, tmp_path):
    gcs = _client(px4_sih, px4_sih.gcs_url)
    assert wait_for(gcs, "HEARTBEAT", 30, lambda m: m.get_srcSystem() == px4_sih.sysid) is not None
    assert _served(gcs, px4_sih.sysid), "before any key, an unsigned client is served"
    gcs.close()

    code, out = _signing_setup(px4_sih, _key_file(tmp_path), px4_sih.companion_url)
    assert code == 0 and out["ok"] and out["autopilot_signs"] and out["sysid"] == px4_sih.sysid, out

    stored = px4_sih.workdir / "rootfs" / "mavlink" / "mavlink-signing-key.bin"
    assert stored.is_file() and KEY in stored.read_bytes()  # the file's bytes, not a hash of them

    for url in (px4_sih.companion_url, px4_sih.gcs_url):  # every link refuses unsigned commands
        unsigned = _client(px4_sih, url)
        assert wait_for(unsigned, "HEARTBEAT", 10, lambda m: m.get_srcSystem() == px4_sih.sysid) is not None
        assert not _served(unsigned, px4_sih.sysid), f"an unsigned client on {url} must be refused"
        unsigned.close()
    wrong = _client(px4_sih, px4_sih.gcs_url, OTHER_KEY)
    assert not _served(wrong, px4_sih.sysid)
    wrong.close()
    signed = _client(px4_sih, px4_sih.gcs_url, KEY)
    hb = wait_for(signed, "HEARTBEAT", 10, lambda m: m.get_srcSystem() == px4_sih.sysid)
    assert hb is not None and hb.get_signed()
    assert _served(signed, px4_sih.sysid)
    signed.close()

    _signed_flight(px4_sih, "px4-sih", tmp_path)


def test_signing_setup_refuses_a_wrong_key_file_in_one_line(tmp_path, capsys):
    bad = tmp_path / "short.key"
    bad.write_bytes(b"0123456789")
    assert main(["signing-setup", "--key", str(bad), "--autopilot", "udpin:127.0.0.1:1"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "expected 32 raw bytes or 64 hex digits" in err


def _signed_flight(inst, kind, tmp_path):
    """The controller flies with ``--signing-key`` the key that ``mav-sat signing-setup`` put on the
    autopilot (ArduCopter: on SERIAL1, where signing is enforced); sysid 1 = agent 0."""
    from firmware_flight import Fly

    key_file = _key_file(tmp_path)
    url = inst.gcs_url if kind == "arducopter" else inst.companion_url
    fly = Fly(inst, "--policy", "policies/n4_d.npz", "--agent", "0",
              "--autopilot", url, "--swarm", "none", "--ranging", "none", "--start", "now", "--steps", "3",
              "--signing-key", str(key_file), "--json", "--arm")
    try:
        code = fly.wait(240.0)
        assert code == 0, f"signed flight exited {code}:\n{fly.tail()}"
        assert json.loads(fly.stdout.strip().splitlines()[-1])["steps_flown"] == 3
    finally:
        fly.stop()
