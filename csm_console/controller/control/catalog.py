"""The registry of controllers with the built-in ones registered: paper's and improved
(``controllers``) and the kinematic baseline (``kinematic``). Read the registry from
here, so that they are in it."""

from __future__ import annotations

# importing the controllers' modules registers them
from csm_console.controller.control import controllers, kinematic  # noqa: F401
from csm_console.controller.control.registry import CONTROLLERS, ControllerKind

__all__ = ["BUILT_IN", "CONTROLLERS", "ControllerKind"]

BUILT_IN = ("paper", "improved", "kinematic")  # the names of the built-in controllers
