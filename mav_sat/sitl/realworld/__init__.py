"""The world around real autopilots (PX4 SIH, ArduCopter SITL): the half of the sitl that
simulates no vehicle. ``runner`` (the world's loop: rogue drones, LiDAR returns, truth, the
episode starts), ``telemetry`` (each autopilot read from its own ground-station link) and ``cli``
(``python -m mav_sat.sitl.realworld``)."""
