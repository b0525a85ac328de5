"""The flight state machine's tick: pump the I/O once, run the same checks in every phase where
the vehicle can be airborne, then the phase's own handler (:data:`HANDLERS`). Nothing in a
tick waits longer than the pump's timeout: a request to the autopilot (connect, parameters,
arm, take-off, offboard, LAND, the emergency's RTL / LAND) is started by a handler and looked
at on later ticks; the pump's poll advances it (``mav_sat.onboard.link.requests``).

One tick (:func:`tick`)::

    pump the links (autopilot, ranging, swarm; team commands)          every phase but CONNECTING
    airborne phases (phase.AIRBORNE):
        link check      heartbeat lost -> HOLD -> FAILSAFE, link back   (controller.reactions)
        mode check      a mode we did not command -> DONE (exit 3)      (controller.modewatch)
    telemetry re-request, own position to the peers                    every connected phase
    airborne phases: a signal -> ON_SIGNAL[phase]                       (below)
    the phase's handler

A signal (SIGTERM / SIGINT) in an airborne phase: TAKING_OFF lands where it is; TO_START,
READY, EPISODE return home (RETURNING); RETURNING lands where it is on a second one; FAILSAFE
ends (the autopilot flies its failsafe); HOLD keeps holding (without a link nothing can be
commanded; the failsafe follows); LANDING lands. Before the vehicle is ours (CONNECTING,
WAIT_GO, WAIT_HANDOVER, ARMING) the handlers end the flight on a signal, nothing armed or
commanded. The fence needs no check of its own: every setpoint of every phase passes it
(``controller.setpoints``).
"""

from __future__ import annotations

import logging
from collections.abc import Callable

from mav_sat.onboard.controller import connect, landing, protocol, reactions
from mav_sat.onboard.controller.context import FlightContext
from mav_sat.onboard.controller.phase import AIRBORNE, Phase
from mav_sat.onboard.link.base import LinkStopped

log = logging.getLogger(__name__)

__all__ = ["HANDLERS", "episode", "ready", "tick", "to_start"]


def _up_and_flying_ours(ctx: FlightContext) -> bool:
    """A signal, the steps reached, or all episodes done: the flight ends (RETURNING / LANDING)."""
    cfg = ctx.cfg
    if ctx.stop_requested or (cfg.steps and ctx.stats["steps_flown"] >= cfg.steps) or (
            ctx.all_done and ctx.phase != Phase.EPISODE):
        landing.begin_return(ctx)
        return True
    return False


def to_start(ctx: FlightContext) -> None:
    """TO_START: fly to the start cell; there, READY (and with ``start = "now"`` the episode)."""
    if _up_and_flying_ours(ctx):
        return
    here = ctx.own_area()
    if here is not None and ctx.at_start(here):
        ctx.transition(Phase.READY, "at the start cell")
        ready(ctx)
        return
    ctx.setpoints.stream(ctx.io.ap_now())


def ready(ctx: FlightContext) -> None:
    """READY: at the start cell; ``start = "now"`` begins the next episode itself."""
    if _up_and_flying_ours(ctx):
        return
    if ctx.cfg.start == "now":
        protocol.start_now(ctx)
    if ctx.phase == Phase.EPISODE:
        episode(ctx)
        return
    ctx.setpoints.stream(ctx.io.ap_now())


def episode(ctx: FlightContext) -> None:
    """EPISODE: decision ``k`` at its time (``controller.protocol``)."""
    if _up_and_flying_ours(ctx):
        return
    protocol.episode_step(ctx)
    ctx.setpoints.stream(ctx.io.ap_now())


def done(ctx: FlightContext) -> None:
    """DONE: nothing to do (the loop ends)."""


#: One handler per phase, each one tick over the context.
HANDLERS: dict[Phase, Callable[[FlightContext], None]] = {
    Phase.CONNECTING: connect.connecting,
    Phase.WAIT_GO: connect.wait_go,
    Phase.ARMING: connect.arming,
    Phase.TAKING_OFF: connect.taking_off,
    Phase.WAIT_HANDOVER: connect.wait_handover,
    Phase.TO_START: to_start,
    Phase.READY: ready,
    Phase.EPISODE: episode,
    Phase.HOLD: reactions.hold,
    Phase.FAILSAFE: reactions.failsafe,
    Phase.RETURNING: landing.returning,
    Phase.LANDING: landing.landing,
    Phase.EMERGENCY: reactions.emergency,
    Phase.DONE: done,
}


def _on_signal(ctx: FlightContext) -> None:
    """The airborne phases' reaction to a signal (module docstring); RETURNING's second signal and
    FAILSAFE's are their handlers'."""
    if not ctx.stop_requested:
        return
    if ctx.phase == Phase.TAKING_OFF:
        log.warning("vehicle %d: %s during take-off: landing where it is", ctx.cfg.sysid, ctx.stop_requested)
        landing.begin_return(ctx, go_home=False)


def tick(ctx: FlightContext, pump: Callable[[float], None], pump_timeout_s: float = 0.01) -> None:
    """One tick of the machine (see the module docstring); ``pump(timeout_s)`` reads every link."""
    if ctx.phase == Phase.DONE:
        return
    try:
        if ctx.phase != Phase.CONNECTING or ctx.data.healthy:
            pump(pump_timeout_s)
        if ctx.phase in AIRBORNE:
            reactions.check_link(ctx)
            if ctx.phase == Phase.DONE or ctx.check_mode():
                return
        if ctx.phase != Phase.CONNECTING:
            ctx.io.check_telemetry(ctx.cfg.sysid)
            protocol.share_position(ctx)
        if ctx.phase in AIRBORNE:
            _on_signal(ctx)
        HANDLERS[ctx.phase](ctx)
    except LinkStopped as exc:  # a link's blocking wait (tools' links) ended by a signal
        if ctx.phase in AIRBORNE or ctx.phase == Phase.EMERGENCY:
            raise
        why = ctx.stop_requested or "stopped"
        where = "while connecting" if ctx.phase == Phase.CONNECTING else "before arming"
        log.warning("vehicle %d: %s %s (%s)", ctx.cfg.sysid, why, where, exc)
        ctx.finish(f"{why} {where}: nothing armed")
