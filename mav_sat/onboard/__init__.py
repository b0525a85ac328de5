"""The flying half, one process per pursuer's companion computer: the decision loop
(``controller``), vehicle links (``link``), the filterpy tracker (``tracker``), frames,
geofence, OBSTACLE_DISTANCE decoding (``ranging``), the swarm link and signing keys.

Runs from the core install alone: never imports ``mav_sat.experiments``, and numba, highspy,
ray, rerun or matplotlib only inside functions (tests/test_import_direction.py).
"""
