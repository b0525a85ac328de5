"""The sitl's own honesty counters, in process, stepped tick by tick (no wall-clock pacing):

* ``outside_area_samples``: physics ticks a vehicle's TRUE position was outside the area (not
  what a controller says it refused);
* ``handler_exceptions``: exceptions raised while handling one incoming message, which must
  neither stop the simulation nor drop the messages that came with it.

Messages travel as real MAVLink bytes (pymavlink) over loopback UDP into the sitl's sockets
and through its dispatch (``Sitl.poll``).
"""

from __future__ import annotations

import json
import select
import socket
from collections.abc import Iterator

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from mav_sat.learning.episodes import sample_episodes
from mav_sat.learning.scenario import Scenario
from mav_sat.sitl.config import SitlConfig
from mav_sat.sitl.sim import Sitl
from mav_sat.sitl.testing import port_block

GUIDED, CMD_DO_SET_MODE, CMD_ARM, CMD_TAKEOFF = 4, 176, 400, 22
MASK_POS = 0x0DF8  # position only, yaw ignored
FRAME_LOCAL_NED = 1


class _Client:
    """A ground station's encoder and a UDP socket aimed at one sitl link."""

    def __init__(self, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.addr = ("127.0.0.1", port)
        self.datagram = bytearray()
        self.mav = mavlink2.MAVLink(self, 245, 190)

    def write(self, buf: bytes) -> None:
        self.datagram += buf

    def send(self) -> None:
        """Send everything encoded since the last send as ONE datagram."""
        self.sock.sendto(bytes(self.datagram), self.addr)
        self.datagram.clear()

    def close(self) -> None:
        self.sock.close()


def _deliver(sim: Sitl, link, client: _Client, n_messages: int, timeout_s: float = 10.0) -> None:
    """Send the client's pending datagram and poll the link until it has taken n_messages more."""
    want = link.counts["rx_messages"] + n_messages
    client.send()
    for _ in range(int(timeout_s / 0.05)):  # bounded: a lost loopback datagram fails, never hangs
        if link.counts["rx_messages"] >= want:
            return
        ready, _, _ = select.select([link.sock], [], [], 0.05)
        if ready:
            sim.poll(link)
    raise TimeoutError(f"the sitl took {link.counts['rx_messages']} of {want} messages within {timeout_s} s")


def _steps(sim: Sitl, seconds: float) -> None:
    for _ in range(sim.clock.ticks_for(seconds)):
        sim.step()


@pytest.fixture
def sitl() -> Iterator[Sitl]:
    ports = port_block(first=41000)
    cfg = SitlConfig(vehicles=2, persona="ardupilot", speedup=0.0, episodes=1, start_when_ready=False,
                     autostart_delay_s=1000.0, offboard_port_base=ports.offboard_base,
                     autopilot_port_base=ports.autopilot_base, gcs_port=ports.gcs,
                     gcs_local_port=ports.gcs_local, swarm_hub_port=ports.swarm_hub,
                     swarm_port_base=ports.swarm_base)
    sc = Scenario(n_agents=2)
    sim = Sitl(cfg, sc, sample_episodes(sc, 1, 0))
    yield sim
    sim.close()


def _take_off(sim: Sitl, client: _Client, target: int) -> None:
    link = sim.offboard[target - 1]
    client.mav.command_long_send(target, 1, CMD_DO_SET_MODE, 0, 1, GUIDED, 0, 0, 0, 0, 0)
    client.mav.command_long_send(target, 1, CMD_ARM, 0, 1, 0, 0, 0, 0, 0, 0)
    client.mav.command_long_send(target, 1, CMD_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 10)
    _deliver(sim, link, client, 3)
    _steps(sim, 8.0)
    v = sim.aps[target - 1].v
    assert v.armed and v.alt == pytest.approx(10.0, abs=0.1), (v.armed, v.alt)


def test_a_vehicle_pushed_outside_the_area_is_counted_by_its_true_position(sitl, tmp_path):
    c0, c1 = _Client(sitl.cfg.autopilot_port_base), _Client(sitl.cfg.autopilot_port_base + 1)
    try:
        _take_off(sitl, c0, 1)
        _take_off(sitl, c1, 2)
        assert sitl.world.outside_area_samples == [0, 0]  # takeoff at home (25, 25): inside
        # vehicle 0: 30 m west of home (x = -5 m, 5 m outside); vehicle 1: 20 m west (x = 5 m, inside).
        # LOCAL_NED is relative to the EKF origin, which the fake puts off home as real firmware does
        east0, north0 = sitl.cfg.ekf_origin_east_m, sitl.cfg.ekf_origin_north_m
        c0.mav.set_position_target_local_ned_send(0, 1, 1, FRAME_LOCAL_NED, MASK_POS, -north0, -30 - east0, -10,
                                                  0, 0, 0, 0, 0, 0, 0, 0)
        c1.mav.set_position_target_local_ned_send(0, 2, 1, FRAME_LOCAL_NED, MASK_POS, -north0, -20 - east0, -10,
                                                  0, 0, 0, 0, 0, 0, 0, 0)
        _deliver(sitl, sitl.offboard[0], c0, 1)
        _deliver(sitl, sitl.offboard[1], c1, 1)
        _steps(sitl, 10.0)
        assert sitl.aps[0].v.x == pytest.approx(-5.0, abs=0.05) and sitl.aps[1].v.x == pytest.approx(5.0, abs=0.05)
        outside = list(sitl.world.outside_area_samples)
        # from rest at no more than a_max 3 m/s^2 the 25 m to x = 0 take at least 4.08 s (out <= 5.92 s
        # of the 10 s); PX4-like lag and braking bring it there by 6 s (out >= 4 s)
        assert outside[1] == 0 and sitl.clock.ticks_for(4.0) <= outside[0] <= sitl.clock.ticks_for(5.92), outside
        _steps(sitl, 1.0)  # every tick outside counts
        assert sitl.world.outside_area_samples[0] == outside[0] + sitl.clock.ticks_for(1.0)
        s = sitl.summary()
        assert s["outside_area_samples"] == sitl.world.outside_area_samples
        assert s["outside_area_max_m"][0] == pytest.approx(5.0, abs=0.05) and s["outside_area_max_m"][1] == 0.0
        assert s["handler_exceptions"] == 0
    finally:
        c0.close()
        c1.close()


def test_a_handler_exception_is_counted_and_the_rest_of_the_datagram_is_still_handled(sitl, monkeypatch):
    ap = sitl.aps[0]

    def broken_param_read(*_args, **_kw):
        raise ZeroDivisionError("a bug in the PARAM_REQUEST_READ handler")

    monkeypatch.setattr(ap, "_param_read", broken_param_read)
    c = _Client(sitl.cfg.autopilot_port_base)
    try:
        c.mav.param_request_read_send(1, 1, b"RTL_ALT", -1)  # raises inside the handler
        c.mav.command_long_send(1, 1, CMD_DO_SET_MODE, 0, 1, GUIDED, 0, 0, 0, 0, 0)  # same datagram
        _deliver(sitl, sitl.offboard[0], c, 2)
        assert sitl.handler_exceptions == 1
        assert ap.persona.mode_name() == "GUIDED"  # the message after the failing one was handled
        c.mav.param_request_read_send(1, 1, b"RTL_ALT", -1)
        _deliver(sitl, sitl.offboard[0], c, 1)
        assert sitl.summary()["handler_exceptions"] == 2
    finally:
        c.close()


def test_the_truth_file_ends_with_both_counts(tmp_path, capsys):
    from mav_sat.sitl.__main__ import main

    ports = port_block(first=41000)
    truth = tmp_path / "t.jsonl"
    assert main([*ports.args(), "--vehicles", "2", "--speedup", "max", "--duration-s", "40", "--json",
                 "--no-start-when-ready", "--autostart-delay-s", "1", "--episodes", "1", "--truth", str(truth)]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    lines = [json.loads(x) for x in truth.read_text().splitlines()]
    episode = [x for x in lines if x["type"] == "episode"]
    assert len(episode) == 1 and episode[0]["outside_area_samples"] == [0, 0]  # on the ground at home
    end = lines[-1]
    assert end["type"] == "end" and end["outside_area_samples"] == summary["outside_area_samples"] == [0, 0]
    assert end["handler_exceptions"] == summary["handler_exceptions"] == 0
