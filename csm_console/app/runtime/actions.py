"""Which operator actions are allowed now, and why the others are refused.

One pure function of the runtime's state, :func:`refusals`: the runtime raises its
reason as a 409 when an action is refused, and ``GET /api/status`` sends the allowed
actions (``allowed``) and the reasons (``refused``) so the page renders its buttons from
the same rules instead of re-deriving them.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = [
    "ACTIONS",
    "HOMING_UNSUPPORTED",
    "ActionState",
    "allowed",
    "idle_refusal",
    "jog_refusal",
    "refusals",
]

# every action the console's page offers (STOP is always allowed)
ACTIONS = (
    "stop",
    "reset",
    "preplan_start",
    "preplan_cancel",
    "preplan_load",
    "config_set",
    "target_set",
    "target_clear",
    "track_start",
    "track_stop",
    "trial_start",
    "trial_cancel",
    "jog",
    "drives_enable",
    "drives_disable",
    "home",
)

# what an idle-only action is called in its refusal ("cannot <verb>: …")
_VERBS = {
    "preplan_start": "start the pre-plan",
    "preplan_load": "load a pre-plan",
    "config_set": "change the controller",
    "track_start": "start tracking",
    "trial_start": "start a trial",
}


# why "home" is refused on a rig without endstops
HOMING_UNSUPPORTED = (
    "this rig cannot home: its drives have no endstops of their own (the simulated rig, "
    "the Dynamixel servos); jog each joint to its reference instead"
)


@dataclass(frozen=True)
class ActionState:
    """The part of the runtime's state the rules read.

    Attributes:
        fault: the latched fault, or None.
        stopped: the stop latch is set.
        ramping: the robot is decelerating to rest.
        preplan_running: a pre-plan runs.
        trial_id: the running trial's id, or None.
        tracking: servoing (the operator's tracking, or a trial's).
        modelled: a pre-plan is loaded (the cameras are modelled; a controller exists).
        has_target: a target is set.
        saved_preplans: how many saved pre-plans of this rig exist.
        storage_refusal: why a trial could not be stored now (the disk's free space, the
            trial store's last write), or None.
        jogging: a jog is held (csm_console.app.runtime.jog_part).
        homing: the rig homes its joints to their endstops.
        can_home: the rig can home (it has endstops: ``controller.control.rig.Homing``).
        drives_enabled: the console enabled the drives (and has not disabled them since).
    """

    fault: str | None = None
    stopped: bool = False
    ramping: bool = False
    preplan_running: bool = False
    trial_id: int | None = None
    tracking: bool = False
    modelled: bool = False
    has_target: bool = False
    saved_preplans: int = 0
    storage_refusal: str | None = None
    jogging: bool = False
    homing: bool = False
    can_home: bool = False
    drives_enabled: bool = False


def idle_refusal(state: ActionState, verb: str) -> str | None:
    """Why an action that needs an idle robot is refused now ("cannot <verb> …"), or
    None when the robot is idle."""
    why = _busy_refusal(state, verb)
    if why is None and state.jogging:
        return f"cannot {verb} while jogging; release the jog first"
    return why


def jog_refusal(state: ActionState, verb: str = "jog") -> str | None:
    """Why a jog (or homing: ``verb``) is refused now, or None: as :func:`idle_refusal`
    (a jog already held is no refusal: a jog refreshes and replaces it), and the drives
    must be on (a jog)."""
    why = _busy_refusal(state, verb)
    if why is None and verb == "jog" and not state.drives_enabled:
        return "cannot jog: the drives are off; enable them first"
    return why


def _busy_refusal(state: ActionState, verb: str) -> str | None:
    if state.fault:
        return f"cannot {verb}: fault ({state.fault}); press Reset first"
    if state.stopped:
        return f"cannot {verb}: the robot is stopped; press Reset first"
    if state.preplan_running:
        return f"cannot {verb} while the pre-plan runs; cancel it first"
    if state.trial_id is not None:
        return f"cannot {verb} while trial {state.trial_id} runs"
    if state.tracking:
        return f"cannot {verb} while tracking; stop tracking first"
    if state.homing:
        return f"cannot {verb} while the joints home"
    return None


def refusals(state: ActionState) -> dict[str, str]:
    """Each refused action of :data:`ACTIONS` → why (the actions absent are allowed)."""
    out: dict[str, str] = {}
    for action, verb in _VERBS.items():
        why = idle_refusal(state, verb)
        if why is not None:
            out[action] = why
    if "preplan_load" not in out and state.saved_preplans == 0:
        out["preplan_load"] = "no saved pre-plan for this rig: run one first"
    if "trial_start" not in out and state.storage_refusal is not None:
        out["trial_start"] = f"cannot start a trial: {state.storage_refusal}"
    for action in ("track_start", "trial_start"):
        if action not in out and not state.modelled:
            out[action] = "no pre-plan yet: run or load one first"
    if "track_start" not in out and not state.has_target:
        out["track_start"] = "no target: click it in two cameras or track the ring"
    if not state.modelled:
        out["target_set"] = "no pre-plan yet: the cameras are not modelled; run one first"
    if state.tracking or state.trial_id is not None:
        out["target_clear"] = "stop tracking before clearing the target"
    if not state.tracking:
        out["track_stop"] = "not tracking"
    if not state.preplan_running:
        out["preplan_cancel"] = "no pre-plan is running"
    if state.trial_id is None:
        out["trial_cancel"] = "no trial is running"
    if (why := jog_refusal(state)) is not None:
        out["jog"] = why
    if state.fault:
        out["drives_enable"] = f"cannot enable the drives: fault ({state.fault}); Reset first"
    elif state.stopped:
        out["drives_enable"] = "cannot enable the drives: the robot is stopped; Reset first"
    if not state.can_home:
        out["home"] = HOMING_UNSUPPORTED
    elif (why := idle_refusal(state, "home")) is not None:
        out["home"] = why
    if state.ramping:
        out["reset"] = "the robot is still decelerating; wait for it to stop"
    return out


def allowed(state: ActionState) -> list[str]:
    """The actions of :data:`ACTIONS` allowed now, in that order."""
    refused = refusals(state)
    return [a for a in ACTIONS if a not in refused]
