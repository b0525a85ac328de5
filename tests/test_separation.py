"""Horizontal separation of the team (issue 22): the start slots, the guard's closed forms, the
guard on the points two agents fly, and the setpoints shared over a real swarm link (pymavlink
both ends, UDP on loopback). The fake mission's truth is checked in tests/test_demo.py."""

from __future__ import annotations

import itertools
import math
import time
from collections import Counter

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from mav_sat.onboard.controller.deconflict import Deconflict
from mav_sat.onboard.controller.protocol import too_close
from mav_sat.onboard.controller.separation import (
    DETOUR_SPACE_M,
    HYSTERESIS_M,
    SLOT_CLEARANCE_M,
    PeerPlan,
    Separation,
    closest_approach_m,
    slot_offset_m,
)
from mav_sat.onboard.frames import AreaPlacement, GeodeticOrigin
from mav_sat.onboard.geofence import Geofence
from mav_sat.onboard.link.pymavlink_link import PymavlinkLink
from mav_sat.onboard.swarm import PeerTable, SwarmLink
from mav_sat.sitl.testing import free_udp_port

FENCE = Geofence(50.0, 50.0, 2.0, 30.0, 2.0)
SEP = 1.5


def _guard(agent: int, sep: float = SEP) -> Separation:
    return Separation(agent, sep, FENCE, 10.0 + 2.0 * agent)


@pytest.mark.parametrize("n", range(1, 9))
def test_start_slots_are_the_separation_apart_and_inside_the_fence(n):
    slots = [np.add((25.0, 25.0), slot_offset_m(k, n, SEP)) for k in range(n)]
    for a, b in itertools.combinations(slots, 2):
        assert math.dist(a, b) >= SEP + SLOT_CLEARANCE_M - 1e-9
    assert np.mean(slots, axis=0) == pytest.approx((25.0, 25.0))  # centred on the start cell
    assert all(FENCE.contains(x, y, 10.0) for x, y in slots)
    if n == 1:
        assert slot_offset_m(0, 1, SEP) == (0.0, 0.0)
    assert slot_offset_m(3, 4, 0.0) == (0.0, 0.0)  # 0 turns it off


@given(pts=st.lists(st.floats(-20, 20), min_size=8, max_size=8))
def test_closest_approach_is_the_minimum_over_the_sampled_motions(pts):
    a0, a1, b0, b1 = (pts[0], pts[1]), (pts[2], pts[3]), (pts[4], pts[5]), (pts[6], pts[7])
    t = np.linspace(0.0, 1.0, 2001)[:, None]
    a = np.asarray(a0) + t * (np.subtract(a1, a0))
    b = np.asarray(b0) + t * (np.subtract(b1, b0))
    sampled = float(np.min(np.hypot(*(a - b).T)))
    got = closest_approach_m(a0, a1, b0, b1)
    assert got <= sampled + 1e-9
    assert got >= sampled - 0.05  # the sampling's resolution over this range of motions


def test_the_3d_peer_rule_never_fires_between_layers_but_the_guard_does():
    """The bug of issue 22: two vehicles stacked in their layers (2 m apart) over one cell are
    never "too close" for the 3-D 1.5 m rule; the horizontal guard moves the second one."""
    assert not too_close([(30.0, 30.0, 10.0)], (30.0, 30.0, 12.0), 1.5)
    r = _guard(1).resolve((30.0, 30.0), (30.0, 30.0), {0: PeerPlan((30.0, 30.0), (30.0, 30.0))})
    assert r.deflected and r.resolved and math.dist(r.point, (30.0, 30.0)) >= SEP - 1e-6


def test_two_agents_choosing_the_same_cell_fly_points_the_separation_apart():
    """Agents 0 and 1 both chose cell (30, 31), from cells 3 m apart: agent 0 has the right of
    way and flies the cell; agent 1, which has agent 0's shared setpoint, flies the nearest
    clear point, exactly the separation away, and says it deflected."""
    g0, g1 = _guard(0), _guard(1)
    r0 = g0.resolve((30.0, 31.0), (27.0, 31.0), {1: PeerPlan((33.0, 31.0), None)})
    assert r0.point == (30.0, 31.0) and not r0.deflected  # agent 0 never yields
    r1 = g1.resolve((30.0, 31.0), (33.0, 31.0), {0: PeerPlan((27.0, 31.0), r0.point)})
    assert r1.deflected and r1.resolved
    assert math.dist(r1.point, r0.point) >= SEP - 1e-6
    # next to it: clear by the hysteresis, on the detour's ring round agent 0's way
    assert SEP + HYSTERESIS_M <= math.dist(r1.point, (30.0, 31.0)) <= SEP + HYSTERESIS_M + DETOUR_SPACE_M + 1e-6
    assert g1.clear_of(r1.point, (33.0, 31.0), PeerPlan((27.0, 31.0), r0.point))


def test_crossing_paths_are_deflected_even_when_the_ends_are_apart():
    """Agent 0 flies (20, 30) -> (26, 30), agent 1 (26, 30.5) -> (20, 30.5): the ends are 6 m
    apart, the paths meet half-way 0.5 m apart. Agent 1's point keeps the paths apart."""
    peer = PeerPlan((20.0, 30.0), (26.0, 30.0))
    assert closest_approach_m((26.0, 30.5), (20.0, 30.5), peer.position, peer.setpoint) < SEP
    r = _guard(1).resolve((20.0, 30.5), (26.0, 30.5), {0: peer})
    assert r.deflected and r.resolved
    assert closest_approach_m((26.0, 30.5), r.point, peer.position, peer.setpoint) >= SEP - 1e-6


def test_a_deflection_in_a_corner_stays_inside_the_fence():
    corner = (2.0, 2.0)  # the fence's corner (margin 2 m)
    r = _guard(2).resolve(corner, corner, {0: PeerPlan(corner, corner), 1: PeerPlan((3.0, 2.0), (3.0, 2.0))})
    assert r.resolved and FENCE.contains(*r.point, 14.0)
    assert min(math.dist(r.point, corner), math.dist(r.point, (3.0, 2.0))) >= SEP - 1e-6


def test_a_deflected_point_that_stays_clear_is_kept():
    g = _guard(1)
    peer = {0: PeerPlan((30.0, 30.0), (30.0, 30.0))}
    first = g.resolve((30.0, 30.0), (30.0, 30.0), peer).point
    # a new position report, a little off (less than the hysteresis), while the vehicle is on its
    # way there: it keeps going where it was going
    peer_moved = {0: PeerPlan((29.85, 30.05), (29.85, 30.05))}
    half_way = ((30.0 + first[0]) / 2, (30.0 + first[1]) / 2)
    assert g.resolve((30.0, 30.0), half_way, peer_moved).point == first


def test_the_guard_yields_only_to_lower_indices_and_is_off_at_zero():
    peers = {2: PeerPlan((30.0, 30.0), (30.0, 30.0))}
    assert not _guard(1).resolve((30.0, 30.0), (30.0, 30.0), peers).deflected  # agent 2 yields to 1
    assert not _guard(3, 0.0).resolve((30.0, 30.0), (30.0, 30.0), peers).deflected
    with pytest.raises(ValueError, match="finite number >= 0"):
        Separation(1, -1.0, FENCE, 10.0)


def test_setpoints_shared_over_a_real_swarm_link_deflect_the_lower_priority_vehicle():
    """Two companions' swarm links (pymavlink, UDP on loopback): agent 0's guard shares the point
    it flies; agent 1's peer table gets it as a setpoint (not as a lattice cell), and agent 1's
    guard, planning the same cell, flies a point the separation away."""
    placement = AreaPlacement(GeodeticOrigin(47.397742, 8.545594, 488.0))
    p0, p1 = free_udp_port(), free_udp_port()
    t0, t1 = PeerTable(1, 2), PeerTable(2, 2)
    s0 = SwarmLink(f"udpout:127.0.0.1:{p1}", 1, t0, placement)
    s1 = SwarmLink(f"udpin:127.0.0.1:{p1}", 2, t1, placement)
    link0 = PymavlinkLink(f"udpin:127.0.0.1:{p0}", sysid=1)  # not connected: only its state is read
    link1 = PymavlinkLink(f"udpin:127.0.0.1:{free_udp_port()}", sysid=2)
    try:
        for link in (link0, link1):
            link.state.time_s = 50.0
        stats0, stats1 = Counter(), Counter()
        d0 = Deconflict(_guard(0), t0, lambda: (29.0, 30.0, 10.0), lambda: s0, link0, stats0)
        d1 = Deconflict(_guard(1), t1, lambda: (31.0, 30.0, 12.0), lambda: s1, link1, stats1)
        assert d0(30.0, 30.0, 10.0) == (30.0, 30.0)
        lat, lon, _ = placement.area_to_geodetic(29.0, 30.0, 0.0)
        s0.send_position(float(lat), float(lon), 498.0, 10.0, (0.0, 0.0, 0.0), 50_000, 0.0)
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline and not (t1.peers[1].setpoint and t1.peers[1].pos_area):
            s1.poll(50.0, 0.05)
        assert t1.peers[1].setpoint == pytest.approx((30.0, 30.0), abs=0.02)
        assert t1.peers[1].pending_cell is None  # a setpoint, not a lattice cell
        point = d1(30.0, 30.0, 12.0)
        assert math.dist(point, (30.0, 30.0)) >= SEP  # the hysteresis covers the geodetic round trip's cm
        assert stats1["separation_deflections"] == 1 and stats0["separation_deflections"] == 0
        assert d1.deflected_at_s == 50.0 and d0.deflected_at_s == -math.inf  # the lattice keeps d1's cell
        assert d1.summary()["min_peer_horizontal_m"] == pytest.approx(2.0, abs=0.02)
    finally:
        for c in (s0, s1, link0, link1):
            c.close()


def test_four_vehicles_flying_back_to_their_slots_all_arrive_and_keep_the_separation():
    """Closed loop on point masses (3 m/s, the guard at 10 Hz, each guard seeing the others'
    positions and points at once): from random points around the start cell every vehicle
    reaches its own slot (none stops beside a peer that stands in its way) and, once the
    starting conflicts are resolved (2 s), no two come closer than the separation."""
    n, dt = 4, 0.1
    rng = np.random.default_rng(7)
    slots = [tuple(np.add((25.0, 25.0), slot_offset_m(k, n, SEP))) for k in range(n)]
    for _ in range(4):
        pos = rng.uniform(18.0, 32.0, (n, 2))
        guards = [_guard(k) for k in range(n)]
        sp = [tuple(p) for p in pos]
        closest = math.inf
        for it in range(400):
            for k in range(n):
                peers = {j: PeerPlan(tuple(pos[j]), sp[j]) for j in range(n) if j != k}
                sp[k] = guards[k].resolve(slots[k], tuple(pos[k]), peers).point
            for k in range(n):
                d = np.subtract(sp[k], pos[k])
                dist = float(np.hypot(*d))
                if dist > 0:
                    pos[k] = pos[k] + d / dist * min(dist, 3.0 * dt)
            if it >= 20:
                closest = min(closest, min(math.dist(pos[a], pos[b]) for a, b in itertools.combinations(range(n), 2)))
        assert all(math.dist(pos[k], slots[k]) < 1e-6 for k in range(n)), pos
        assert closest >= SEP - 1e-6
