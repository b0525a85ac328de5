"""sitl: a multi-vehicle fake autopilot and simulated world that real MAVLink clients fly.

One process simulates N vehicles (each a MAVLink 2 system imitating PX4 or ArduPilot on its
own UDP port), the scenario's rogue drones, each vehicle's ranging sensor, a swarm radio
and the ground truth score. See docs/sitl.md for every port and convention.

This package speaks only MAVLink to the outside. It may import pymavlink, numpy, the
scenario description (``mav_sat.learning.scenario``, ``mav_sat.learning.episodes``,
``mav_sat.learning.rewards``), the private helpers (``mav_sat._util``: option parsing, checks,
atomic writes) and the flight recorder (``mav_sat.viz``, only for ``--save`` / ``--rerun-connect``);
it must never import the onboard controller or ``mav_sat.onboard.frames``, so that a frame bug
cannot cancel itself out on both sides (tests/test_import_direction.py checks it).
"""
