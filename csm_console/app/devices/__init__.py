"""The console's devices: one registry of camera and robot drivers
(:mod:`csm_console.app.devices.registry`), filled by the modules of
:mod:`csm_console.app.devices.drivers`, which this package imports, each of them
registering its driver (its rig-file section, its factory, its status type).

Rule: the registry imports only the controller; a driver's module imports the registry
and its controller driver, and no other driver's module. Adding a driver is a module in
``drivers/`` (docs/rig-files.md, "Adding a driver").
"""

from __future__ import annotations

import importlib
import pkgutil

from csm_console.app.devices import drivers
from csm_console.app.devices.registry import (
    CameraDriver,
    CameraSection,
    CameraStatus,
    PortedDevice,
    RobotDriver,
    RobotEmulator,
    RobotSection,
    Section,
    StatusModel,
    camera_driver,
    camera_drivers,
    camera_section_type,
    default_robot_section,
    hardware_status_type,
    register_camera,
    register_robot,
    robot_driver,
    robot_drivers,
    robot_section_type,
)

__all__ = [
    "CameraDriver",
    "CameraSection",
    "CameraStatus",
    "PortedDevice",
    "RobotDriver",
    "RobotEmulator",
    "RobotSection",
    "Section",
    "StatusModel",
    "camera_driver",
    "camera_drivers",
    "camera_section_type",
    "default_robot_section",
    "hardware_status_type",
    "register_camera",
    "register_robot",
    "robot_driver",
    "robot_drivers",
    "robot_section_type",
]

for _module in sorted(pkgutil.iter_modules(drivers.__path__), key=lambda m: m.name):
    importlib.import_module(f"{drivers.__name__}.{_module.name}")
