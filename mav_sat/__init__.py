"""mav_sat: cooperative search and track of rogue drones by a team of pursuer UAVs.

* ``mav_sat.learning``: scenario, episodes, rewards, features, tiles, the Q-learning kernel,
  training and the simulator (engine, PettingZoo adapter, renderers).
* ``mav_sat.policy``: the policy file, the contract between learning and flying.
* ``mav_sat.onboard``: the companion-computer controller, links, tracker, frames, geofence.
* ``mav_sat.optimal``: P1, the optimum with known target trajectories.
* ``mav_sat.experiments``: missions, reproduction of the paper, sweeps, scaling, ablation.
* ``mav_sat.viz``: rerun recordings. ``mav_sat.commands`` / ``mav_sat.cli``: the command line.
"""

__version__ = "0.1.0"
