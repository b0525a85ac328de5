"""The learning half: the paper's scenario, its vectorised simulator, rewards G and D, the
18-number state, the tile coder and the Q-learning kernel with its plain reference.

Must never import MAVLink code (pymavlink, mavsdk), ``mav_sat.onboard``,
``mav_sat.experiments``, ``mav_sat.viz`` or ``sitl`` (tests/test_import_direction.py).
"""
