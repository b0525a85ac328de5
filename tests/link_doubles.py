"""The request surface of a link double whose autopilot answers at once: each ``request_*`` of
:class:`~mav_sat.onboard.link.base.VehicleLink` runs the double's blocking method of the same
name (the one a test sets or patches) and returns the answered request
(:func:`mav_sat.onboard.link.requests.answered`). Doubles whose answers come later are in
tests/test_flight_machine.py."""

from __future__ import annotations

from mav_sat.onboard.link.requests import answered


class ImmediateRequests:
    def request_connect(self, timeout_s):
        return answered("connect", lambda: self.connect(timeout_s))

    def request_arm(self):
        return answered("arming", lambda: self.arm())

    def request_disarm(self):
        return answered("disarming", lambda: self.disarm())

    def request_takeoff(self, altitude_m):
        return answered("takeoff", lambda: self.takeoff(altitude_m))

    def request_offboard_global(self, lat, lon, rel_alt):
        return answered("offboard", lambda: self.start_offboard_global(lat, lon, rel_alt))

    def request_land(self):
        return answered("LAND", lambda: self.land())

    def request_rtl(self):
        return answered("RTL", lambda: self.return_to_launch())

    def request_params(self, names, timeout_s=3.0):
        return answered("parameters", lambda: self.read_params(names, timeout_s))

    def request_set_params(self, values, timeout_s=3.0):
        return answered("setting parameters", lambda: self.set_params(values, timeout_s))
