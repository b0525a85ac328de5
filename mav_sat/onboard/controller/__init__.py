"""The onboard controller: what each pursuer's companion computer runs (``mav-sat fly``).

* ``config``: :class:`ControllerConfig`, every setting documented once (TOML + CLI);
* ``lattice``: the controller's own lattice cell (late / short arrivals, resnaps);
* ``failsafe``: the rules of the heartbeat-loss failsafe (when lost, how long the hold);
* ``decision``: features -> policy greedy legal action -> lattice setpoint -> geofence;
* ``loop``: :class:`FlightController`, which ticks the flight state machine: ``phase`` (the
  :class:`~mav_sat.onboard.controller.phase.Phase` enum and the table of allowed transitions),
  ``context`` (what the handlers work on, and the one ``transition()``), ``machine`` (one tick:
  pump, the airborne checks, the phase's handler), and the handlers' modules: ``connect``
  (connecting, the go, arming, take-off, the hand-over), ``reactions`` (the link check, HOLD,
  FAILSAFE), ``landing`` (return and landing), ``protocol`` (announcements, scans, decisions);
  with ``pump`` (the I/O pump), ``setpoints`` (the fenced, streamed setpoint) and ``episode``
  (the episode clock ``t_k = t0 + (k - 1) dt_s``).

Runs from the core install (numpy, pymavlink, filterpy, scipy); mavsdk only if chosen.
"""

from mav_sat.onboard.controller.config import ControllerConfig, load_toml
from mav_sat.onboard.controller.decision import Decision, DecisionMaker
from mav_sat.onboard.controller.failsafe import Failsafe
from mav_sat.onboard.controller.lattice import LatticeCell, snap
from mav_sat.onboard.controller.loop import FlightController, placement_for_home

__all__ = ["ControllerConfig", "Decision", "DecisionMaker", "Failsafe", "FlightController", "LatticeCell",
           "load_toml", "placement_for_home", "snap"]
