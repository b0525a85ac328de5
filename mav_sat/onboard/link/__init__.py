"""MAVLink links from a companion computer to its autopilot.

``base`` defines the abstract :class:`~mav_sat.onboard.link.base.VehicleLink` the controller flies
through; ``pymavlink_link`` (core install) and ``mavsdk_link`` (the ``mavsdk`` extra,
imported only when chosen) implement it. :func:`open_link` picks a backend by name.

The controller never builds MAVLink bytes: pymavlink's generated ``*_send`` methods (or
mavsdk) do.
"""

from __future__ import annotations

from typing import Any

from mav_sat.onboard.link.base import LinkError, VehicleLink, VehicleState

BACKENDS = ("pymavlink", "mavsdk")

__all__ = ["BACKENDS", "LinkError", "VehicleLink", "VehicleState", "open_link"]


def open_link(backend: str, url: str, **kwargs: Any) -> VehicleLink:
    """A link of ``backend`` (``"pymavlink"`` or ``"mavsdk"``) to the autopilot at ``url``."""
    if backend == "pymavlink":
        from mav_sat.onboard.link.pymavlink_link import PymavlinkLink

        return PymavlinkLink(url, **kwargs)
    if backend == "mavsdk":
        from mav_sat.onboard.link.mavsdk_link import MavsdkLink

        return MavsdkLink(url, **kwargs)
    raise ValueError(f"unknown link backend {backend!r}; expected one of {BACKENDS}")
