"""The console's runtime: the rig, the control loop thread and what it publishes.

Parts, each testable without threads:

- :mod:`csm_console.app.runtime.host`: the loop host (thread, one-writer call queue, immutable
  per-cycle snapshots);
- :mod:`csm_console.app.runtime.core`: :class:`Runtime` on the host: the rig, the cycle and the
  operator actions;
- :mod:`csm_console.app.runtime.trials`: console trials on the shared trial model;
- :mod:`csm_console.app.runtime.actions`: which actions are allowed now, and why not (the rules the
  runtime enforces and the page renders its buttons from);
- :mod:`csm_console.app.runtime.supervisor`: the stop latch, the stop ramp, the stale-frame rule and
  faults (a pure class);
- :mod:`csm_console.app.runtime.targets`: the target and its checks (workspace, visibility);
- :mod:`csm_console.app.runtime.preplans`: the saved pre-plans of a rig;
- :mod:`csm_console.app.runtime.noise`: the status's markers' noise and the target filter.
"""

from csm_console.app.runtime.core import Runtime
from csm_console.app.runtime.host import ConflictError
from csm_console.app.runtime.targets import TargetStatus

__all__ = ["ConflictError", "Runtime", "TargetStatus"]
