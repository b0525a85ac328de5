"""Unit tests of the onboard controller's decision logic, without processes.

Lattice bookkeeping, the failsafe state machine, swarm staleness and report fallback, the
features assembly (same action as the learning side's Policy.act), the configuration (TOML,
flags, policy mismatch), and a hypothesis property test: whatever the policy, the tracker or a
message says, every setpoint is finite and inside the geofence.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from link_doubles import ImmediateRequests

from mav_sat.onboard.controller import ControllerConfig, DecisionMaker, Failsafe, LatticeCell, load_toml, snap
from mav_sat.onboard.controller.episode import EpisodeClock, decision_time_s, step_at
from mav_sat.onboard.controller.loop import placement_for_home
from mav_sat.onboard.controller.phase import Phase
from mav_sat.onboard.geofence import Geofence
from mav_sat.onboard.swarm import PeerTable, icao_address, merge_points, report_key
from mav_sat.policy import PolicyError, load_policy

ROOT = Path(__file__).resolve().parent.parent
N4 = ROOT / "policies" / "n4_d.npz"
N2 = ROOT / "policies" / "n2_d.npz"


@pytest.fixture(scope="module")
def policy():
    return load_policy(N4)


# -- lattice -------------------------------------------------------------------------------
def test_snap_to_the_start_anchored_lattice():
    assert snap(25.4, 24.6, (25.0, 25.0)) == (25.0, 25.0)
    assert snap(27.6, 21.2, (25.0, 25.0)) == (28.0, 21.0)


@settings(deadline=None)
@given(x=st.floats(-1e6, 1e6), y=st.floats(-1e6, 1e6), spacing=st.sampled_from([0.5, 1.0, 3.0]))
def test_snap_is_the_closed_form_and_the_fences_snap_inside_the_fence(x, y, spacing):
    """One lattice snap: the controller's (unbounded) and the geofence's (bounded) agree."""
    sx, sy = snap(x, y, (25.0, 25.0), spacing)
    assert (sx, sy) == (25.0 + spacing * round((x - 25.0) / spacing), 25.0 + spacing * round((y - 25.0) / spacing))
    fence = Geofence(50.0, 50.0, 5.0, 20.0)
    fx, fy, _ = fence.snap_to_lattice(x, y, spacing, (25.0, 25.0))
    if fence.contains(sx, sy, 10.0):
        assert (fx, fy) == (sx, sy)
    else:
        assert fence.contains(fx, fy, 10.0)


def test_snap_refuses_a_non_finite_point():
    with pytest.raises(ValueError, match="finite"):
        snap(math.nan, 1.0, (25.0, 25.0))


def test_lattice_keeps_the_commanded_cell_on_a_late_or_short_arrival():
    lat = LatticeCell((25.0, 25.0), arrival_tol_m=0.5, resnap_dist_m=2.0)
    lat.reset((25.0, 25.0))
    lat.command((28.0, 25.0))
    # the vehicle is 1.2 m short of its cell at the decision: keep the cell, count it late
    assert lat.at_decision((26.8, 25.1)) == (28.0, 25.0)
    assert lat.late == 1 and lat.resnaps == 0
    # arrived: no count
    assert lat.at_decision((27.9, 25.05)) == (28.0, 25.0)
    assert lat.late == 1


def test_lattice_never_drifts_off_the_lattice():
    lat = LatticeCell((25.0, 25.0))
    lat.reset((25.0, 25.0))
    rng = np.random.default_rng(0)
    for _ in range(200):
        cell = lat.at_decision(tuple(np.array(lat.cell) + rng.normal(0, 0.3, 2)))
        lat.command((cell[0] + rng.choice([-3, -1, 0, 1, 3]) + rng.normal(0, 1e-9), cell[1]))
        assert lat.cell[0] == round(lat.cell[0]) and lat.cell[1] == round(lat.cell[1])


def test_lattice_resnaps_when_far_from_its_cell():
    lat = LatticeCell((25.0, 25.0), resnap_dist_m=2.0)
    lat.reset((25.0, 25.0))
    assert lat.at_decision((30.4, 19.7)) == (30.0, 20.0)
    assert lat.resnaps == 1
    assert lat.at_decision((math.nan, 1.0)) == (30.0, 20.0)  # a bad position changes nothing


def test_lattice_keeps_its_cell_on_the_separation_guards_detour_resnap_cost_agent_0_its_path():
    """Regression (issue 27, fake mission of 4 vehicles on 6 episodes): agent 0, flown round a
    lower-priority peer by the separation guard, came 9.5 m from its commanded cell and re-took
    its lattice cell from where the detour had taken it (6-7 resnaps a mission, 0 without the
    separation): the team's path left the policy's and F fell 4 points. On a detour the cell
    stays the commanded one, counted apart; off a detour the far vehicle still resnaps."""
    lat = LatticeCell((25.0, 25.0), resnap_dist_m=6.0)
    lat.reset((25.0, 25.0))
    lat.command((19.0, 28.0))
    assert lat.at_decision((28.4, 26.2), resnap=False) == (19.0, 28.0)
    assert (lat.resnaps, lat.kept_deflected, lat.late) == (0, 1, 1)
    assert lat.at_decision((28.4, 26.2)) == (28.0, 26.0)
    assert (lat.resnaps, lat.kept_deflected) == (1, 1)


# -- episode clock -------------------------------------------------------------------------
def test_decision_k_is_in_step_k_even_when_float_time_lands_just_below_it():
    # 100 + (k - 1) * 0.1 lands a hair below the exact time for 120 of these k: the 1e-9 in
    # step_at keeps every decision time in its own step
    for dt_s in (1.0, 0.1):
        for k in range(1, 301):
            t_k = decision_time_s(100.0, k, dt_s)
            assert step_at(100.0, t_k, dt_s) == k
            assert step_at(100.0, t_k - dt_s / 2, dt_s) == k - 1


def test_episode_clock_rejoins_skips_a_gap_and_finishes():
    clock = EpisodeClock(dt_s=1.0, horizon_steps=30)
    clock.begin(4, 100.0, 99.0)  # announced before its start: from decision 1
    assert clock.k_next == 1 and clock.decision_time_s() == 100.0
    clock.begin(4, 100.0, 112.4)  # a restart mid-episode: the step under way
    assert clock.k_next == 13 and clock.decision_time_s() == 112.0
    clock.reported = True
    clock.skip_to_now(115.0)  # link lost and back: the missed decisions are gone
    assert clock.k_next == 16 and not clock.reported
    clock.skip_to_now(110.0)  # never backwards
    assert clock.k_next == 16
    clock.advance()
    assert clock.k_next == 17
    assert not clock.is_past(100.0, 129.9) and clock.is_past(100.0, 130.0)
    clock.k_next = 31
    assert clock.all_decided() and clock.finish() == 4 and clock.finished == {4}


# -- failsafe ------------------------------------------------------------------------------
def test_failsafe_lost_needs_autopilot_and_wall_silence():
    """The HOLD / FAILSAFE states are the flight machine's (tests/test_flight_machine.py); the
    rule for "lost" is the Failsafe's."""
    fs = Failsafe(timeout_s=5.0, timeout_wall_s=1.0, delay_s=3.0)
    assert not fs.lost(1.0, 0.2, 0.1)
    assert fs.lost(6.0, 1.5, 0.1)  # 6 s of autopilot time and 1.5 s of wall time
    assert not fs.lost(0.5, 4.0, 4.0) and fs.lost(0.5, 5.5, 5.5)  # nothing arrives: wall time judges
    assert fs.hold_over(16.0, 101.5, 19.1, 102.0) and not fs.hold_over(16.0, 101.5, 17.0, 101.7)
    assert fs.hold_over(10.0, 105.5, 10.0, 108.6)  # the autopilot clock frozen: bounded in wall time


def test_failsafe_not_tripped_by_a_sped_up_clock_alone():
    fs = Failsafe(timeout_s=5.0, timeout_wall_s=1.0)
    # 8 s of simulated silence (x10 sitl, 20 % loss) but only 0.8 s of wall time
    assert not fs.lost(8.0, 0.8, 0.01)


# -- swarm ---------------------------------------------------------------------------------
def test_peer_positions_age_out():
    t = PeerTable(own_sysid=1, n_agents=4, stale_s=2.0)
    assert t.update_position(2, (30.0, 25.0, 10.0), now_s=10.0)
    assert t.update_position(3, (20.0, 25.0, 10.0), now_s=11.5)
    assert not t.update_position(1, (0.0, 0.0, 0.0), now_s=11.5)  # our own sysid is no peer
    assert not t.update_position(9, (0.0, 0.0, 0.0), now_s=11.5)  # not in the team
    assert not t.update_position(4, (math.nan, 0.0, 0.0), now_s=11.5)
    assert set(t.fresh_positions(11.9)) == {2, 3}
    assert set(t.fresh_positions(12.5)) == {3}
    assert t.fresh_positions(14.0) == {}


def test_reports_complete_fallback_and_dead_peer():
    t = PeerTable(own_sysid=1, n_agents=3, stale_s=2.0)
    k1, k2 = report_key(0, 1), report_key(0, 2)
    assert t.reports_complete(k1, 0.0)  # nobody reports yet: nothing to wait for
    assert t.add_report(2, icao_address(2, 7), 30.0, 31.0, 0.0)
    assert not t.add_report(2, icao_address(3, 7), 30.0, 31.0, 0.0)  # ICAO of another vehicle
    t.mark(2, k1, 0.0)
    t.mark(3, k1, 0.0)
    assert t.reports(k1) == ([(30.0, 31.0)], 0)
    t.mark(3, k2, 1.0)
    assert not t.reports_complete(k2, 1.0)  # peer 2 has not reported for k2
    pts, stale = t.reports(k2)  # ... so its k1 report stands in
    assert pts == [(30.0, 31.0)] and stale == 1
    assert t.reports_complete(k2, 1.0, skip={2})  # a peer known to be slow is not waited for
    # peer 2's controller died: after 3 * stale_s it is no longer waited for
    t.mark(3, report_key(0, 5), 7.0)
    assert t.reports_complete(report_key(0, 5), 7.0)


def test_a_report_a_few_wall_ms_late_at_a_sped_up_sitl_leaves_its_peer_waited_for():
    """Regression (issue 27): at a sitl 5x sped up, 0.1 s of report_wait_s is 20 wall ms; a
    peer whose report took 30 ms (0.15 s of autopilot time) counted as slow, so the team decided
    without it: 141-157 of 180 decisions of three controllers took agent 0's previous report
    and its lagging position for its cell (a fake mission under chrt -f 10, F ratio 0.894 against
    0.956 / 0.964 of runs without). A peer is slow only once it is also later than
    report_wait_wall_s of wall time after this controller began to wait for it."""
    from mav_sat.onboard.controller.protocol import slow_peers

    t = PeerTable(own_sysid=1, n_agents=3, stale_s=2.0)
    clock = EpisodeClock(1.0, 30)
    clock.begin(0, 100.0, 99.0)
    k1, k2 = report_key(0, 1), report_key(0, 2)
    assert clock.looked_wall(k1, 500.000) == 500.000 and clock.looked_wall(k1, 500.2) == 500.000
    t.mark(2, k1, 100.15, wall_s=500.030)  # 0.15 s of autopilot time, 30 ms of wall time late
    t.mark(3, k1, 100.02, wall_s=500.004)
    assert slow_peers(t, clock, 0.1) == {2}  # autopilot time alone: slow (the rule before)
    assert slow_peers(t, clock, 0.1, 0.05) == set()
    clock.looked_wall(k2, 501.000)
    t.mark(2, k2, 101.4, wall_s=501.080)  # late in both: not waited for
    assert slow_peers(t, clock, 0.1, 0.05) == {2}


def test_copies_of_a_report_add_up_and_parts_whose_marker_was_lost_join_no_later_report():
    """A report goes out 3 times back to back over a lossy radio: whatever of each copy came
    adds up (a copy with nothing left but its marker empties nothing), a late copy does not
    move the peer's report time, and parts whose every marker was lost (they came a decision
    earlier, in wall time) are not taken as parts of the next decision's report."""
    t = PeerTable(own_sysid=1, n_agents=2, stale_s=2.0)
    k1, k2, k3 = (report_key(0, k) for k in (1, 2, 3))
    a, b = icao_address(2, 1), icao_address(2, 2)
    t.add_report(2, a, 30.0, 31.0, 1.0, wall_s=100.000)  # copy 1: track a and the cell, marker lost
    t.add_cell(2, 28.0, 28.0, wall_s=100.000)
    t.add_report(2, b, 10.0, 11.0, 1.0, wall_s=100.001)  # copy 2: track b (a and the cell lost)
    t.mark(2, k1, 1.0, wall_s=100.001)
    t.mark(2, k1, 1.02, wall_s=100.002)  # copy 3: only its marker came
    pts, _ = t.reports(k1)
    assert sorted(pts) == [(10.0, 11.0), (30.0, 31.0)]
    assert t.state_positions(k1, 1.0) == {}  # no position heard: in no state, cell or not
    assert t.peers[2].cells[k1] == (28.0, 28.0) and t.peers[2].report_time_s == 1.0
    t.add_report(2, a, 31.0, 32.0, 2.0, wall_s=101.0)  # decision 2: every marker lost
    t.add_cell(2, 31.0, 28.0, wall_s=101.0)
    t.add_report(2, b, 12.0, 11.0, 3.0, wall_s=102.0)  # decision 3: track b only, no cell
    t.mark(2, k3, 3.0, wall_s=102.0)
    assert t.reports(k3) == ([(12.0, 11.0)], 0)
    assert k3 not in t.peers[2].cells and k2 not in t.peers[2].reports
    t.update_position(2, (29.5, 27.0, 10.0), 3.0)
    assert t.state_positions(k3, 3.0) == {2: (29.5, 27.0)}  # no cell of k3 came: where it is


def test_merge_points_within_radius():
    m = merge_points([(10.0, 10.0), (11.0, 10.0), (30.0, 30.0)], radius_m=2.0)
    assert m.shape == (2, 2)
    assert np.allclose(m[0], [10.5, 10.0]) and np.allclose(m[1], [30.0, 30.0])
    assert merge_points([]).shape == (0, 2)


# -- features and the decision --------------------------------------------------------------
def test_decision_equals_the_learning_sides_greedy_action(policy):
    sc = policy.scenario
    fence = Geofence.from_scenario(sc, 2.0, 30.0)
    rng = np.random.default_rng(1)
    for _ in range(50):
        agents = np.round(rng.uniform(0, 50, (4, 2)))
        targets = rng.uniform(0, 50, (2, 2))
        for j in range(4):
            dm = DecisionMaker(policy, j, fence, 10.0)
            peers = np.delete(agents, j, axis=0) + rng.uniform(-0.4, 0.4, (3, 2))  # snapped back
            d = dm.decide(agents[j], peers, targets)
            want = policy.act(j, agents, targets, np.ones(2, bool))
            assert d.action == want
            assert d.cell == (agents[j, 0] + sc.action_deltas_m[want, 0], agents[j, 1] + sc.action_deltas_m[want, 1])


def test_known_targets_merge_own_and_peers(policy):
    dm = DecisionMaker(policy, 0, Geofence.from_scenario(policy.scenario, 2.0, 30.0), 10.0, merge_radius_m=2.0)
    k = dm.known_targets([(10.0, 10.0), (math.nan, 1.0)], [(10.5, 10.5), (40.0, 40.0)])
    assert k.shape == (2, 2)


class _HostilePolicy:
    """Stands in for a policy: returns whatever hypothesis says, or raises."""

    def __init__(self, real, action):
        self._real = real
        self.action = action
        self.scenario = real.scenario
        self.n_agents = real.n_agents
        self.empty_distance_m = real.empty_distance_m

    def legal_mask(self, pos):
        return self._real.legal_mask(pos)

    def greedy_action(self, agent, features, legal):
        if self.action is None:
            raise ValueError("broken policy")
        return self.action


finite_or_not = st.floats(allow_nan=True, allow_infinity=True, width=64)


@settings(deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(cell=st.tuples(finite_or_not, finite_or_not),
       peers=st.lists(st.tuples(finite_or_not, finite_or_not), max_size=5),
       targets=st.lists(st.tuples(finite_or_not, finite_or_not), max_size=5),
       action=st.one_of(st.none(), st.integers(-10**6, 10**6)),
       margin=st.floats(0.0, 5.0), alt=st.floats(2.0, 30.0))
def test_every_setpoint_is_inside_the_geofence(policy, cell, peers, targets, action, margin, alt):
    fence = Geofence.from_scenario(policy.scenario, 2.0, 30.0, margin)
    dm = DecisionMaker(_HostilePolicy(policy, action), 0, fence, alt)
    for _ in range(3):  # the fallback chain (last safe setpoint) too
        d = dm.decide(cell, peers, targets)
        sp = d.setpoint
        assert all(math.isfinite(v) for v in (sp.x_m, sp.y_m, sp.altitude_m))
        assert fence.contains(sp.x_m, sp.y_m, sp.altitude_m)
        assert 0 <= d.action < policy.scenario.n_actions


@settings(deadline=None)
@given(x=finite_or_not, y=finite_or_not)
def test_fence_point_of_any_request_is_inside(x, y):
    from mav_sat.policy import load_policy as lp

    pol = lp(N2)
    fence = Geofence.from_scenario(pol.scenario, 2.0, 30.0, 1.0)
    dm = DecisionMaker(pol, 1, fence, 10.0)
    c = dm.fence_point(x, y)
    assert fence.contains(c.x_m, c.y_m, c.altitude_m)


# -- frames placement ----------------------------------------------------------------------
def test_default_placement_puts_home_at_the_agent_start():
    place = placement_for_home(47.397742, 8.545594, 488.0, (25.0, 25.0))
    x, y, a = place.geodetic_to_area(47.397742, 8.545594, 498.0)
    assert abs(x - 25.0) < 1e-3 and abs(y - 25.0) < 1e-3 and abs(a - 10.0) < 1e-9
    n, e, d = place.area_to_ned(28.0, 24.0, 10.0)
    assert (round(float(n), 9), round(float(e), 9), float(d)) == (-1.0, 3.0, -10.0)


# -- configuration -------------------------------------------------------------------------
def test_config_from_toml_and_flags_override(tmp_path):
    from mav_sat.cli import build_parser
    from mav_sat.commands.fly import config_from_args

    toml = tmp_path / "companion.toml"
    toml.write_text(f'[controller]\npolicy = "{N4}"\nagent = 2\naltitude_m = 12\nfailsafe = "land"\n'
                    'autopilot = "/dev/ttyAMA0,921600"\n')
    assert load_toml(toml)["agent"] == 2
    args = build_parser().parse_args(["fly", "--config", str(toml), "--altitude-m", "15"])
    cfg = config_from_args(args)
    assert (cfg.agent, cfg.altitude_m, cfg.failsafe, cfg.sysid) == (2, 15.0, "land", 3)
    assert cfg.autopilot_url == "/dev/ttyAMA0,921600"
    assert cfg.swarm_url == "udpin:127.0.0.1:14702"


def test_config_reads_the_old_altitude_key_with_a_deprecation_warning(tmp_path):
    toml = tmp_path / "old.toml"
    toml.write_text(f'policy = "{N4}"\naltitude = 12\n')
    with pytest.warns(DeprecationWarning, match="altitude is now altitude_m"):
        cfg = ControllerConfig.from_mapping(load_toml(toml), source=str(toml))
    assert cfg.altitude_m == 12.0
    with pytest.raises(ValueError, match="both altitude .* and altitude_m"):
        ControllerConfig.from_mapping({"altitude": 12.0, "altitude_m": 11.0})


def test_config_rejects_bad_values(tmp_path):
    with pytest.raises(ValueError, match="unknown controller setting"):
        ControllerConfig.from_mapping({"altitudee": 10})
    with pytest.raises(ValueError, match="must be float"):
        ControllerConfig.from_mapping({"altitude_m": "high"})
    with pytest.raises(ValueError, match="geofence band"):
        ControllerConfig(altitude_m=50.0)
    with pytest.raises(ValueError, match="failsafe"):
        ControllerConfig(failsafe="explode")
    bad = tmp_path / "bad.toml"
    bad.write_text("agent = [")
    with pytest.raises(ValueError, match="not valid TOML"):
        load_toml(bad)


def test_a_mismatched_policy_refuses_to_fly():
    from mav_sat.commands.fly import load_checked_policy

    with pytest.raises(PolicyError, match="another scenario.*n_agents"):
        load_checked_policy(ControllerConfig(policy=str(N2), vehicles=4))
    with pytest.raises(PolicyError, match="actions"):
        load_checked_policy(ControllerConfig(policy=str(N4), actions="stay,+x1,-x1"))
    with pytest.raises(PolicyError, match="team of 2"):
        load_checked_policy(ControllerConfig(policy=str(N2), agent=3))


def test_fly_command_prints_why_it_refuses(capsys):
    from mav_sat.cli import main

    code = main(["fly", "--policy", str(N2), "--vehicles", "4", "--agent", "0"])
    assert code == 2
    assert "n_agents: 2 != 4" in capsys.readouterr().err


def test_cli_help_lists_fly_and_mission():
    from mav_sat.cli import build_parser

    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    assert {"fly", "mission"} <= set(sub.choices)


# -- the loop, with a fake link (no processes) ----------------------------------------------
class _FakeLink(ImmediateRequests):
    """Just enough of a VehicleLink: a state the test sets, a record of what was sent."""

    def __init__(self):
        from mav_sat.onboard.link.base import VehicleState

        self.state = VehicleState(sysid=1)
        self.flavour = "px4"
        self.sent_global: list[tuple[float, float, float]] = []
        self.commands: list[str] = []
        self.events: list = []
        self.should_stop = lambda: False

    def poll(self, timeout_s):
        ev, self.events = self.events, []
        return ev

    def heartbeat_age(self, wall):
        return 0.0, 0.0

    def send_position_global(self, lat, lon, rel_alt, vel_ned_m_s=None):
        self.sent_global.append((lat, lon, rel_alt))

    def request_telemetry(self, *a):
        self.commands.append("telemetry")

    def arm(self):
        self.commands.append("arm")

    def takeoff(self, alt):
        self.commands.append("takeoff")

    def disarm(self):
        self.commands.append("disarm")
        self.state.armed = False

    def land(self):
        self.commands.append("land")

    def return_to_launch(self):
        self.commands.append("rtl")

    def close(self):
        pass

    companion_sysid = 1

    def read_params(self, names, timeout_s=3.0):
        from mav_sat.onboard.controller.preflight import failsafe_params

        values = failsafe_params(self.flavour, 10.0, self.companion_sysid)  # agent 0's layer
        return {n: values[n] for n in names if n in values}


def _ready_to_arm(ctl, link):
    """The vehicle stands at home with a fix and an EKF position (the pre-flight checks pass)."""
    s = link.state
    hx, hy = ctl.placement.home_area_m
    _at(ctl, link, hx, hy, 0.0, 10.0)
    s.home = s.geodetic[:3]
    s.ned, s.ned_time_s = (0.0, 0.0, 0.0), 10.0


def _controller(policy, agent=0, **cfg_kw):
    from mav_sat.onboard.controller.loop import FlightController

    cfg = ControllerConfig(policy=str(N4), agent=agent, swarm="none", start=cfg_kw.pop("start", "now"), **cfg_kw)
    link = _FakeLink()
    ctl = FlightController(cfg, policy, link)  # type: ignore[arg-type]
    ctl.placement = placement_for_home(47.4, 8.5, 400.0, (25.0, 25.0))
    ctl.phase = Phase.TO_START  # connected, in offboard (tests of connecting set CONNECTING)
    return ctl, link


def _at(ctl, link, x, y, alt, t_s):
    """The autopilot reports the vehicle at area (x, y), alt m above home, at its time t_s."""
    lat, lon, _ = ctl.placement.area_to_geodetic(x, y, 0.0)
    link.state.geodetic = (float(lat), float(lon), 400.0 + alt, alt)
    link.state.geodetic_time_s = link.state.time_s = t_s


def _sent_area(ctl, link):
    lat, lon, alt = link.sent_global[-1]
    x, y, _ = ctl.placement.geodetic_to_area(lat, lon, 0.0)
    return round(float(x), 6), round(float(y), 6), alt


def test_loop_decides_on_the_autopilot_clock_after_the_scan(policy):
    from mav_sat.onboard.link.base import Scan

    ctl, link = _controller(policy, start="now")
    _at(ctl, link, 25.0, 25.0, 10.0, 99.0)  # at the start cell, 10 m
    ctl.phase = Phase.READY
    ctl._on_announcement("EP_START", 0, 100.0)
    assert ctl.phase == Phase.EPISODE and ctl.k_next == 1 and ctl.lattice.cell == (25.0, 25.0)
    ctl.step()  # before the start: no decision
    assert ctl.stats["steps_flown"] == 0
    link.state.time_s = 100.0
    ctl.step()  # the start has come but its scan has not: wait (bounded by scan_wait_s)
    assert ctl.stats["steps_flown"] == 0
    link.events = [Scan(100.0, np.zeros((0, 2)))]
    ctl.step()
    assert ctl.stats["steps_flown"] == 1 and ctl.k_next == 2
    want = policy.act(0, np.full((1, 2), 25.0), np.zeros((0, 2)), np.zeros(0, bool))
    dx, dy = policy.scenario.action_deltas_m[want]
    assert ctl.lattice.cell == (25.0 + dx, 25.0 + dy)
    # a geodetic setpoint (SET_POSITION_TARGET_GLOBAL_INT, altitude above home) of the new cell
    assert _sent_area(ctl, link) == (25.0 + dx, 25.0 + dy, 10.0)


def test_loop_rejoins_a_running_episode_on_the_nearest_cell(policy):
    ctl, link = _controller(policy)
    _at(ctl, link, 25.0 - 6.9, 25.0 + 3.2, 10.0, 112.4)  # restarted mid-episode
    ctl.phase = Phase.TO_START
    ctl._on_announcement("EP_START", 4, 100.0)
    assert ctl.phase == Phase.EPISODE and ctl.episode == 4
    assert ctl.k_next == 13  # the step under way: start + 12 s <= now < start + 13 s
    assert ctl.lattice.cell == (18.0, 28.0) and ctl.stats["rejoins"] == 1
    ctl._on_announcement("EP_START", 3, 60.0)  # an old episode's announcement: ignored
    assert ctl.episode == 4


def test_loop_ends_the_episode_on_time_and_heads_back(policy):
    ctl, link = _controller(policy)
    _at(ctl, link, 25.0, 25.0, 10.0, 99.0)
    ctl.phase = Phase.READY
    ctl._on_announcement("EP_START", 0, 100.0)
    ctl.k_next = 31
    link.state.time_s = 130.0
    ctl.step()
    # back to its slot of the start cell (agent 0 of 4: 2 / sqrt(2) m east of it)
    assert ctl.phase == Phase.TO_START and ctl.finished == {0}
    assert ctl.setpoint[:2] == pytest.approx((25.0 + 2 ** 0.5, 25.0))
    ctl._on_announcement("EP_START", 0, 100.0)  # a late repeat of the finished episode
    assert ctl.phase != Phase.EPISODE
    ctl._on_announcement("EP_END", -1, 131.0)
    assert ctl.all_done


def test_team_start_in_unix_time_is_mapped_onto_the_autopilot_clock(policy):
    """Issue 11, mismatch 3: the ground station's start (UNIX time) on this autopilot's boot
    clock through SYSTEM_TIME; END -1 means all done."""
    from mav_sat.onboard.start import ALL_DONE, END, START, TeamCommand

    ctl, link = _controller(policy)
    _at(ctl, link, 25.0, 25.0, 10.0, 99.0)
    link.state.unix_minus_boot_s = 1_765_000_000.0  # UNIX = boot + 1765000000 s
    ctl.phase = Phase.READY
    from mav_sat.onboard.controller import protocol

    protocol.on_team_command(ctl, TeamCommand(START, 3, 1_765_000_102.5, 30, (255, 190)))
    assert ctl.phase == Phase.EPISODE and ctl.episode == 3 and ctl.clock.start_s == pytest.approx(102.5)
    protocol.on_team_command(ctl, TeamCommand(END, ALL_DONE, 0.0, 0, (255, 190)))
    assert ctl.all_done


def test_start_now_begins_an_episode_at_the_start_cell(policy):
    ctl, link = _controller(policy, start="now")
    _at(ctl, link, 25.0, 25.0, 10.0, 49.0)
    ctl.phase = Phase.TO_START
    ctl.step()
    assert ctl.phase == Phase.TO_START  # over the start cell, but not at its own slot of it
    _at(ctl, link, *ctl.start_slot, 10.0, 50.0)
    ctl.phase = Phase.TO_START
    ctl.step()
    assert ctl.phase == Phase.EPISODE and ctl.episode == 0 and ctl.clock.start_s == 50.0


def test_each_agent_flies_its_own_altitude_layer(policy):
    ctl, link = _controller(policy, agent=2)
    assert ctl.cfg.flight_altitude_m == 14.0  # 10 m + 2 * 2 m
    ctl.set_setpoint(25.0, 25.0)
    assert _sent_area(ctl, link)[2] == 14.0
    _at(ctl, link, 25.0, 25.0, 10.0, 1.0)
    assert not ctl.at_start(ctl.own_area())  # agent 0's layer is not agent 2's


def test_a_new_cell_too_close_to_a_peer_is_not_flown(policy):
    from mav_sat.onboard.controller.protocol import too_close
    from mav_sat.onboard.link.base import Scan

    assert too_close([(0.0, 0.0, 10.0)], (1.0, 1.0, 10.0), 1.5)
    assert not too_close([(0.0, 0.0, 12.0)], (1.0, 0.0, 10.0), 1.5)  # another altitude layer
    # a peer passing through our layer next to the start cell: every cell within 3 m is too close
    ctl, link = _controller(policy, start="now", min_peer_distance_m=4.5)
    _at(ctl, link, 25.0, 25.0, 10.0, 99.0)
    ctl.phase = Phase.READY
    ctl._on_announcement("EP_START", 0, 100.0)
    ctl.peers.update_position(2, (25.5, 25.5, 10.0), 100.0)
    link.state.time_s = 100.0
    link.events = [Scan(100.0, np.zeros((0, 2)))]
    ctl.step()
    assert ctl.stats["steps_flown"] == 1 and ctl.stats["peer_distance_holds"] == 1
    assert _sent_area(ctl, link)[:2] == (25.0, 25.0) and ctl.lattice.cell == (25.0, 25.0)


def test_uncommanded_mode_change_stops_commanding_and_exits_non_zero(policy):
    """Issue 11, mismatch 7: a pilot switches to POSCTL mid-flight: no setpoint follows."""
    import time

    from mav_sat.onboard.controller.modewatch import OFFBOARD
    from mav_sat.onboard.link.modes import PX4_OFFBOARD, PX4_POSCTL

    ctl, link = _controller(policy)
    _at(ctl, link, 25.0, 25.0, 10.0, 99.0)
    s = link.state
    s.armed, s.custom_mode, s.heartbeat_wall_s = True, PX4_OFFBOARD, time.monotonic()
    ctl.modes.expect("px4", OFFBOARD, time.monotonic() - 10.0)
    ctl.set_setpoint(25.0, 25.0)
    ctl.step()
    assert ctl.phase != Phase.DONE
    n_sent = len(link.sent_global)
    s.custom_mode, s.heartbeat_wall_s = PX4_POSCTL, time.monotonic()
    ctl.step()
    assert ctl.phase == Phase.DONE and ctl.exit_code == 3
    assert ctl.summary()["stopped_by"] == "mode change to POSCTL"
    ctl.setpoints.send()
    assert len(link.sent_global) == n_sent and "arm" not in link.commands and "land" not in link.commands


def test_recovery_after_a_failsafe_never_rearms_a_landed_vehicle(policy):
    """on_recovery resume: the vehicle landed and disarmed during the failsafe: left alone."""
    ctl, link = _controller(policy, on_recovery="resume")
    _at(ctl, link, 25.0, 25.0, 0.0, 99.0)
    link.state.armed = False
    ctl.phase, ctl.link_lost = Phase.FAILSAFE, True
    link.heartbeat_age = lambda wall: (0.0, 0.0)
    ctl.step()  # heartbeat back: "resumed"
    assert ctl.failsafe.events["resumed"] == 1
    assert "arm" not in link.commands and "takeoff" not in link.commands
    assert ctl.phase == Phase.DONE and ctl.exit_code == 4  # ExitCode.NO_VEHICLE: left to the failsafe


@pytest.mark.parametrize("state", [Phase.HOLD, Phase.FAILSAFE])
def test_a_flight_that_ends_with_the_link_lost_exits_4(policy, state):
    """Stopped (a signal) while the autopilot's heartbeat is lost: ExitCode.NO_VEHICLE, not 0."""
    ctl, link = _controller(policy)
    assert ctl.exit_code == 0
    ctl.phase, ctl.link_lost = state, True
    assert ctl.exit_code == 4
    ctl.stop_requested = "SIGTERM"
    link.heartbeat_age = lambda wall: (60.0, 60.0)  # still lost
    for _ in range(3):
        ctl.step()
    if state == Phase.FAILSAFE:  # the autopilot flies its failsafe: the controller ends, exit 4
        assert ctl.phase == Phase.DONE
    assert ctl.exit_code == 4


def test_link_back_with_on_recovery_stay_exits_4(policy):
    """on_recovery stay: the link came back after the failsafe, the vehicle is left to it: exit 4."""
    ctl, link = _controller(policy, on_recovery="stay")
    _at(ctl, link, 25.0, 25.0, 10.0, 99.0)
    ctl.phase, ctl.link_lost = Phase.FAILSAFE, True
    link.heartbeat_age = lambda wall: (0.0, 0.0)
    ctl.step()  # heartbeat back: "recovered_staying_safe"
    assert ctl.phase == Phase.DONE and ctl.exit_code == 4


def test_an_exception_in_the_loop_ends_with_rtl(policy):
    ctl, link = _controller(policy)
    _at(ctl, link, 25.0, 25.0, 10.0, 99.0)
    link.state.armed = True
    ctl.setup = lambda: None  # already flying

    def broken(timeout_s):
        raise RuntimeError("a bug")
    link.poll = broken
    with pytest.raises(RuntimeError, match="a bug"):
        ctl.run()
    assert link.commands[-1] == "rtl"


def test_a_team_without_area_origin_is_refused(policy):
    from mav_sat.onboard.controller.loop import FlightController

    cfg = ControllerConfig(policy=str(N4), agent=1)
    with pytest.raises(ValueError, match="area_origin"):
        FlightController(cfg, policy, _FakeLink())  # type: ignore[arg-type]


CORE_ONLY = '''
import sys, importlib.abc, importlib.util
BLOCK = {"numba", "rerun", "highspy", "ray", "mavsdk", "matplotlib", "pettingzoo", "gymnasium", "tqdm"}
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path, target=None):
        if name.split(".")[0] in BLOCK:
            raise ImportError("not in the core install: " + name)
sys.meta_path.insert(0, Block())
_find = importlib.util.find_spec
importlib.util.find_spec = lambda name, *a, **k: None if name.split(".")[0] in BLOCK else _find(name, *a, **k)
import numpy as np
from mav_sat.cli import build_parser
from mav_sat.commands.fly import load_checked_policy
from mav_sat.onboard.controller import ControllerConfig, DecisionMaker
from mav_sat.onboard.controller.loop import FlightController
from mav_sat.onboard.geofence import Geofence
import mav_sat.onboard.link.pymavlink_link, mav_sat.onboard.swarm, mav_sat.onboard.tracker
build_parser().parse_args(["fly", "--policy", sys.argv[1]])
pol = load_checked_policy(ControllerConfig(policy=sys.argv[1], vehicles=4))
d = DecisionMaker(pol, 0, Geofence.from_scenario(pol.scenario, 2.0, 30.0), 10.0).decide((25.0, 25.0), [], [])
print("ok", d.action)
'''


def test_the_controller_runs_from_the_core_install():
    """numpy, pymavlink, filterpy, scipy only: no numba, rerun, highspy, ray or mavsdk."""
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", CORE_ONLY, str(N4)], cwd=ROOT, capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.startswith("ok")


def test_mode_watch_allows_the_commanded_modes_after_a_grace():
    from mav_sat.onboard.controller.modewatch import LAND, OFFBOARD, TAKEOFF, ModeWatch
    from mav_sat.onboard.link.modes import APM_GUIDED, APM_LOITER, PX4_HOLD, PX4_LAND, PX4_TAKEOFF

    w = ModeWatch(grace_s=1.5)
    assert w.check("px4", True, PX4_HOLD, 100.0) == ""  # nothing commanded yet
    w.expect("px4", TAKEOFF, 100.0)
    assert w.check("px4", True, PX4_TAKEOFF, 102.0) == "" and w.check("px4", True, PX4_HOLD, 102.0) == ""
    w.expect("px4", OFFBOARD, 110.0)
    assert w.check("px4", True, PX4_HOLD, 111.0) == ""  # a HEARTBEAT within the grace: old mode
    assert "HOLD" in w.check("px4", True, PX4_HOLD, 111.6) and w.changed_to == "HOLD"
    assert w.check("px4", False, PX4_HOLD, 112.0) == ""  # disarmed: nothing to fight
    w.expect("px4", LAND, 120.0)
    assert w.check("px4", True, PX4_LAND, 125.0) == ""
    w.expect("ardupilot", OFFBOARD, 0.0)
    assert w.check("ardupilot", True, APM_GUIDED, 5.0) == ""
    assert "LOITER" in w.check("ardupilot", True, APM_LOITER, 5.0)
    w.stop()
    assert w.check("ardupilot", True, APM_LOITER, 9.0) == ""


def test_landing_sends_land_again_only_while_the_mode_is_not_land(policy):
    """Issue 11: RTL / LAND are read back from the HEARTBEAT, not re-sent forever."""
    import time

    from mav_sat.onboard.link.modes import PX4_LAND

    ctl, link = _controller(policy)
    _at(ctl, link, 25.0, 25.0, 10.0, 99.0)  # home is (25, 25): straight to landing
    s = link.state
    s.armed, s.landed_state = True, 2

    def land():
        link.commands.append("land")
        s.custom_mode, s.heartbeat_wall_s = PX4_LAND, time.monotonic() + 0.01  # the autopilot obeys

    link.land = land
    polls = {"n": 0}

    def poll(timeout_s):
        polls["n"] += 1
        s.heartbeat_wall_s = time.monotonic()
        if polls["n"] > 60:  # ~3 s later: touchdown and disarm
            s.landed_state, s.armed = 1, False
        return []
    link.poll = poll
    ctl.return_and_land(timeout_s=20.0)
    assert ctl.phase == Phase.DONE and link.commands.count("land") == 1


def test_a_boundary_cell_stays_the_policys_cell_and_is_flown_margin_inside(policy):
    """Issue 11 (PX4 went 0.75 m past the west edge): with fence_margin_m the vehicle is sent
    margin_m inside the area for a cell on its edge, while the policy's cell stays the paper's
    lattice cell (boundary included), so its next state is the one it was trained on."""
    from mav_sat.onboard.controller import protocol

    ctl, link = _controller(policy, start="now", fence_margin_m=1.0)
    # a cell next to an edge from which the greedy policy steps onto the edge
    found = None
    for side in range(4):
        for i in range(3, 48):
            for off in (1.0, 3.0):
                x, y = [(off, i), (50 - off, i), (i, off), (i, 50 - off)][side]
                d = ctl.decider.decide((float(x), float(y)), [], [])
                if d.cell[0] in (0.0, 50.0) or d.cell[1] in (0.0, 50.0):
                    found = ((float(x), float(y)), d.cell)
                    break
            if found:
                break
        if found:
            break
    assert found, "no cell next to an edge from which the policy steps onto it"
    start, edge_cell = found
    _at(ctl, link, *start, 10.0, 99.0)
    ctl.phase, ctl.clock.reported = Phase.EPISODE, True
    ctl.clock.begin(0, 99.0, 99.0)
    ctl.lattice.reset(start)
    link.state.time_s = 99.0
    protocol.decide(ctl, 0, 99.0)
    assert ctl.lattice.cell == edge_cell  # the policy's cell, on the edge
    sx, sy, _ = _sent_area(ctl, link)
    want = (min(max(edge_cell[0], 1.0), 49.0), min(max(edge_cell[1], 1.0), 49.0))
    assert (sx, sy) == want and want != edge_cell  # flown 1 m inside
    # the vehicle arrives where it was sent: on time, no resnap, no arrival error
    _at(ctl, link, *want, 10.0, 100.0)
    ctl.clock.advance()
    protocol.decide(ctl, 0, 100.0)
    assert ctl.lattice.late == 0 and ctl.lattice.resnaps == 0
    assert ctl.arrival_errors_m[-1] == pytest.approx(0.0, abs=1e-6)


# -- arming retries and signals during take-off (issue 11) ---------------------------------
def _refusing_arm(link, refusals, retriable=True):
    """``link.arm`` refuses ``refusals`` times (as PX4 right after boot), then arms."""
    from mav_sat.onboard.link.base import CommandRefused

    calls = {"n": 0}

    def arm():
        calls["n"] += 1
        link.commands.append("arm")
        if calls["n"] <= refusals:
            raise CommandRefused("arming refused by system 1: MAV_RESULT 1 (TEMPORARILY_REJECTED)", "arming", 1,
                                 retriable)
        link.state.armed = True
    link.arm = arm
    return calls


def _arm(ctl, bound_wall_s=30.0):
    """The go on a connected vehicle on the ground: tick ARMING until it leaves (bounded in wall
    time: the retries are ARM_RETRY_PERIOD_S of wall time apart)."""
    import time

    from mav_sat.onboard.controller import connect

    ctl.phase = Phase.CONNECTING
    ctl.go_by = "fly --arm"
    connect.take_control(ctl.ctx)
    assert ctl.phase == Phase.ARMING
    deadline = time.monotonic() + bound_wall_s
    while time.monotonic() < deadline:
        if ctl.phase != Phase.ARMING:
            return
        ctl.step()
    raise AssertionError("ARMING never ended")


def test_arming_refused_for_a_while_is_asked_again_until_it_passes(policy):
    ctl, link = _controller(policy, arm_retry_s=10.0)
    _ready_to_arm(ctl, link)
    _refusing_arm(link, 2)
    _arm(ctl)
    assert link.state.armed and link.commands.count("arm") == 3 and ctl.stats["arm_refusals"] == 2
    assert ctl.phase == Phase.TAKING_OFF and link.commands[-1] == "takeoff"


def test_arming_gives_up_when_the_bound_runs_out_or_the_refusal_is_final(policy):
    from mav_sat.onboard.link.base import CommandRefused

    ctl, link = _controller(policy, arm_retry_s=2.0)
    _ready_to_arm(ctl, link)
    _refusing_arm(link, 100)
    with pytest.raises(CommandRefused, match="still refused after 2 s .2 attempts"):
        _arm(ctl)
    assert not link.state.armed and link.commands.count("arm") == 2
    ctl, link = _controller(policy, arm_retry_s=10.0)
    _ready_to_arm(ctl, link)
    _refusing_arm(link, 100, retriable=False)  # e.g. MAV_RESULT UNSUPPORTED: asking again cannot help
    with pytest.raises(CommandRefused, match="MAV_RESULT 1"):
        _arm(ctl)
    assert link.commands.count("arm") == 1


def test_a_signal_while_arming_is_retried_never_arms(policy):
    ctl, link = _controller(policy, arm_retry_s=30.0)
    _ready_to_arm(ctl, link)
    _refusing_arm(link, 1)
    polls = {"n": 0}

    def poll(timeout_s):
        polls["n"] += 1
        if "arm" in link.commands:
            ctl.stop_requested = "SIGTERM"  # the signal comes in the wait before the next attempt
        return []
    link.poll = poll
    _arm(ctl)
    assert link.commands.count("arm") == 1 and not link.state.armed
    assert ctl.phase == Phase.DONE and ctl.exit_code == 0 and ctl.summary()["armed_by"] == ""


def test_a_signal_during_take_off_lands_where_it_is_without_a_setpoint(policy):
    """ArduCopter (issue 11): SIGTERM in the climb, the reported position 1.2 m from home (GPS
    noise): no setpoint at the flight altitude may go out (it would finish the climb), LAND now."""
    ctl, link = _controller(policy, arm=True)
    link.flavour = "ardupilot"
    _ready_to_arm(ctl, link)
    hx, hy = ctl.placement.home_area_m
    _at(ctl, link, hx + 1.2, hy, 0.0, 10.0)
    s = link.state
    n = {"polls": 0}

    def poll(timeout_s):
        n["polls"] += 1
        if s.armed and "takeoff" in link.commands and n["polls"] == 3:
            _at(ctl, link, hx + 1.2, hy, 3.0, 12.0)
            s.landed_state = 3  # climbing
            ctl.stop_requested = "SIGTERM"
        if "land" in link.commands:
            s.armed, s.landed_state = False, 1  # the autopilot lands and disarms
        return []
    link.poll = poll

    def arm():
        link.commands.append("arm")
        s.armed = True
    link.arm = arm
    ctl.phase = Phase.CONNECTING
    ctl.take_control()
    assert "land" in link.commands and link.sent_global == [], link.sent_global
    assert ctl.phase == Phase.DONE


def test_a_loop_pause_is_measured_and_logged(policy, monkeypatch, caplog):
    """No setpoint goes out while the loop is paused (PX4 leaves offboard after 1 s without one):
    the longest pause is in the summary and one of 0.5 s or more is logged. Wall time is the
    test's: time.monotonic is stepped by hand."""
    import mav_sat.onboard.controller.loop as loop_mod

    ctl, link = _controller(policy)
    _at(ctl, link, 25.0, 25.0, 10.0, 99.0)
    wall = [1000.0]
    monkeypatch.setattr(loop_mod.time, "monotonic", lambda: wall[0])
    ctl.step()
    wall[0] += 0.2
    ctl.step()
    assert ctl.summary()["max_loop_pause_ms"] == 200 and ctl.summary()["loop_pauses"] == 0
    wall[0] += 0.7
    with caplog.at_level("WARNING"):
        ctl.step()
    s = ctl.summary()
    assert s["max_loop_pause_ms"] == 700 and s["loop_pauses"] == 1
    assert "the loop paused 0.70 s" in caplog.text


def test_the_state_puts_peers_on_the_cells_they_reported_not_where_they_lag(policy):
    """Real firmware flies about one decision behind its cell: a peer's reported position is
    metres short of the cell the simulator (and so the policy's training) has it on. The
    decision takes each peer's cell from its report of that decision, where one came."""
    from mav_sat.onboard.link.base import Scan

    own = np.array([[25.0, 25.0]])
    cells = {2: (25.0, 28.0), 3: (22.0, 25.0), 4: (28.0, 25.0)}
    none = (np.zeros((0, 2)), np.zeros(0, bool))
    want = policy.act(0, np.vstack([own, list(cells.values())]), *none)
    lagging = None  # peers a fraction of the way from the start to their cells, where that decides otherwise
    for f in np.linspace(0.2, 0.8, 13):
        phys = {s: (25.0 + f * (c[0] - 25.0), 25.0 + f * (c[1] - 25.0)) for s, c in cells.items()}
        snapped = np.array([[round(x), round(y)] for x, y in phys.values()], dtype=float)
        if policy.act(0, np.vstack([own, snapped]), *none) != want:
            lagging = phys
            break
    assert lagging is not None, "no lag changes this decision: the case does not test anything"

    ctl, link = _controller(policy, start="now")
    _at(ctl, link, 25.0, 25.0, 10.0, 99.0)
    ctl.phase = Phase.READY
    ctl._on_announcement("EP_START", 0, 100.0)
    key = report_key(0, 1)
    for s, (x, y) in lagging.items():
        ctl.peers.update_position(s, (x, y, 13.0), 99.9)
        ctl.peers.add_cell(s, *cells[s])
        ctl.peers.mark(s, key, 99.9)
    link.state.time_s = 100.0
    link.events = [Scan(100.0, np.zeros((0, 2)))]
    ctl.step()
    assert ctl.stats["steps_flown"] == 1
    dx, dy = policy.scenario.action_deltas_m[want]
    assert ctl.lattice.cell == (25.0 + dx, 25.0 + dy)


def test_at_the_first_decision_a_peer_whose_cell_did_not_come_is_on_the_start_cell(policy):
    """Every vehicle is on the start cell when an episode starts (the start's rule), as in
    training. A peer whose report of the first decision was lost used to count where its
    autopilot said it hovered, and 0.6 m off the start snaps to a neighbouring cell: under the
    fault set on PX4 SIH that changed a first move and the episode flew 30 of the simulator's 43."""
    from mav_sat.onboard.link.base import Scan

    start = (25.0, 25.0)
    none = (np.zeros((0, 2)), np.zeros(0, bool))
    want = policy.act(0, np.array([start] * 4), *none)
    hover = None  # peers' hover points near the start that snap elsewhere and change the decision
    for dx, dy in [(0.6, 0.1), (-0.6, 0.1), (0.1, 0.6), (0.1, -0.6), (0.6, 0.6), (-0.6, -0.6)]:
        phys = {2: (start[0] + dx, start[1] + dy), 3: start, 4: start}
        snapped = np.array([start] + [[round(x), round(y)] for x, y in phys.values()], dtype=float)
        if policy.act(0, snapped, *none) != want:
            hover = phys
            break
    assert hover is not None, "no hover offset changes this decision: the case does not test anything"

    ctl, link = _controller(policy, start="now")
    _at(ctl, link, *start, 10.0, 99.0)
    ctl.phase = Phase.READY
    ctl._on_announcement("EP_START", 0, 100.0)
    for s, (x, y) in hover.items():  # positions heard, no report of the first decision
        ctl.peers.update_position(s, (x, y, 10.0 + 3 * s), 99.9)
    link.state.time_s = 100.0
    link.events = [Scan(100.0, np.zeros((0, 2)))]
    ctl.step()
    assert ctl.stats["steps_flown"] == 1
    dx, dy = policy.scenario.action_deltas_m[want]
    assert ctl.lattice.cell == (start[0] + dx, start[1] + dy)
    # the second decision takes the peers where they are again (their cells may be anywhere)
    assert ctl.peers.state_positions(report_key(0, 2), 100.0) == hover


def test_the_return_reaches_a_home_outside_the_area_in_its_own_layer_and_only_then_lands(policy):
    """Issue 22: the return was fenced, so a home outside the area (here 20 m south of it) was never
    reached and the vehicle landed inside the area through the peers' layers. Now it flies to its
    own home at its layer (agent 2: 14 m), and only there LAND goes out."""
    from mav_sat.onboard.frames import AreaPlacement

    ctl, link = _controller(policy, agent=2)
    ctl.placement = AreaPlacement(ctl.placement.origin, home_area_m=(25.0, -20.0))
    s = link.state
    s.armed, s.landed_state = True, 2
    _at(ctl, link, 30.0, 30.0, 14.0, 50.0)
    t = {"s": 50.0}

    def poll(timeout_s):  # the vehicle is where it was sent; it disarms once told to land
        t["s"] += 0.1
        if "land" in link.commands:
            s.armed, s.landed_state = False, 1
        elif link.sent_global:
            x, y, alt = _sent_area(ctl, link)
            _at(ctl, link, x, y, alt, t["s"])
        return []
    link.poll = poll
    ctl.stop_requested = "SIGTERM"
    ctl.return_and_land()
    sent = [ctl.placement.geodetic_to_area(lat, lon, 0.0)[:2] + (alt,) for lat, lon, alt in link.sent_global]
    assert sent and all(alt == 14.0 for _, _, alt in sent), sent
    assert math.dist(sent[-1][:2], (25.0, -20.0)) < 1e-6, "home outside the area was not the return's target"
    assert link.commands.count("land") == 1 and "rtl" not in link.commands and ctl.phase == Phase.DONE
