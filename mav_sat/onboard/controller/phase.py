"""The controller's flight state machine as data: its phases, the transitions allowed between
them, and which safety rules hold in which phase.

One phase at a time; every change goes through
:meth:`~mav_sat.onboard.controller.context.FlightContext.transition` (logged, counted,
recorded, checked against :data:`TRANSITIONS`), and each phase has one small handler that runs
once per tick (``controller.machine``). The heartbeat-loss failsafe is part of this machine
(HOLD, FAILSAFE), not a second one: the phase a HOLD interrupted is its ``resume_phase``.

::

    CONNECTING ──healthy, on the ground, no go──▶ WAIT_GO ──go (fly --arm / team command)──▶ ARMING
       │  (on the ground with the go) ──────────────────────────────────────────────────────▲
       ├──airborne, not OFFBOARD/GUIDED──▶ WAIT_HANDOVER ──operator selects OFFBOARD/GUIDED──▶ TO_START
       └──airborne in OFFBOARD/GUIDED (the operator's hand-over)─────────────────────────────▶ TO_START
    ARMING ──armed──▶ TAKING_OFF ──at the layer, offboard──▶ TO_START ──at the start cell──▶ READY
    READY / TO_START ──episode start──▶ EPISODE ──horizon / END──▶ TO_START
    airborne ──heartbeat lost──▶ HOLD ──link back──▶ the phase it interrupted
                                   └──failsafe_delay_s──▶ FAILSAFE ──resumed──▶ WAIT_HANDOVER or TO_START
    TO_START / READY / EPISODE ──signal, steps reached, all done──▶ RETURNING ──home──▶ LANDING ──▶ DONE
    TAKING_OFF ──signal──▶ LANDING (where it is)
    waiting, arming ──signal──▶ DONE (nothing armed, or disarmed on the ground)
    commanding ──an exception──▶ EMERGENCY (RTL / LAND, acknowledged or repeated, bounded) ──▶ DONE

Nothing in a phase waits: a request to the autopilot (connect, parameters, arm, take-off,
offboard, LAND, the emergency's RTL / LAND) is started by one tick and looked at by the
next ones (``mav_sat.onboard.link.requests``); a transition cancels the phase's open request.

Standard library only.
"""

from __future__ import annotations

from enum import Enum

__all__ = ["AIRBORNE", "COMMANDING", "IllegalTransition", "Phase", "TRANSITIONS", "transition_table_markdown"]


class Phase(str, Enum):
    """The controller's phase (the value is the name used in logs and recordings)."""

    CONNECTING = "connecting"  #: link opening, waiting for a healthy vehicle with a home, placing the area
    WAIT_GO = "wait_go"  #: on the ground, connected: waiting for the operator's go (never arms without)
    ARMING = "arming"  #: the pre-flight checks, then arming (asked again while the autopilot refuses)
    TAKING_OFF = "taking_off"  #: climbing to this agent's layer (autopilot take-off mode)
    WAIT_HANDOVER = "wait_handover"  #: airborne in a mode we did not command: waiting for OFFBOARD/GUIDED
    TO_START = "to_start"  #: flying to (or waiting at) the agents' start cell
    READY = "ready"  #: at the start cell: the next announced episode starts from it
    EPISODE = "episode"  #: deciding once per scenario step on the autopilot's clock
    HOLD = "hold"  #: autopilot heartbeat lost: streaming the current position
    FAILSAFE = "failsafe"  #: the autopilot flies its failsafe (RTL or LAND); we only repeat it
    RETURNING = "returning"  #: flying home in this agent's layer
    LANDING = "landing"  #: LAND (or the autopilot's RTL) commanded: waiting for the touchdown
    EMERGENCY = "emergency"  #: an exception while commanding: RTL or LAND, acknowledged or repeated
    DONE = "done"  #: nothing more to command: the loop ends


P = Phase
#: The transitions allowed: ``TRANSITIONS[a]`` holds every phase ``a`` may change to (a
#: change to the same phase is no change). Anything else is a bug and raises.
TRANSITIONS: dict[Phase, frozenset[Phase]] = {
    P.CONNECTING: frozenset({P.WAIT_GO, P.ARMING, P.WAIT_HANDOVER, P.TO_START, P.DONE}),
    P.WAIT_GO: frozenset({P.ARMING, P.WAIT_HANDOVER, P.TO_START, P.DONE}),
    P.ARMING: frozenset({P.TAKING_OFF, P.EMERGENCY, P.DONE}),
    P.TAKING_OFF: frozenset({P.TO_START, P.HOLD, P.LANDING, P.EMERGENCY, P.DONE}),
    P.WAIT_HANDOVER: frozenset({P.TO_START, P.DONE}),
    P.TO_START: frozenset({P.READY, P.EPISODE, P.HOLD, P.RETURNING, P.LANDING, P.EMERGENCY, P.DONE}),
    P.READY: frozenset({P.EPISODE, P.HOLD, P.RETURNING, P.LANDING, P.EMERGENCY, P.DONE}),
    P.EPISODE: frozenset({P.TO_START, P.HOLD, P.RETURNING, P.LANDING, P.EMERGENCY, P.DONE}),
    P.HOLD: frozenset({P.TAKING_OFF, P.TO_START, P.EPISODE, P.RETURNING, P.FAILSAFE, P.EMERGENCY, P.DONE}),
    P.FAILSAFE: frozenset({P.WAIT_HANDOVER, P.TO_START, P.EMERGENCY, P.DONE}),
    P.RETURNING: frozenset({P.LANDING, P.HOLD, P.EMERGENCY, P.DONE}),
    P.LANDING: frozenset({P.EMERGENCY, P.DONE}),
    P.EMERGENCY: frozenset({P.DONE}),
    P.DONE: frozenset(),
}

#: Phases in which the vehicle can be airborne under this controller: every tick runs the same
#: checks in each (heartbeat loss, an uncommanded mode change, a signal) before the handler.
#: WAIT_HANDOVER is not one: the vehicle flies, but not under us (a pilot's or the autopilot's
#: mode), so nothing is commanded there whatever happens; its handler watches for the hand-over.
AIRBORNE = frozenset({P.TAKING_OFF, P.TO_START, P.READY, P.EPISODE, P.HOLD, P.FAILSAFE, P.RETURNING, P.LANDING})
#: Phases in which the controller commands the vehicle: an exception ends with RTL or LAND.
COMMANDING = AIRBORNE | {P.ARMING}


class IllegalTransition(RuntimeError):
    """A change the table does not allow (a bug in a handler)."""


def check_transition(old: Phase, new: Phase) -> None:
    """Raise :class:`IllegalTransition` unless ``old -> new`` is in :data:`TRANSITIONS`."""
    if new not in TRANSITIONS[old]:
        allowed = ", ".join(sorted(p.name for p in TRANSITIONS[old])) or "nothing (terminal)"
        raise IllegalTransition(f"phase {old.name} -> {new.name} is not in the transition table "
                                f"(allowed: {allowed})")


def transition_table_markdown() -> str:
    """The transition table as a markdown table (docs/deploy.md holds this text; a test checks it)."""
    rows = ["| phase | may change to | what it does |", "|---|---|---|"]
    for p in Phase:
        to = ", ".join(q.name for q in Phase if q in TRANSITIONS[p]) or "(terminal)"
        doc = {
            P.CONNECTING: ("open the link, the first HEARTBEAT, a healthy vehicle with a home, place the area, "
                           "open the swarm"),
            P.WAIT_GO: "on the ground: the pre-flight checks, \"waiting for the go\"; never arms",
            P.ARMING: ("the pre-flight checks again, then arm (asked again while the autopilot refuses), "
                       "take-off requested"),
            P.TAKING_OFF: "the autopilot's take-off to this agent's layer; then OFFBOARD / GUIDED requested",
            P.WAIT_HANDOVER: ("armed in a mode not ours (airborne or on the ground): nothing commanded; "
                              "airborne, a hold setpoint streams"),
            P.TO_START: "fly to the start cell",
            P.READY: "at the start cell: the next episode starts from it",
            P.EPISODE: "one decision per step on the autopilot's clock",
            P.HOLD: "heartbeat lost: hold the current position",
            P.FAILSAFE: "RTL or LAND commanded, repeated until the HEARTBEAT shows it",
            P.RETURNING: "fly home in this agent's layer",
            P.LANDING: "LAND (or RTL) requested, acknowledged or asked again; wait for the touchdown and disarm",
            P.EMERGENCY: "an exception while commanding: RTL or LAND requested until acknowledged or seen, 5 s at most",
            P.DONE: "nothing more is commanded; the controller exits",
        }[p]
        airborne = " (airborne checks)" if p in AIRBORNE else ""
        rows.append(f"| {p.name}{airborne} | {to} | {doc} |")
    return "\n".join(rows) + "\n"
