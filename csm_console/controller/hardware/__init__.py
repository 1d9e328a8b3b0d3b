"""Real-hardware drivers: the serial firmware link, Dynamixel servos, OpenCV and Basler
cameras, and the rig that puts them together for the control loop.

Rule (its layers contract in pyproject.toml): a driver's public module above the parts it
is split into by concern (``opencv_camera`` above ``opencv_reader`` above
``opencv_source``; ``dynamixel_robot`` above ``dynamixel_cycle`` above
``dynamixel_servos``; ``serial_robot`` above ``serial_link``), above the protocols, the
register tables, the camera interface and what both robot drivers share
(``robot_link``).

The interfaces they implement live in :mod:`csm_console.controller.control.rig`; ``Observation`` and
``Rig`` are re-exported here for code written against the older location.
"""

from csm_console.controller.control.rig import Observation, Rig

__all__ = ["Observation", "Rig"]
