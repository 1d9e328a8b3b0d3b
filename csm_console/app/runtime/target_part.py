"""The runtime's target part: the operator's target, held in one place, and every way of
setting it (two clicks in two cameras, a 3D point, the ring marker), with the clicks'
geometry (a first click's epipolar line in every other camera, the second click moved
onto it and triangulated, the point's projection in the cameras not clicked).

It runs on the loop thread, as every operator action does (``Runtime.call``), and
reads the runtime it is part of for the controller (the view parameters) and the
motion (a target cannot be cleared under a moving robot).
"""

from __future__ import annotations

from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np

from csm_console.app.runtime.host import ConflictError
from csm_console.app.runtime.targets import (
    PendingClick,
    TargetStatus,
    check_in_images,
    check_workspace,
)
from csm_console.controller.arrays import FloatArray
from csm_console.controller.math.camera_space import (
    epipolar_line,
    fundamental_matrix,
    project,
    triangulate,
)
from csm_console.controller.math.validation import InputError

if TYPE_CHECKING:  # the part is composed by the runtime, which it does not import
    from csm_console.app.runtime.core import Runtime

__all__ = ["TargetPart"]


class TargetPart:
    """The operator's target (:attr:`target`) and the 3D view's proposal
    (:attr:`proposed_mm`, shown, not applied)."""

    def __init__(self, rt: Runtime) -> None:
        self._rt = rt
        self.target = TargetStatus()
        self.proposed_mm: FloatArray | None = None  # from the 3D view, not applied

    def view_parameters(self) -> tuple[FloatArray, ...]:
        """Every camera's view parameters P, shape (3, 4) each, from the controller.

        Raises:
            ConflictError: no pre-plan yet, so the cameras are not modelled.
        """
        controller = self._rt.controller
        if controller is None:
            raise ConflictError("no pre-plan yet: the cameras are not modelled; run one first")
        return tuple(est.global_P for est in controller.estimators)

    def check_workspace(self, X: FloatArray, what: str) -> None:
        check_workspace(X, self._rt.geom, what)

    def click(self, camera: int, u: float, v: float) -> TargetStatus:
        """A click in one camera; the second click, in any other camera, sets the target.

        The first click gives its epipolar line in every other camera. The second is
        moved onto its camera's line, the two are triangulated, and the point's s* in the
        cameras not clicked is its projection there.
        """
        n = self._rt.n_cameras
        if not 0 <= camera < n:
            raise InputError(f"camera must be 0…{n - 1}; got {camera}")
        w, h = self._rt.setup.image_size
        if not (0 <= u <= w - 1 and 0 <= v <= h - 1):
            raise InputError(f"({u}, {v}) is outside camera {camera}'s {w}×{h} image")
        Ps = self.view_parameters()
        pending = self.target.pending
        if pending is None or pending.camera == camera:
            lines = tuple(
                (other, _line(epipolar_line(fundamental_matrix(Ps[camera], Ps[other]), (u, v))))
                for other in range(n)
                if other != camera
            )
            self.target = replace(self.target, pending=PendingClick(camera, (u, v), lines))
            return self.target
        first = np.array(pending.uv)
        a, b, c = pending.line_in(camera)
        # the second click, moved onto the first one's epipolar line (the nearest point)
        d = a * u + b * v + c
        second = np.array([u - a * d, v - b * d])
        try:
            X = triangulate([Ps[pending.camera], Ps[camera]], np.stack([first, second]))
        except ValueError as exc:  # two clicks whose rays give no point
            raise InputError(f"the two clicks give no 3D point: {exc}") from None
        self.check_workspace(X, "the clicked point")
        uv = np.stack([project(P, X) for P in Ps])  # shape (N, 2), px
        seen = np.all((uv >= 0) & (uv <= [w - 1, h - 1]), axis=1)
        seen[[pending.camera, camera]] = True  # the clicks themselves are in their images
        if not np.all(seen):
            missed = ", ".join(str(c) for c in np.flatnonzero(~seen))
            raise InputError(
                f"the clicked point is outside camera {missed}'s image: choose one all cameras see"
            )
        uv[pending.camera], uv[camera] = first, second
        self.target = TargetStatus(
            mode="pixels", source="clicks", s_star=uv.reshape(-1), point_mm=X
        )
        self.apply()
        return self.target

    def set_point(self, X_mm: FloatArray) -> TargetStatus:
        """The target at a 3D point, shape (3,), mm (the nominal base frame): its
        projection in every camera."""
        X = np.asarray(X_mm, dtype=np.float64)
        self.check_workspace(X, "the target")
        s_star = np.concatenate([project(P, X) for P in self.view_parameters()])
        check_in_images(s_star.reshape(-1, 2), self._rt.setup.image_size, "the target")
        self.target = TargetStatus(mode="pixels", source="point", s_star=s_star, point_mm=X)
        self.apply()
        return self.target

    def propose(self, X_mm: FloatArray) -> FloatArray:
        """The 3D view's gizmo proposes a target: checked and shown, not applied — viser
        has no roles, so the operator holding the control lease applies it from the
        console (``POST /api/target {"point_mm": …}``)."""
        X = np.asarray(X_mm, dtype=np.float64)
        if X.shape != (3,) or not np.all(np.isfinite(X)):
            raise InputError("the proposed target must be 3 finite coordinates, mm")
        self.check_workspace(X, "the proposed target")
        self.proposed_mm = X.copy()
        return self.proposed_mm

    def track_ring(self) -> TargetStatus:
        """The target is the ring marker, wherever it moves."""
        self.view_parameters()
        self.target = TargetStatus(mode="marker")
        self.apply()
        return self.target

    def clear(self) -> TargetStatus:
        rt = self._rt
        if rt.motion.tracking or rt.trials.running is not None:
            raise ConflictError("stop tracking before clearing the target")
        self.target = TargetStatus()
        return self.target

    def reset(self) -> None:
        """No target (a new pre-plan models the cameras anew)."""
        self.target = TargetStatus()

    def follow_ring(self) -> None:
        """A trial's protocol moves the ring: the target follows it (not applied yet)."""
        self.target = TargetStatus(mode="marker")

    def apply(self) -> None:
        """Give the target to the controller, if there is one."""
        controller = self._rt.controller
        if controller is None:
            return
        if self.target.mode == "pixels" and self.target.s_star is not None:
            controller.set_target_pixels(self.target.s_star)
        elif self.target.mode == "marker":
            controller.track_marker()


def _line(abc: FloatArray) -> tuple[float, float, float]:
    a, b, c = (float(x) for x in abc)
    return a, b, c
