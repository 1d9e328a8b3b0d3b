"""The registry of controllers with the built-in ones registered: paper's and improved
(``controllers``) and the kinematic baseline (``kinematic``). Read the registry from
here, so that they are in it."""

from __future__ import annotations

from csm_console.controller.control import controllers, kinematic
from csm_console.controller.control.registry import CONTROLLERS, ControllerKind

__all__ = ["BUILT_IN", "CONTROLLERS", "ControllerKind"]

# the built-in controllers, registered by their modules on import
BUILT_IN = tuple(k.name for k in CONTROLLERS if k.name in ("paper", "improved", "kinematic"))
assert controllers and kinematic and BUILT_IN == ("paper", "improved", "kinematic")
