"""The fake autopilot's personas: ``base`` (the interface both share: setpoints, command results,
lenient timers), ``px4`` and ``ardupilot`` (each firmware's mode encoding and the rules its
clients rely on)."""
