"""The console's runtime: the rig, the control loop thread and what it publishes.

:class:`Runtime` (:mod:`~csm_console.app.runtime.core`) sits on the loop host
(:mod:`~csm_console.app.runtime.host`: thread, one-writer call queue, immutable
per-cycle snapshots) and is composed of parts, each in its own module:

- ``preplan_part``: the pre-plan, its fit in a worker process (``fitter``) and the saved
  pre-plans of a rig (``preplans``);
- ``target_part``: the target and the clicks' geometry (the target's value and checks:
  ``targets``);
- ``trial_part``: console trials on the shared trial model (its pieces: ``trials``) and
  their storage;
- ``motion_part``: tracking, the stops, faults and the sent command (the stop latch, the
  stop ramp and the stale-frame rule: ``supervisor``, a pure class);
- ``cycle_part``: each cycle's state, measurements and snapshot;
- ``status_view``: the status the API sends, read from the parts.

Beside them: ``actions``, which actions are allowed now and why not (the rules the
runtime enforces and the page renders its buttons from), and ``noise``, the status's
markers' noise and the target filter.
"""

from csm_console.app.runtime.core import Runtime
from csm_console.app.runtime.host import ConflictError
from csm_console.app.runtime.targets import TargetStatus

__all__ = ["ConflictError", "Runtime", "TargetStatus"]
