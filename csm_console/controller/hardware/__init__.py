"""Real-hardware drivers: the serial firmware link, Dynamixel servos, OpenCV and Basler
cameras, and the rig that puts them together for the control loop.

The interfaces they implement live in :mod:`csm_console.controller.control.rig`; ``Observation`` and
``Rig`` are re-exported here for code written against the older location.
"""

from csm_console.controller.control.rig import Observation, Rig

__all__ = ["Observation", "Rig"]
