"""The onboard controller: what each pursuer's companion computer runs (``mav-sat fly``).

* ``config``: :class:`ControllerConfig`, every setting documented once (TOML + CLI);
* ``lattice``: the controller's own lattice cell (late / short arrivals, resnaps);
* ``failsafe``: the heartbeat-loss state machine (hold, RTL/LAND, recovery);
* ``decision``: features -> policy greedy legal action -> lattice setpoint -> geofence;
* ``loop``: :class:`FlightController`, the decision loop on the autopilot's clock, built from
  ``phase`` (the :class:`~mav_sat.onboard.controller.phase.Phase` enum), ``connect``
  (connection, placement, take-off, offboard), ``pump`` (the I/O pump), ``setpoints`` (the
  fenced, streamed setpoint), ``episode`` (the episode clock ``t_k = t0 + (k - 1) dt_s``),
  ``protocol`` (announcements, scans, when and with what each decision is taken),
  ``reactions`` (what the loop does on each failsafe event) and ``landing``.

Runs from the core install (numpy, pymavlink, filterpy, scipy); mavsdk only if chosen.
"""

from mav_sat.onboard.controller.config import ControllerConfig, load_toml
from mav_sat.onboard.controller.decision import Decision, DecisionMaker
from mav_sat.onboard.controller.failsafe import Failsafe
from mav_sat.onboard.controller.lattice import LatticeCell, snap
from mav_sat.onboard.controller.loop import FlightController, placement_for_home

__all__ = ["ControllerConfig", "Decision", "DecisionMaker", "Failsafe", "FlightController", "LatticeCell",
           "load_toml", "placement_for_home", "snap"]
