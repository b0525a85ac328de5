"""The setpoint stream never waits for the loop: a recorder that blocks, a peer that never
reports, a decision that is slow. Counts and ordering only, never wall time: the blocking
hooks wait until the link has seen setpoints go out (with a bound that only stops a hung test).

Also the timing bookkeeping (``controller.timing``) on made-up clocks.
"""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import pytest

from mav_sat.onboard.controller import ControllerConfig
from mav_sat.onboard.controller.loop import placement_for_home
from mav_sat.onboard.controller.phase import Phase
from mav_sat.onboard.controller.timing import DecisionTimes, LoopPauses, SetpointGaps, percentile
from mav_sat.onboard.link.base import Scan
from mav_sat.policy import load_policy

ROOT = Path(__file__).resolve().parent.parent
N4 = ROOT / "policies" / "n4_d.npz"
#: Only stops a hung test (the sender never came): never reached when the code is right.
HANG_S = 60.0


@pytest.fixture(scope="module")
def policy():
    return load_policy(N4)


class _Link:
    """Enough of a VehicleLink with a ``send_lock`` (so the stream starts its sender thread):
    records which thread sent each setpoint; ``on_send`` is called after each."""

    def __init__(self):
        from mav_sat.onboard.link.base import VehicleState

        self.state = VehicleState(sysid=1)
        self.flavour = "px4"
        self.send_lock = threading.RLock()
        self.senders: list[str] = []
        self.events: list = []
        self.should_stop = lambda: False
        self.on_send = lambda: None

    def poll(self, timeout_s):
        ev, self.events = self.events, []
        return ev

    def heartbeat_age(self, wall):
        return 0.0, 0.0

    def send_position_global(self, lat, lon, rel_alt, vel_ned_m_s=None):
        with self.send_lock:
            self.senders.append(threading.current_thread().name)
        self.on_send()

    def by_sender(self) -> int:
        return sum(1 for s in self.senders if s == "setpoint-sender")

    def request_telemetry(self, *a):
        pass

    def close(self):
        pass


class _BlockingRecorder:
    """A recorder whose decision hook blocks (a full disk, a slow card) until the link has seen
    ``n`` setpoints from the sender thread after the hook was entered."""

    def __init__(self, link: _Link, n: int = 3):
        self.link, self.n = link, n
        self.release = threading.Event()
        self.at_entry: int | None = None
        self.timed_out = False
        link.on_send = self._check

    def _check(self):
        if self.at_entry is not None and self.link.by_sender() >= self.at_entry + self.n:
            self.release.set()

    def warm_up(self):
        pass

    def log_event(self, *a, **k):
        pass

    def log_decision(self, *a, **k):
        with self.link.send_lock:
            self.at_entry = self.link.by_sender()
        self.timed_out = not self.release.wait(HANG_S)

    def log_decision_timing(self, *a, **k):
        pass


def _controller(policy, link, recorder=None, **cfg_kw):
    from mav_sat.onboard.controller.loop import FlightController

    cfg = ControllerConfig(policy=str(N4), agent=0, swarm="none", start="now", setpoint_wall_period_s=0.02,
                           **cfg_kw)
    ctl = FlightController(cfg, policy, link, recorder=recorder)  # type: ignore[arg-type]
    ctl.placement = placement_for_home(47.4, 8.5, 400.0, (25.0, 25.0))
    return ctl


def _at(ctl, link, x, y, alt, t_s):
    lat, lon, _ = ctl.placement.area_to_geodetic(x, y, 0.0)
    link.state.geodetic = (float(lat), float(lon), 400.0 + alt, alt)
    link.state.geodetic_time_s = link.state.time_s = t_s


def test_setpoints_go_out_while_the_recorder_blocks_the_loop(policy):
    """The loop's thread is stuck in the recorder's decision hook; the sender thread keeps
    sending the new setpoint: the hook is released only once three setpoints came from it."""
    link = _Link()
    rec = _BlockingRecorder(link)
    ctl = _controller(policy, link, recorder=rec)
    try:
        _at(ctl, link, 25.0, 25.0, 10.0, 99.0)
        ctl.phase = Phase.READY
        ctl._on_announcement("EP_START", 0, 100.0)
        ctl.set_setpoint(25.0, 25.0)  # the stream starts (and with it the sender)
        link.state.time_s = 100.0
        link.events = [Scan(100.0, np.zeros((0, 2)))]
        ctl.step()  # decision 1: its setpoint goes out, then the recorder blocks until 3 more went
        assert ctl.stats["steps_flown"] == 1 and rec.at_entry is not None
        assert not rec.timed_out, "no setpoint went out while the recorder held the loop"
        assert link.by_sender() >= rec.at_entry + 3
        assert ctl.summary()["setpoints_by_sender"] >= 3
    finally:
        ctl.close()


def test_a_peer_that_never_reports_delays_a_decision_by_report_wait_only_and_never_the_stream(policy):
    """A peer that reported once and then never again: the decision waits ``report_wait_s`` of
    autopilot time for it (not more), and every loop iteration of the wait streams the setpoint.
    (``report_wait_wall_s`` 0: this test moves the autopilot's clock, not the wall's.)"""
    from mav_sat.onboard.swarm import report_key

    link = _Link()
    ctl = _controller(policy, link, report_wait_s=0.1, report_wait_wall_s=0.0, setpoint_period_s=0.02)
    try:
        ctl.setpoints.close()  # the loop's own sends only: counted per step below
        _at(ctl, link, 25.0, 25.0, 10.0, 99.0)
        ctl.phase = Phase.READY
        ctl._on_announcement("EP_START", 0, 100.0)
        ctl.set_setpoint(25.0, 25.0)

        class _Swarm:  # a swarm link that carries nothing in and drops what goes out
            conn = type("C", (), {"fd": None})()
            dropped: dict = {}

            def poll(self, now):
                return []

            def take_commands(self):
                return []

            def send_reports(self, *a, **k):
                pass

            def send_position(self, *a, **k):
                pass

            def send_setpoint(self, *a, **k):
                pass

            def close(self):
                pass

        ctl.io.swarm = _Swarm()  # type: ignore[assignment]
        ctl.io.fds = lambda: []  # type: ignore[method-assign]
        # peer 2 is a reporting peer (it sent a marker lately) that never reports for decision 1
        p = ctl.peers.peers[2]
        p.report_time_s, p.report_key = 99.05, report_key(0, 0)  # on time last decision: not a slow peer
        steps = 0
        t = 100.0
        link.events = [Scan(100.0, np.zeros((0, 2)))]
        while ctl.stats["steps_flown"] == 0 and steps < 50:
            link.state.time_s = t
            before = len(link.senders)
            ctl.step()
            assert len(link.senders) > before, f"iteration {steps} (t={t:.3f}) sent no setpoint"
            steps += 1
            t += 0.025  # one setpoint period (0.02 s) and a bit: every iteration is due one
        assert ctl.stats["steps_flown"] == 1 and ctl.stats["report_waits_timed_out"] == 1
        row = ctl.clock.times.rows[0]
        assert 0.1 - 1e-6 <= row["peer_wait_s"] <= 0.125 + 1e-6  # the bound, to the loop's step
        assert row["start_late_s"] == 0.0 and row["scan_wait_s"] == 0.0
    finally:
        ctl.close()


def test_clearing_enabled_stops_the_sender_at_once(policy):
    """Once the controller stops commanding (a landing, a pilot's mode), the sender thread sends
    nothing more: the lock orders it after the flag."""
    link = _Link()
    ctl = _controller(policy, link)
    try:
        got = threading.Event()
        link.on_send = lambda: got.set() if link.by_sender() >= 2 else None
        ctl.set_setpoint(25.0, 25.0)
        assert got.wait(HANG_S)
        ctl.setpoints.enabled = False
        n = len(link.senders)
        ctl.setpoints.close()  # joins the thread: whatever it was doing is done
        assert len(link.senders) == n
    finally:
        ctl.close()


# -- the bookkeeping, on made-up clocks -------------------------------------------------------
def test_decision_times_split_lateness_into_start_scan_and_peers():
    d = DecisionTimes()
    d.looked(1, 100.0, 100.05)  # the loop came round 50 ms after t_k
    d.looked(1, 100.0, 100.07)  # again: the first look counts
    d.scan_done(1, 100.08)
    d.scan_done(1, 100.09)
    row = d.decided(1, 100.0, 100.2, 0.0015)
    assert (row["start_late_s"], row["scan_wait_s"], row["peer_wait_s"], row["late_s"]) == (0.05, 0.03, 0.12, 0.2)
    assert row["compute_ms"] == 1.5
    row2 = d.decided(2, 101.0, 101.0, 0.001)  # decided at once (no look recorded before)
    assert row2["late_s"] == 0.0 and row2["peer_wait_s"] == 0.0
    s = d.summary()
    assert s["late_s"]["n"] == 2 and s["late_s"]["max"] == 0.2 and len(s["rows"]) == 2


def test_setpoint_gaps_count_the_largest_and_restart_with_a_new_stream():
    wall = [0.0]
    sched = [(0.0, 0.0)]
    g = SetpointGaps(clock=lambda: wall[0], sched=lambda: sched[0])
    assert g.sent("a") is None
    for dt, cpu, rq in ((0.1, 0.001, 0.0), (1.2, 0.01, 1.1), (0.6, 0.0, 0.0)):
        wall[0] += dt
        sched[0] = (sched[0][0] + cpu, sched[0][1] + rq)
        g.sent("b")
    s = g.summary()
    assert s["setpoint_gap_max_s"] == 1.2 and s["setpoint_gaps_over_1s"] == 1 and s["setpoint_gaps_over_0_5s"] == 2
    assert s["setpoint_gap_max_split"] == {"cpu_s": 0.01, "runqueue_s": 1.1, "other_s": 0.09}
    assert s["setpoint_gap_max_where"] == "a -> b" or s["setpoint_gap_max_where"] == "b"
    g.restart()
    wall[0] += 100.0
    assert g.sent("c") is None and g.summary()["setpoint_gap_max_s"] == 1.2


def test_loop_pauses_keep_the_worst_with_their_split():
    wall = [0.0]
    sched = [(0.0, 0.0)]
    p = LoopPauses(clock=lambda: wall[0], sched=lambda: sched[0], warn_s=0.5)
    p.tick("x")
    for i, (dt, cpu, rq) in enumerate(((0.01, 0.01, 0.0), (0.7, 0.1, 0.5), (0.9, 0.0, 0.0))):
        wall[0] += dt
        sched[0] = (sched[0][0] + cpu, sched[0][1] + rq)
        p.tick(f"step {i}")
    s = p.summary()
    assert s["loop_pauses_over_0_5s"] == 2
    assert [w["wall_s"] for w in s["loop_pauses_worst"]] == [0.9, 0.7]
    assert s["loop_pauses_worst"][1] == {"wall_s": 0.7, "cpu_s": 0.1, "runqueue_s": 0.5, "other_s": 0.1,
                                         "where": "step 1"}


def test_percentile_is_numpys_linear():
    v = [3.0, 1.0, 4.0, 1.0, 5.0, 9.0, 2.0, 6.0]
    for q in (0, 50, 99, 100):
        assert percentile(v, q) == pytest.approx(float(np.percentile(v, q)))
    assert percentile([], 50) is None


def test_the_sender_re_sends_the_point_last_flown_and_never_runs_the_guard(policy):
    """The separation guard reads the peers the loop's thread updates: only the loop runs it;
    the sender re-sends exactly the point the loop flew last."""
    link = _Link()
    ctl = _controller(policy, link)
    try:
        callers: list[str] = []

        def guard(x, y, a):
            callers.append(threading.current_thread().name)
            return x + 1.0, y  # the guard moves the plan 1 m east

        ctl.setpoints.guard = guard
        got = threading.Event()
        link.on_send = lambda: got.set() if link.by_sender() >= 3 else None
        ctl.set_setpoint(25.0, 25.0)
        assert got.wait(HANG_S)
        ctl.setpoints.close()
        assert callers and set(callers) == {"MainThread"}
        assert ctl.setpoints.flown == (26.0, 25.0, 10.0)
    finally:
        ctl.close()
