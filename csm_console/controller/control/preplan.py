"""Pre-plan: the grid of poses whose samples seed the view parameters (docs/math.md §2)."""

from __future__ import annotations

import json
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from csm_console.controller.arrays import FloatArray
from csm_console.controller.control.cycle import CycleResult, LoopState
from csm_console.controller.control.rig import Observation
from csm_console.controller.math.camera_space import MIN_SAMPLES, fit_view_parameters
from csm_console.controller.math.control_law import saturate
from csm_console.controller.math.identification import (
    LoopModel,
    identification_moves,
    identify_loop,
)
from csm_console.controller.math.kinematics import (
    DeltaGeometry,
    forward_kinematics,
    inverse_kinematics_batch,
)
from csm_console.controller.math.noise import MIN_HOLD_FRAMES, NoiseModel, identify_noise
from csm_console.controller.vision.detector import FrameDetections, MarkerDetector
from csm_console.controller.vision.markers import FrameDetector

__all__ = [
    "IdentificationLog",
    "PreplanLog",
    "PreplanRunner",
    "PreplanSamples",
    "fit_preplan",
    "preplan_grid",
    "serpentine",
]

FORMAT = "csm-console/preplan@1"


def preplan_grid(
    geom: DeltaGeometry, spacing_xy: float = 50.0, spacing_z: float = 25.0
) -> NDArray[np.float64]:
    """Grid over the workspace box: ``spacing_xy`` mm in x and y, ``spacing_z`` mm in z,
    including both faces of the box on every axis.

    Returns:
        Shape (N, 3), mm, base frame; for the default box 6 × 6 × 10 = 360 poses.
    """
    if not (spacing_xy > 0 and spacing_z > 0):
        raise ValueError(f"grid spacings must be positive; got {spacing_xy}, {spacing_z}")
    lo, hi = geom.workspace_bounds()
    axes = [
        np.linspace(lo[k], hi[k], int(np.floor((hi[k] - lo[k]) / s + 1e-9)) + 1)
        for k, s in enumerate((spacing_xy, spacing_xy, spacing_z))
    ]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    return grid


@dataclass(frozen=True)
class PreplanSamples:
    """Pre-plan samples: where the end-effector marker was (nominal FK of the encoder
    reading) and where each camera saw it.

    Attributes:
        X: shape (N, 3), mm, base frame.
        uv: shape (n_cameras, N, 2), px.
        rig_id: which rig (robot + nominal model) took them.
        camera_ids: which camera produced each uv block.
        created: ISO 8601 time of collection.
        loop: the loop identified from the pre-plan's opening steps, or None (a pre-plan
            saved before identification existed, or one whose steps could not be fitted).
        loop_note: why ``loop`` is None ("" when it is not).
        noise: the markers' noise identified from the held frames, or None (a pre-plan
            saved before it was identified, or one without holds).
    """

    X: FloatArray
    uv: FloatArray
    rig_id: str
    camera_ids: tuple[str, ...]
    created: str = ""
    loop: LoopModel | None = None
    loop_note: str = ""
    noise: NoiseModel | None = None

    def __post_init__(self) -> None:
        X = np.asarray(self.X, dtype=np.float64)
        uv = np.asarray(self.uv, dtype=np.float64)
        if X.ndim != 2 or X.shape[1] != 3:
            raise ValueError(f"pre-plan X must have shape (N, 3); got {X.shape}")
        if uv.ndim != 3 or uv.shape[1:] != (X.shape[0], 2):
            raise ValueError(
                f"pre-plan uv must have shape (n_cameras, {X.shape[0]}, 2); got {uv.shape}"
            )
        if uv.shape[0] < 2 or len(self.camera_ids) != uv.shape[0]:
            raise ValueError("pre-plan needs ≥ 2 cameras, each with an id")
        if not (np.all(np.isfinite(X)) and np.all(np.isfinite(uv))):
            raise ValueError("pre-plan samples contain NaN or Inf")
        if X.shape[0] < MIN_SAMPLES:
            raise ValueError(f"pre-plan needs at least {MIN_SAMPLES} samples; got {X.shape[0]}")
        object.__setattr__(self, "X", X)
        object.__setattr__(self, "uv", uv)

    @property
    def n_cameras(self) -> int:
        return int(self.uv.shape[0])

    def save(self, path: str | Path) -> None:
        """Write the samples as JSON (with the rig and camera identities)."""
        doc = {
            "format": FORMAT,
            "rig_id": self.rig_id,
            "camera_ids": list(self.camera_ids),
            "created": self.created,
            "X_mm": self.X.tolist(),
            "uv_px": self.uv.tolist(),
            "loop": self.loop.to_dict() if self.loop is not None else None,
            "loop_note": self.loop_note,
            "noise": self.noise.to_dict() if self.noise is not None else None,
        }
        tmp = Path(str(path) + ".tmp")
        tmp.write_text(json.dumps(doc))
        tmp.replace(path)

    @classmethod
    def load(
        cls, path: str | Path, *, rig_id: str | None = None, camera_ids: Sequence[str] | None = None
    ) -> PreplanSamples:
        """Read samples saved by :meth:`save`; when ``rig_id`` / ``camera_ids`` are given,
        refuse samples taken on another rig or with other cameras."""
        try:
            doc = json.loads(Path(path).read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise ValueError(f"cannot read pre-plan file {path}: {exc}") from None
        if not isinstance(doc, dict) or doc.get("format") != FORMAT:
            raise ValueError(f"{path} is not a csm-console pre-plan file ({FORMAT})")
        if rig_id is not None and doc["rig_id"] != rig_id:
            raise ValueError(f"pre-plan {path} was taken on rig {doc['rig_id']!r}, not {rig_id!r}")
        if camera_ids is not None and list(doc["camera_ids"]) != list(camera_ids):
            raise ValueError(
                f"pre-plan {path} was taken with cameras {doc['camera_ids']}, "
                f"not {list(camera_ids)}"
            )
        loop_doc = doc.get("loop")
        loop = LoopModel.from_dict(loop_doc) if isinstance(loop_doc, dict) else None
        note = str(doc.get("loop_note", "")) or (
            "" if loop is not None else "saved without loop identification"
        )
        return cls(
            X=np.asarray(doc["X_mm"], dtype=np.float64),
            uv=np.asarray(doc["uv_px"], dtype=np.float64),
            rig_id=str(doc["rig_id"]),
            camera_ids=tuple(str(c) for c in doc["camera_ids"]),
            created=str(doc.get("created", "")),
            loop=loop,
            loop_note=note,
            noise=_noise_from(doc.get("noise"), path),
        )


def _noise_from(doc: object, path: str | Path) -> NoiseModel | None:
    """A saved noise model, or None where the file has none."""
    if doc is None:
        return None
    try:
        assert isinstance(doc, dict)
        return NoiseModel.from_dict(doc)
    except (AssertionError, AttributeError, KeyError, TypeError, ValueError):
        raise ValueError(f"pre-plan {path} has an unreadable noise model") from None


def _held(dets: tuple[FrameDetections, ...]) -> FloatArray:
    """One held frame: per camera, the disc's u, v (px), area (px²) and the ring's,
    NaN where not seen; shape (n_cameras, 6)."""
    nan3 = [math.nan] * 3
    return np.array(
        [
            ([*d.disc.uv, d.disc.area_px] if d.disc.uv is not None else nan3)
            + (
                [*d.ring.uv, d.ring.area_px]
                if d.ring.uv is not None and not d.ring.occluded
                else nan3
            )
            for d in dets
        ],
        dtype=np.float64,
    )


def serpentine(grid: FloatArray) -> FloatArray:
    """Order grid poses so that consecutive poses are neighbours (short moves)."""
    keys = np.round(grid, 6)
    zs = np.unique(keys[:, 2])[::-1]  # top layer first
    ordered = []
    for iz, z in enumerate(zs):
        layer = grid[keys[:, 2] == z]
        xs = np.unique(np.round(layer[:, 0], 6))
        if iz % 2:
            xs = xs[::-1]
        for ix, x in enumerate(xs):
            row = layer[np.round(layer[:, 0], 6) == x]
            row = row[np.argsort(row[:, 1])]
            ordered.append(row[::-1] if (ix + iz) % 2 else row)
    return np.vstack(ordered)


def _result(
    obs: Observation,
    dets: tuple[FrameDetections, ...],
    q_dot: FloatArray,
    message: str,
    t_start: float,
    cpu_start: float,
    state: LoopState = LoopState.PREPLAN,
    s: FloatArray | None = None,
) -> CycleResult:
    """The runner's cycle result (compute times from ``t_start`` / ``cpu_start``)."""
    return CycleResult(
        t=obs.t,
        state=state,
        q_dot=q_dot,
        theta=np.asarray(obs.encoders, dtype=np.float64),
        detections=dets,
        compute_s=time.perf_counter() - t_start,
        cpu_s=time.thread_time() - cpu_start,
        message=message,
        s=s,
    )


class PreplanRunner:
    """Executes the pre-plan on a rig as a controller of the loop.

    With ``identify`` it opens with the identification steps (all joints together, down
    and back, see :func:`csm_console.controller.math.identification.identification_moves`) at the
    drives' rated speed ``max_joint_speed``, logging commands, encoders and the disc, from which
    :func:`fit_preplan` identifies the loop. Then, for the grid: a planned joint
    move to each pose's nominal IK, a proportional correction while the robot is still
    and off by more than ``tolerance_rad``, then, once it stands still, a sample: the
    nominal FK of the encoder reading and the disc detected in every camera.

    A correction acts a period after it was sent (the loop's latency): the next one
    waits for it. A robot that stands still off the goal once a correction has acted is
    held by static friction (a drive's velocity loop holds a joint anywhere within its
    friction band of the commanded position, and each further small correction winds
    the loop up until the joint breaks away by a fraction of a mrad): where it stands
    within ``stuck_tolerance_rad`` of the pose, it is sampled there (a sample records
    where the robot is, not the goal; the tolerance only keeps the samples spread over
    the grid).

    Poses where the disc is not detected in every camera (or that time out) are skipped
    and counted. At every ``noise_every``-th pose the robot holds still for
    ``noise_frames`` frames in all, whose centroids of the disc (and of the target ring,
    where it is in view) identify the markers' noise (:mod:`csm_console.controller.math.noise`).
    """

    def __init__(
        self,
        geom: DeltaGeometry,
        poses: ArrayLike,
        detector: FrameDetector | None = None,
        *,
        n_cameras: int = 2,
        period_s: float = 0.048,
        cruise_speed: float = 1.5,
        joint_gain: float = 3.0,
        max_joint_speed: float,
        tolerance_rad: float = 3e-3,
        stuck_tolerance_rad: float = 1e-2,
        max_cycles_per_pose: int = 60,
        identify: bool = True,
        noise_every: int = 24,
        noise_frames: int = 6,
    ) -> None:
        if noise_every < 1 or not (noise_frames == 0 or noise_frames >= MIN_HOLD_FRAMES):
            raise ValueError(
                f"noise_every must be ≥ 1 and noise_frames 0 or ≥ {MIN_HOLD_FRAMES}; "
                f"got {noise_every}, {noise_frames}"
            )
        self.geom = geom
        self.poses = np.asarray(poses, dtype=np.float64)
        self.goals = inverse_kinematics_batch(self.poses, geom)
        self.detector = detector or MarkerDetector()
        self.n_cameras = n_cameras
        self.joint_gain = joint_gain
        self.max_joint_speed = max_joint_speed
        self.tolerance_rad = tolerance_rad
        # ≈ 2 mm at the platform for 200 mm arms: under a tenth of the grid's spacing
        self.stuck_tolerance_rad = stuck_tolerance_rad
        self._since_correction: int | None = None  # cycles since this pose's last correction
        self.period_s = period_s
        self.cruise_speed = cruise_speed
        self._move = np.zeros(3)
        self._move_left = 0
        self.max_cycles_per_pose = max_cycles_per_pose
        self.index = 0
        self.skipped = 0
        self._cycles_here = 0
        self._X: list[FloatArray] = []
        self._uv: list[FloatArray] = []
        self.cancelled = False
        self._hints: list[FloatArray | None] = [None] * n_cameras
        self._last_theta: FloatArray | None = None
        self._id_moves = (
            identification_moves(period_s, max_joint_speed) if identify else np.zeros((0, 3))
        )
        self._id_log: list[tuple[float, FloatArray, FloatArray, float, FloatArray]] = []
        self._unsent = False  # the last logged command may still be changed by sent()
        self.noise_every, self.noise_frames = noise_every, noise_frames
        # the frames of the hold under way, and of every finished hold: per frame, per
        # camera (disc u, v, area, ring u, v, area), NaN where not seen
        self._hold: list[FloatArray] = []
        self._holds: list[FloatArray] = []

    @property
    def done(self) -> bool:
        return self.cancelled or self.index >= len(self.poses)

    @property
    def progress(self) -> float:
        n_id = len(self._id_moves)
        done = min(len(self._id_log), n_id) + self.index
        return min(1.0, done / (n_id + len(self.poses)))

    def cancel(self) -> None:
        self.cancelled = True

    def step(self, obs: Observation) -> CycleResult:
        t_start, cpu_start = time.perf_counter(), time.thread_time()
        theta = np.asarray(obs.encoders, dtype=np.float64)
        zero = np.zeros(3)
        dets = tuple(
            self.detector.detect(f, hint) for f, hint in zip(obs.frames, self._hints, strict=True)
        )
        self._hints = [d.disc.uv for d in dets]
        if self.done:
            return _result(obs, dets, zero, "pre-plan done", t_start, cpu_start, LoopState.IDLE)
        if len(self._id_log) < len(self._id_moves):
            q_dot, message = self._identification_step(obs, theta, dets)
            return _result(obs, dets, q_dot, message, t_start, cpu_start)
        goal = self.goals[self.index]
        err = goal - theta
        self._cycles_here += 1
        near = np.max(np.abs(err)) < self.tolerance_rad
        still = self._last_theta is not None and np.max(np.abs(theta - self._last_theta)) < 1e-5
        # still after a correction acted: friction holds the robot (the class docstring)
        if self._since_correction is not None:
            self._since_correction += 1
        stuck = (
            self._since_correction is not None
            and self._since_correction >= 2
            and still
            and np.max(np.abs(err)) < self.stuck_tolerance_rad
        )
        self._last_theta = theta
        q_dot = zero
        if self._move_left == 0 and self._cycles_here == 1 and not near:
            # A planned move: constant joint speeds that cover the distance in whole
            # periods (the servo lag delays the motion but keeps its integral).
            cycles = max(2, int(np.ceil(np.max(np.abs(err)) / (self.cruise_speed * self.period_s))))
            self._move = err / (cycles * self.period_s)
            self._move_left = cycles
        if self._move_left > 0:
            self._move_left -= 1
            q_dot = self._move
        elif self._hold or ((near or stuck) and still):
            if not self._hold and not (self._sample(theta, dets) and self._holding_here()):
                self._next_pose()  # sampled (or skipped, not seen): no hold here
            else:
                self._hold.append(_held(dets))
                if len(self._hold) >= self.noise_frames:
                    self._holds.append(np.stack(self._hold))
                    self._next_pose()
        elif self._cycles_here > self.max_cycles_per_pose:
            self.skipped += 1
            self.index += 1
            self._cycles_here = 0
            self._since_correction = None
        elif not near and still and (self._since_correction is None or self._since_correction >= 2):
            # a correction; the next waits for it to act (one period: the loop's latency)
            q_dot, _ = saturate(self.joint_gain * err, self.max_joint_speed)
            self._since_correction = 0
        s = (
            np.concatenate([d.disc.uv for d in dets if d.disc.uv is not None])
            if all(d.disc.uv is not None for d in dets)
            else None
        )
        message = f"pre-plan pose {self.index}/{len(self.poses)}"
        return _result(obs, dets, q_dot, message, t_start, cpu_start, s=s)

    def _sample(self, theta: FloatArray, dets: tuple[FrameDetections, ...]) -> bool:
        """Record the pose's sample: where the robot *is* (nominal FK of the encoders),
        not the goal, and the disc in every camera; False (counted as skipped) where a
        camera does not see the disc."""
        if all(d.disc.uv is not None for d in dets):
            self._X.append(forward_kinematics(theta, self.geom))
            self._uv.append(np.stack([d.disc.uv for d in dets if d.disc.uv is not None]))
            return True
        self.skipped += 1
        return False

    def _next_pose(self) -> None:
        self._hold = []
        self.index += 1
        self._cycles_here = 0
        self._since_correction = None

    def _holding_here(self) -> bool:
        """This pose is one where the robot holds still for the noise's frames."""
        return self.noise_frames > 0 and self.index % self.noise_every == 0

    def _identification_step(
        self, obs: Observation, theta: FloatArray, dets: tuple[FrameDetections, ...]
    ) -> tuple[FloatArray, str]:
        """One cycle of the identification steps: log, then the next step's command and
        the message."""
        q_dot = self._id_moves[len(self._id_log)].copy()
        uv = np.stack([d.disc.uv if d.disc.uv is not None else np.full(2, np.nan) for d in dets])
        stamp = float(np.mean(obs.frame_times))
        self._id_log.append((obs.t, theta, q_dot, stamp, uv))
        self._unsent = True
        return q_dot, f"identifying the loop: step {len(self._id_log)}/{len(self._id_moves)}"

    def sent(self, q_dot: ArrayLike) -> None:
        """The command the rig was actually sent this cycle, shape (3,), rad/s, when a
        safety filter between this runner and the drives changed it (the console's
        supervisor ramps the identification's steps at its acceleration limit). The
        identification fits the loop to what the drives received: logging the step it
        asked for instead put the default drive's 30 rad/s² at 21."""
        if self._unsent:
            t, theta, _, stamp, uv = self._id_log[-1]
            self._id_log[-1] = (t, theta, np.array(q_dot, dtype=np.float64), stamp, uv)
            self._unsent = False

    def log(self) -> PreplanLog:
        """What the pre-plan recorded so far, for :func:`fit_preplan`."""
        if self._id_log:
            t, theta, cmd, stamps, uv_log = (
                np.asarray(v, dtype=np.float64) for v in zip(*self._id_log, strict=True)
            )
            steps: IdentificationLog | None = IdentificationLog(t, theta, cmd, stamps, uv_log)
        else:
            steps = None
        X = np.asarray(self._X, dtype=np.float64).reshape(-1, 3)
        if self._uv:
            uv = np.asarray(self._uv, dtype=np.float64).transpose(1, 0, 2)
        else:
            uv = np.zeros((self.n_cameras, 0, 2))
        holds = np.stack(self._holds) if self._holds else None
        return PreplanLog(self.geom, self.period_s, X, uv, steps, holds)

    def samples(self, rig_id: str, camera_ids: Sequence[str]) -> PreplanSamples:
        """The finished pre-plan's samples, fitted here (:func:`fit_preplan` of
        :meth:`log`)."""
        return fit_preplan(self.log(), rig_id, camera_ids)


@dataclass(frozen=True)
class IdentificationLog:
    """The identification steps as the pre-plan logged them, one row per cycle.

    Attributes:
        t: the cycles' times, shape (n,), s.
        theta: encoder readings, shape (n, 3), rad.
        cmd: the joint speeds commanded, shape (n, 3), rad/s.
        stamps: the frames' capture times, shape (n,), s.
        uv: the disc in each camera, shape (n, n_cameras, 2), px (NaN where not seen).
    """

    t: FloatArray
    theta: FloatArray
    cmd: FloatArray
    stamps: FloatArray
    uv: FloatArray


@dataclass(frozen=True)
class PreplanLog:
    """Everything a pre-plan recorded and its fit needs: plain arrays and the nominal
    model, so that it can be fitted in another process (the console does, to keep its
    control loop cycling).

    Attributes:
        geom: the nominal model.
        period_s: the control period, s.
        X: the grid samples, nominal FK of the encoders, shape (N, 3), mm.
        uv: the disc at each sample, shape (n_cameras, N, 2), px.
        steps: the identification steps, or None (a pre-plan run without them).
        holds: the frames held still for the noise, shape (poses, frames, n_cameras, 6):
            disc u, v (px), area (px²), ring u, v, area, NaN where not seen; or None.
    """

    geom: DeltaGeometry
    period_s: float
    X: FloatArray
    uv: FloatArray
    steps: IdentificationLog | None
    holds: FloatArray | None = None


def _identify(log: PreplanLog) -> tuple[LoopModel | None, str]:
    """The loop from the logged identification steps, through view parameters fitted
    to the grid samples. Returns (model, "") or (None, why not)."""
    steps = log.steps
    if steps is None:
        return None, "the pre-plan ran without identification steps"
    try:
        Ps = [fit_view_parameters(log.X, log.uv[c]) for c in range(log.uv.shape[0])]
        loop = identify_loop(
            steps.t, steps.theta, steps.cmd, steps.stamps, steps.uv, Ps, log.geom, log.period_s
        )
    except ValueError as exc:
        return None, f"loop not identified: {exc}"
    return loop, ""


def fit_preplan(
    log: PreplanLog, rig_id: str, camera_ids: Sequence[str], created: str | None = None
) -> PreplanSamples:
    """A finished pre-plan's samples, with the loop identified from its steps.

    Args:
        log: what the pre-plan recorded (:meth:`PreplanRunner.log`).
        rig_id: the rig that ran it.
        camera_ids: its cameras, in the order of ``log.uv``.
        created: ISO 8601 time of collection (default: now).

    Raises:
        ValueError: the pre-plan recorded no samples, or too few to be used.
    """
    if log.X.shape[0] == 0:
        raise ValueError("the pre-plan recorded no samples")
    loop, note = _identify(log)
    noise = None
    if log.holds is not None:
        h = log.holds.transpose(2, 0, 1, 3)  # (cameras, poses, frames, 6)
        noise = identify_noise(h[..., 0:2], h[..., 2], h[..., 3:5], h[..., 5])
    return PreplanSamples(
        X=log.X,
        uv=log.uv,
        rig_id=rig_id,
        camera_ids=tuple(camera_ids),
        created=created or datetime.now(UTC).isoformat(timespec="seconds"),
        loop=loop,
        loop_note=note,
        noise=noise,
    )
