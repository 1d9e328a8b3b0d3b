"""What the recorder (:mod:`csm_console.app.recorder`) writes, and how its snapshots'
encodings reach it.

- :class:`RecordingFile`: one MCAP file being written — its channels, as Foxglove's
  published schemas (the recorder's module docstring lists them), one recorded cycle's
  messages on each, and the chunking and flushes that leave a crash at most the last
  second to lose.
- :class:`EncodedFrames`: the JPEGs and telemetry JSON the frame publisher encoded for
  each snapshot, handed over from the publisher's thread to the recorder's (no second
  encode); :func:`encode_snapshot` encodes one the publisher skipped.
"""

from __future__ import annotations

import json
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import cv2
import numpy as np
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
from foxglove_schemas_protobuf.PointsAnnotation_pb2 import PointsAnnotation
from google.protobuf import descriptor_pb2
from google.protobuf.descriptor import Descriptor, FileDescriptor
from mcap.writer import CompressionType, Writer

from csm_console.app.snapshot import Snapshot, telemetry_json

__all__ = [
    "CHUNK_BYTES",
    "FLUSH_INTERVAL_S",
    "TELEMETRY_TOPIC",
    "Encoded",
    "EncodedFrames",
    "RecordingFile",
    "encode_snapshot",
    "file_descriptor_set",
]

TELEMETRY_TOPIC = "/console/telemetry"
CHUNK_BYTES = 512 * 1024  # a chunk is written out once it holds this much, bytes
FLUSH_INTERVAL_S = 1.0  # …or once it is this old, s: what a crash can lose at most
_JSON_OBJECT = json.dumps({"type": "object"}).encode()


def file_descriptor_set(desc: Descriptor) -> bytes:
    """The serialized ``FileDescriptorSet`` of a protobuf message and its imports (an
    MCAP ``protobuf`` schema)."""
    fds = descriptor_pb2.FileDescriptorSet()
    seen: set[str] = set()

    def add(fd: FileDescriptor) -> None:
        if fd.name in seen:
            return
        seen.add(fd.name)
        for dep in fd.dependencies:
            add(dep)
        fd.CopyToProto(fds.file.add())

    add(desc.file)
    data: bytes = fds.SerializeToString()
    return data


def _vec(x: np.ndarray | None) -> list[float] | None:
    if x is None or not np.all(np.isfinite(x)):
        return None
    return [float(v) for v in x]


def _stamp(msg: Any, t_ns: int) -> None:
    msg.timestamp.seconds, msg.timestamp.nanos = divmod(t_ns, 1_000_000_000)


def _points(
    msg: ImageAnnotations, t_ns: int, uv: Any, rgba: tuple[float, ...], size: float
) -> None:
    p = msg.points.add()
    _stamp(p, t_ns)
    p.type = PointsAnnotation.Type.POINTS
    q = p.points.add()
    q.x, q.y = float(uv[0]), float(uv[1])
    p.outline_color.r, p.outline_color.g, p.outline_color.b, p.outline_color.a = rgba
    p.thickness = size


@dataclass(frozen=True)
class Encoded:
    """What the publisher encoded for one snapshot."""

    telemetry: bytes  # the /ws/telemetry JSON
    jpegs: list[bytes]  # per camera


class RecordingFile:
    """One open MCAP file and its channel ids."""

    def __init__(
        self, path: Path, camera_ids: tuple[str, ...], metadata: dict[str, dict[str, str]]
    ) -> None:
        self.path = path
        self.cycles = 0
        self.started = time.time()
        self._flushed = time.monotonic()
        self._fh: IO[bytes] = path.open("wb")
        w = self.writer = Writer(self._fh, chunk_size=CHUNK_BYTES, compression=CompressionType.NONE)
        w.start(profile="", library="csm-console")
        proto = {
            cls: w.register_schema(
                cls.DESCRIPTOR.full_name, "protobuf", file_descriptor_set(cls.DESCRIPTOR)
            )
            for cls in (CompressedImage, ImageAnnotations, FrameTransform)
        }

        def json_channel(topic: str, name: str) -> int:
            schema = w.register_schema(name, "jsonschema", _JSON_OBJECT)
            return w.register_channel(topic, "json", schema)

        self.images = [
            w.register_channel(f"/camera/{cid}/image", "protobuf", proto[CompressedImage])
            for cid in camera_ids
        ]
        self.annotations = [
            w.register_channel(f"/camera/{cid}/annotations", "protobuf", proto[ImageAnnotations])
            for cid in camera_ids
        ]
        self.tf = w.register_channel("/tf", "protobuf", proto[FrameTransform])
        self.joint_state = json_channel("/robot/joint_state", "csm.JointState")
        self.joint_command = json_channel("/robot/joint_command", "csm.JointCommand")
        self.image = json_channel("/csm/image", "csm.ImageError")
        self.error_3d = json_channel("/csm/error_3d", "csm.Error3D")
        self.telemetry = json_channel(TELEMETRY_TOPIC, "csm.Telemetry")
        for name, data in metadata.items():
            w.add_metadata(name, data)

    def write(self, snap: Snapshot, encoded: Encoded, camera_ids: tuple[str, ...]) -> None:
        jpegs = encoded.jpegs
        t_ns = int(snap.captured_at * 1e9)
        w = self.writer

        def put(channel: int, data: bytes) -> None:
            w.add_message(channel, log_time=t_ns, data=data, publish_time=t_ns, sequence=snap.seq)

        def put_json(channel: int, obj: object) -> None:
            put(channel, json.dumps(obj, allow_nan=False).encode())

        per_camera = []
        for c, (view, cid) in enumerate(zip(snap.cameras, camera_ids, strict=True)):
            img = CompressedImage(frame_id=cid, data=jpegs[c], format="jpeg")
            _stamp(img, t_ns)
            put(self.images[c], img.SerializeToString())
            ann = ImageAnnotations()
            dets = view.detections
            if dets is not None and dets.disc.uv is not None:
                _points(ann, t_ns, dets.disc.uv, (0.2, 0.9, 0.3, 1.0), 10.0)
            if dets is not None and dets.ring.uv is not None:
                _points(ann, t_ns, dets.ring.uv, (1.0, 0.3, 0.3, 1.0), 10.0)
            if _vec(view.s_star) is not None:
                _points(ann, t_ns, view.s_star, (1.0, 0.85, 0.1, 1.0), 14.0)
            if _vec(view.plan_uv) is not None:  # the intercept plan's meeting point
                _points(ann, t_ns, view.plan_uv, (0.75, 0.45, 1.0, 1.0), 8.0)
            put(self.annotations[c], ann.SerializeToString())
            per_camera.append(
                {
                    "camera": cid,
                    "s_px": _vec(view.s),
                    "s_star_px": _vec(view.s_star),
                    "plan_px": _vec(view.plan_uv),
                    "e_px": _vec(view.e),
                    "e_norm_px": None
                    if view.e is None or _vec(view.e) is None
                    else float(np.linalg.norm(view.e)),
                }
            )
        put_json(self.joint_state, {"seq": snap.seq, "t_s": snap.t, "theta_rad": _vec(snap.theta)})
        put_json(self.joint_command, {"seq": snap.seq, "q_dot_rad_s": _vec(snap.q_dot)})
        put_json(self.image, {"seq": snap.seq, "state": snap.state, "cameras": per_camera})
        true, vms = snap.err_true_mm, snap.err_vms_mm
        put_json(
            self.error_3d,
            {
                "true_mm": true if true is not None and np.isfinite(true) else None,
                "vms_mm": vms if vms is not None and np.isfinite(vms) else None,
                "target_mm": _vec(snap.target_mm),
                "p_mm": _vec(snap.p_mm),
            },
        )
        tf = FrameTransform(parent_frame_id="base", child_frame_id="end_effector")
        _stamp(tf, t_ns)
        p = _vec(snap.p_mm)
        if p is not None:
            tf.translation.x, tf.translation.y, tf.translation.z = (v / 1e3 for v in p)
        tf.rotation.w = 1.0
        put(self.tf, tf.SerializeToString())
        put(self.telemetry, encoded.telemetry)
        self.cycles += 1
        if time.monotonic() - self._flushed >= FLUSH_INTERVAL_S:
            self.flush()

    def flush(self) -> None:
        """Write the chunk in progress out to the operating system (a crash after this
        loses nothing before it)."""
        self.writer.flush()  # type: ignore[no-untyped-call]
        self._flushed = time.monotonic()

    @property
    def size(self) -> int:
        """Bytes written out so far."""
        return self._fh.tell()

    def close(self) -> int:
        """Finish the file (its summary and footer); its size, bytes."""
        self.writer.finish()  # type: ignore[no-untyped-call]
        self._fh.close()
        return self.path.stat().st_size

    def abandon(self) -> None:
        """Close the file without finishing it (it could not be written): what was
        flushed stays readable, as after a crash."""
        try:
            self._fh.close()
        except OSError:
            pass


class EncodedFrames:
    """The publisher's encodings of the latest snapshots, by seq: put on the publisher's
    thread, taken on the recorder's."""

    def __init__(self) -> None:
        self._jpegs: OrderedDict[int, Encoded] = OrderedDict()
        self._published = 0  # the newest seq the publisher has encoded
        self._cond = threading.Condition()

    def put(self, seq: int, jpegs: Encoded, keep: int) -> None:
        """Snapshot ``seq``'s encodings; beyond ``keep`` of them the oldest go."""
        with self._cond:
            self._jpegs[seq] = jpegs
            while len(self._jpegs) > keep:
                self._jpegs.popitem(last=False)
            self._published = seq
            self._cond.notify_all()

    def take(self, seq: int) -> Encoded | None:
        """Snapshot ``seq``'s encodings, once the publisher is that far (waiting 0.5 s at
        most), or None if it skipped it; the older ones go."""
        with self._cond:
            self._cond.wait_for(lambda: self._published >= seq, timeout=0.5)
            jpegs = self._jpegs.pop(seq, None)
            for old in [k for k in self._jpegs if k < seq]:
                del self._jpegs[old]
        return jpegs


def encode_snapshot(snap: Snapshot, jpeg_quality: int) -> Encoded:
    """``snap``'s telemetry JSON and JPEGs (one per camera), for a snapshot the publisher
    did not encode."""
    out = Encoded(json.dumps(telemetry_json(snap)).encode(), [])
    for view in snap.cameras:
        ok, buf = cv2.imencode(".jpg", view.frame, [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality])
        if not ok:
            raise RuntimeError("JPEG encoding failed")
        out.jpegs.append(buf.tobytes())
    return out
