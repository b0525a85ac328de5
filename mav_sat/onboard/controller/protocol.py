"""The decision protocol: episodes begin and end on the team's start command, and decision
``k`` is taken at ``t_k`` (:func:`mav_sat.onboard.controller.episode.decision_time_s`) on the
autopilot's clock, once its inputs are in or their waits ran out.

* The team command (:mod:`mav_sat.onboard.start`, from a ground station over the swarm link)
  says "episode ``e`` starts at UNIX time ``t``"; the start is mapped onto this autopilot's
  clock through SYSTEM_TIME (``VehicleState.unix_to_boot_s``), or, while the autopilot has no
  UNIX time yet, through a TIMESYNC round trip with this computer's clock, or lacking both,
  this computer's clock at the latest autopilot message (logged). It
  then acts as ``EP_START e t0`` below; END ``e`` as ``EP_END e``. With ``start = "now"`` (a
  lone vehicle) the controller starts an episode itself each time it is at the start cell.

* ``EP_START e t0`` (autopilot time of the start, s) starts episode ``e`` unless it was
  flown, is over, or the controller is not at (or heading for) the start; announced before
  its start, the episode begins from the start cell (the world schedules it only once every
  vehicle is there), announced after it the controller rejoins at the step under way from
  the nearest lattice point of where it is.
* ``EP_END e`` ends episode ``e``; ``EP_END -1``: all episodes done.
* At ``t_k``: wait (at most ``scan_wait_s``) for the ranging scan of that time, send the own
  detections to the swarm once, wait for every reporting peer's reports of decision ``k`` until
  ``report_wait_s`` after ``t_k`` and ``report_wait_wall_s`` of wall time have both passed (a
  peer whose last report was later than both is not waited for), then
  decide (:class:`~mav_sat.onboard.controller.decision.DecisionMaker`), send the setpoint at
  once, and only then record and refine the own tracks with the peers' points.
* After decision ``horizon_steps``, the episode ends at ``t0 + horizon_steps * dt_s``.
"""

from __future__ import annotations

import logging
import math
import time
from typing import TYPE_CHECKING, Any

import numpy as np

from mav_sat.onboard.controller.episode import EpisodeClock
from mav_sat.onboard.controller.phase import Phase
from mav_sat.onboard.link.base import Scan
from mav_sat.onboard.start import ALL_DONE, START, TeamCommand
from mav_sat.onboard.swarm import PeerTable, merge_points, report_key
from mav_sat.onboard.tracker import Tracker

if TYPE_CHECKING:
    from mav_sat.onboard.controller.context import FlightContext

log = logging.getLogger(__name__)

__all__ = ["PEER_POINT_COV", "detected_tracks", "episode_step", "on_announcement", "on_scan", "on_team_command",
           "share_position", "slow_peers", "start_now"]

#: Covariance (m^2) given to a peer's reported target position when fused into the tracker.
PEER_POINT_COV = np.diag([0.25, 0.25])
#: A scan older than this before a decision's time detects nothing (s).
SCAN_MAX_AGE_S = 0.25
#: Own position on the swarm link at most this often (autopilot s).
SHARE_PERIOD_S = 0.2
#: The per-decision times put in the recording (one scalar series each, under the agent's decisions).
TIMING_RECORDED = ("start_late_s", "scan_wait_s", "peer_wait_s", "late_s", "compute_ms")
#: A vehicle the separation guard deflected within this many decision steps keeps its lattice
#: cell at a decision however far it is (no resnap: it is on a detour round a peer).
DETOUR_KEEPS_CELL_STEPS = 2.0
#: ``start = "now"``: the episode starts this long after the vehicle is at the start cell (s).
START_NOW_DELAY_S = 0.0

Detection = tuple[int, float, float, float, float]  # (track_id, x_m, y_m, vx_m_s, vy_m_s), area frame
#: Phases in which a START is kept for later (acted on once the vehicle is up): not yet flying ours.
_NOT_UP = (Phase.CONNECTING, Phase.WAIT_GO, Phase.WAIT_HANDOVER, Phase.ARMING, Phase.TAKING_OFF)


# -- inputs ----------------------------------------------------------------------------------
def on_scan(ctl: FlightContext, scan: Scan) -> None:
    """A ranging scan: into the tracker, during an episode, with the scan's own time and the
    vehicle's position at that time (the pose history; the latest position if none), and the
    full decode (observed and garbled sectors) so only observed sectors count as misses."""
    if not ctl.use_ranging:
        return
    ctl.stats["scans"] += 1
    if ctl.phase != Phase.EPISODE or ctl.placement is None:
        return
    if scan.pose is not None:
        here: tuple[float, float, float] | None = ctl.setpoints.pose_area(scan.pose[0], scan.pose[1], scan.pose[2])
    else:
        here = ctl.own_area()
        ctl.stats["scans_without_pose"] += 1
    if here is None:
        return
    try:
        ctl.tracker.step(scan.time_s, here[:2], scan.decoded if scan.decoded is not None else scan.returns)
    except ValueError as exc:  # clock went backwards (reboot): start over
        log.warning("tracker reset: %s", exc)
        ctl.tracker.reset()
        ctl.stats["tracker_resets"] += 1
        return
    ctl.last_scan_s = scan.time_s


def on_announcement(ctl: FlightContext, name: str, value: int, time_s: float) -> None:
    """The world's ``EP_START`` / ``EP_END`` (``time_s``: autopilot time of the start, s)."""
    clock = ctl.clock
    if name == "EP_END":
        if value == -1:
            ctl.all_done = True
        elif value == clock.episode and ctl.phase == Phase.EPISODE:
            end_episode(ctl)
        return
    if name != "EP_START" or value in clock.finished or value < 0:
        return
    if ctl.phase == Phase.EPISODE and value == clock.episode:
        return
    if ctl.phase not in (Phase.READY, Phase.TO_START, Phase.EPISODE):
        return
    now = ctl.io.ap_now()
    if clock.is_past(time_s, now):
        return  # an old announcement
    was_ready = ctl.phase == Phase.READY
    clock.begin(value, time_s, now)
    ctl.transition(Phase.EPISODE, f"episode {value} starts at {time_s:.1f} s")
    ctl.tracker.reset()
    ctl.peers.forget_reports()
    ctl.last_scan_s = -math.inf
    here = ctl.own_area()
    # Announced before its start, an episode is scheduled only once every vehicle is at the
    # start cell (the world's readiness rule): our own, slightly older, position may lag.
    if was_ready or here is None or now < time_s:
        ctl.lattice.reset(ctl.start)
    else:
        ctl.lattice.reset((here[0], here[1]))
        ctl.stats["rejoins"] += 1
    log.info("episode %d: start at %.3f s, first decision k=%d", value, time_s, clock.k_next)
    if ctl.recorder is not None:
        ctl.recorder.log_event("episode", f"episode {value} starts at {time_s:.1f} s, first decision "
                               f"k={clock.k_next}", t_s=time_s, agent_id=ctl.cfg.agent, level="INFO")


def on_team_command(ctl: FlightContext, cmd: TeamCommand) -> None:
    """The ground station's team command: START on this autopilot's clock, or END. Waiting for
    the go (phase WAIT_GO), a START's arm order is the go; the START itself is kept and acted on
    once the vehicle is up (``connect.replay_pending_start``)."""
    if ctl.phase in _NOT_UP:
        if cmd.kind == START:
            ctl.pending_start = cmd
            if cmd.arm and ctl.phase == Phase.WAIT_GO and not ctl.go_by:
                ctl.go_by = "team command"
                log.info("vehicle %d: the arm order of a team command (from %d/%d, episode %d)", ctl.cfg.sysid,
                         cmd.sender[0], cmd.sender[1], cmd.episode)
        elif cmd.episode == ALL_DONE:
            ctl.pending_start = None
        return
    if cmd.kind != START:
        on_announcement(ctl, "EP_END", cmd.episode if cmd.episode != ALL_DONE else -1, ctl.io.ap_now())
        return
    s = ctl.link.state
    t0 = s.unix_to_boot_s(cmd.start_unix_s)
    if t0 is None:  # no UNIX time from the autopilot yet: this computer's clock stands in
        now = ctl.io.ap_now()
        if not math.isfinite(now):
            return
        t0 = cmd.start_unix_s - (time.time() - now)
        if not ctl.stats["start_mapped_by_local_clock"]:
            log.warning("vehicle %d: the autopilot sends no UNIX time (SYSTEM_TIME) yet: episode start "
                        "mapped with this computer's clock", ctl.cfg.sysid)
        ctl.stats["start_mapped_by_local_clock"] += 1
    if cmd.n_decisions and cmd.n_decisions != ctl.sc.horizon_steps and not ctl.stats["team_horizon_mismatch"]:
        log.warning("vehicle %d: team command says %d decisions, the policy's episodes have %d",
                    ctl.cfg.sysid, cmd.n_decisions, ctl.sc.horizon_steps)
        ctl.stats["team_horizon_mismatch"] += 1
    on_announcement(ctl, "EP_START", cmd.episode, t0)


def start_now(ctl: FlightContext) -> None:
    """``start = "now"``: at the start cell, begin the next episode on this autopilot's clock."""
    e = max(ctl.clock.finished, default=-1) + 1
    on_announcement(ctl, "EP_START", e, ctl.io.ap_now() + START_NOW_DELAY_S)


def share_position(ctl: FlightContext) -> None:
    """Own position (GLOBAL_POSITION_INT) on the swarm link for the peers, every SHARE_PERIOD_S:
    nothing else on a real mesh tells them where we are."""
    s = ctl.link.state
    if ctl.swarm is None or s.geodetic is None or s.geodetic_time_s is None:
        return
    if s.geodetic_time_s - ctl.shared_at_s < SHARE_PERIOD_S and s.geodetic_time_s >= ctl.shared_at_s:
        return
    ctl.shared_at_s = s.geodetic_time_s
    lat, lon, amsl, rel = s.geodetic
    ctl.swarm.send_position(lat, lon, amsl, rel, s.vel_ned, int(round(s.geodetic_time_s * 1000)), s.yaw_rad)


def end_episode(ctl: FlightContext) -> None:
    """The episode is over: count it, head back to the start cell."""
    episode = ctl.clock.finish()
    if episode is not None:
        ctl.episodes_flown.append(episode)
    ctl.transition(Phase.TO_START, f"episode {episode} over")
    ctl.setpoints.set(*ctl.slot)


# -- decisions -------------------------------------------------------------------------------
def episode_step(ctl: FlightContext) -> None:
    """Take decision ``k_next`` if its time has come and its inputs are in (or waited for)."""
    clock, cfg = ctl.clock, ctl.cfg
    now = ctl.io.ap_now()
    if clock.all_decided():
        if now >= clock.end_s():
            end_episode(ctl)
        return
    t_dec = clock.decision_time_s()
    if now < t_dec:
        return
    key = report_key(clock.episode or 0, clock.k_next)
    clock.times.looked(key, t_dec, now)
    wall = time.monotonic()
    looked_wall = clock.looked_wall(key, wall)
    if not clock.reported:
        scan_in = not ctl.use_ranging or ctl.last_scan_s >= t_dec - 1e-6
        if not scan_in and now < t_dec + cfg.scan_wait_s:
            return
        if not scan_in:
            ctl.stats["scan_waits_timed_out"] += 1
        clock.times.scan_done(key, now)
        ctl.own_detected = detected_tracks(ctl.tracker, ctl.use_ranging and ctl.last_scan_s >= t_dec - SCAN_MAX_AGE_S,
                                           cfg.detect_tentative)
        if ctl.swarm is not None:  # with our lattice cell: the peers' policies take it as our position
            cell = ctl.lattice.cell
            ctl.swarm.send_reports(ctl.own_detected, key, int(round(t_dec * 1000)),
                                   None if cell is None else (cell[0], cell[1], cfg.flight_altitude_m),
                                   copies=cfg.report_copies)
        clock.reported = True
    if ctl.swarm is not None and not ctl.peers.reports_complete(
            key, now, slow_peers(ctl.peers, clock, cfg.report_wait_s, cfg.report_wait_wall_s)):
        if now < t_dec + cfg.report_wait_s or wall - looked_wall < cfg.report_wait_wall_s:
            return
        ctl.stats["report_waits_timed_out"] += 1
        log.debug("k=%d: reports missing from %s", clock.k_next,
                  sorted(s for s in ctl.peers.reporting_peers(now) if key not in ctl.peers.peers[s].reports))
    decide(ctl, key, now)


def slow_peers(peers: PeerTable, clock: EpisodeClock, report_wait_s: float,
               report_wait_wall_s: float = 0.0) -> set[int]:
    """Peers whose last report came later than a decision may wait: more than ``report_wait_s``
    of autopilot time after its decision time and more than ``report_wait_wall_s`` of wall time
    after this controller began to wait for it (a slow or delayed link; a report that came
    before this controller looked at its decision was on time). Waiting for them would only
    make every decision late, so their previous report stands in at once."""
    slow = set()
    for s, p in peers.peers.items():
        if p.report_key is None or p.report_time_s is None or p.report_key // 1000 != clock.episode:
            continue
        if p.report_time_s - clock.decision_time_s(p.report_key % 1000) <= report_wait_s:
            continue
        looked = clock.looked_wall_s.get(p.report_key)
        if report_wait_wall_s > 0.0 and (looked is None or p.report_wall_s is None
                                         or p.report_wall_s - looked <= report_wait_wall_s):
            continue
        slow.add(s)
    return slow


def detected_tracks(tracker: Tracker, scan_recent: bool, detect_tentative: bool) -> list[Detection]:
    """Own confirmed (and, with ``detect_tentative``, tentative) tracks with a return in the
    latest scan, if that scan is recent (``scan_recent``); area frame, m and m/s."""
    if not scan_recent:
        return []
    out = []
    for t in tracker.tracks:
        if t.detected and (t.confirmed or detect_tentative):
            out.append((t.id, float(t.x[0]), float(t.x[2]), float(t.x[1]), float(t.x[3])))
    return out


def decide(ctl: FlightContext, key: int, now: float) -> None:
    """Decision ``k_next`` now (autopilot time ``now``, s), with the peers' reports of ``key``."""
    clock = ctl.clock
    t0 = time.perf_counter()
    peer_raw, n_stale = ctl.peers.reports(key)
    ctl.stats["stale_peer_reports"] += n_stale
    # peers report the same targets: merge first (one fused point per target)
    peer_pts = [tuple(p) for p in merge_points(peer_raw, ctl.cfg.merge_radius_m)]
    own_pts = [(x, y) for _, x, y, _, _ in ctl.own_detected]
    targets = ctl.decider.known_targets(own_pts, peer_pts)
    here = ctl.own_area()
    actual = None if here is None else (here[0], here[1])
    if actual is not None and ctl.lattice.cell is not None:
        # a cell within the fence margin was flown at its target, margin_m inside: measure
        # from there, and compare with the cell as if the vehicle were on it
        tx, ty = ctl.decider.target_of(ctl.lattice.cell)
        if clock.k_next > 1:  # how far the vehicle (as the autopilot reports it) is from where it was sent
            ctl.arrival_errors_m.append(math.hypot(actual[0] - tx, actual[1] - ty))
        actual = (actual[0] + ctl.lattice.cell[0] - tx, actual[1] + ctl.lattice.cell[1] - ty)
    # a vehicle the separation guard flew off its plan since the previous decision is on a
    # detour round a peer: it keeps its commanded cell, however far it is (lattice.py)
    dec = ctl.deconflict
    on_detour = dec is not None and now - dec.deflected_at_s <= DETOUR_KEEPS_CELL_STEPS * clock.dt_s
    cell = ctl.lattice.at_decision(actual, resnap=not on_detour)
    peers = list(ctl.peers.fresh_positions(now).values())  # where they are: for the separation
    # where the policy's state puts them: the cells they sent for this decision (on real firmware
    # a vehicle is about one decision behind its cell and never exactly on it; a peer 0.2 m off a
    # shared row or column falls in another quadrant of the state than in training). At the
    # first decision a peer whose cell did not come (lost, late) is on the start cell, where the
    # episode's start had every vehicle: hovering 0.6 m off it, it would snap to a neighbour.
    first = ctl.start if clock.k_next == 1 else None
    peers_xy = list(ctl.peers.state_positions(key, now, first).values())
    d = ctl.decider.decide(cell, peers_xy, targets, step=clock.k_next - 1)  # decision k sees step k - 1
    sp = d.setpoint
    # the policy's new cell (boundary cells are legal) unless the decision fell back
    new_cell = d.cell if ctl.decider.in_area(d.cell) else (sp.x_m, sp.y_m)
    if too_close(peers, (sp.x_m, sp.y_m, sp.altitude_m), ctl.cfg.min_peer_distance_m):
        sp = ctl.decider.fence_point(*cell)  # stay: the new cell is too close to a peer
        new_cell = cell
        ctl.stats["peer_distance_holds"] += 1
    ctl.lattice.command(new_cell)
    ctl.setpoints.put(sp)
    ctl.latencies_s.append(time.perf_counter() - t0)
    times = clock.times.decided(key, clock.decision_time_s(), now, ctl.latencies_s[-1])
    if ctl.recorder is not None:  # after the setpoint went out: logging never delays it
        log_decision(ctl, d, cell, times)
    # the peers' points also refine our own tracks: after the setpoint, off the critical path
    if peer_pts and ctl.use_ranging and ctl.tracker.time_s is not None:
        try:
            ctl.tracker.update_points(ctl.tracker.time_s, peer_pts, PEER_POINT_COV, initiate=False)
        except ValueError:
            pass
    lag_s = now - clock.decision_time_s()
    ctl.stats["steps_flown"] += 1
    ctl.stats["decision_lag_ms_sum"] += int(round(lag_s * 1000))
    log.debug("lag %.3f ep %s k=%d at %.3f: cell %s action %d -> %s, known %d, peers %d",
              lag_s, clock.episode, clock.k_next, now, cell, d.action, d.cell, d.n_known, d.n_peers)
    clock.advance()


def too_close(peers: list[tuple[float, float, float]], point: tuple[float, float, float], min_m: float) -> bool:
    """Some peer (area frame, altitude above its home, m) is within ``min_m`` of ``point`` (3-D)."""
    return any(math.dist(p, point) < min_m for p in peers)


def log_decision(ctl: FlightContext, d: Any, cell: Any, times: dict[str, Any] | None = None) -> None:
    """Recording hook: what this controller believed and chose at decision ``k_next``, and
    how late it was (``times``: its row of :class:`~mav_sat.onboard.controller.timing.DecisionTimes`)."""
    from mav_sat.viz import global_step

    sc, k = ctl.sc, ctl.clock.k_next
    events = []
    if d.setpoint.clamped:
        events.append(("geofence", f"setpoint clamped to ({d.setpoint.x_m:.1f}, {d.setpoint.y_m:.1f})"))
    ctl.recorder.log_decision(
        ctl.cfg.agent, ctl.clock.decision_time_s(k),
        global_step(ctl.clock.episode or 0, k - 1, sc.horizon_steps), cell,
        sc.action_names[d.action], ctl.policy.q_values(ctl.cfg.agent, d.features), ctl.setpoints.setpoint,
        tracks=[(t.id, t.pos_area, t.pos_cov) for t in ctl.tracker.confirmed_tracks],
        events=events, action_index=d.action, k=k)
    if times is not None:
        ctl.recorder.log_decision_timing(ctl.cfg.agent, {n: times[n] for n in TIMING_RECORDED})
