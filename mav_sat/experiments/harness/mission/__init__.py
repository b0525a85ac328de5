"""Missions: N controller processes flying a policy, ground truth scored against the simulator.

One runner (``mission.runner.run``) with two backends:

* :func:`run_mission` (``mission.fake``): around the project's fake autopilot (``python -m mav_sat.sitl``,
  PX4 or ArduPilot persona), which is also the world;
* :func:`run_firmware_mission` (``mission.real``): around N real autopilots (PX4 SIH or
  ArduCopter SITL) in one network namespace, with the world on its own (``python -m mav_sat.sitl.realworld``).

Imports: the standard library, numpy and ``mav_sat`` (of the sitl its configuration only: it runs as a process).
"""

from mav_sat.experiments.harness.mission.common import Faults, parse_faults
from mav_sat.experiments.harness.mission.fake import SITL_AREA_ORIGIN, STALL_S, MissionConfig, run_mission
from mav_sat.experiments.harness.mission.real import FirmwareMissionConfig, run_firmware_mission

__all__ = ["Faults", "FirmwareMissionConfig", "MissionConfig", "SITL_AREA_ORIGIN", "STALL_S", "parse_faults",
           "run_firmware_mission", "run_mission"]
