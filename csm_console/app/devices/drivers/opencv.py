"""OpenCV cameras (``cv2.VideoCapture``: a device, a video file or a URL):
``[[cameras]] kind = "opencv"``, the default kind
(:class:`~csm_console.controller.hardware.opencv_camera.OpenCVCamera`)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from csm_console.app.devices.registry import (
    CameraDriver,
    CameraSection,
    CameraStatus,
    register_camera,
)
from csm_console.controller.hardware.camera import Camera
from csm_console.controller.hardware.opencv_camera import CameraSettings, OpenCVCamera

__all__ = ["OpenCVCameraSection", "OpenCVCameraStatus"]


class OpenCVCameraSection(CameraSection):
    """A ``[[cameras]]`` table of an OpenCV camera
    (:class:`~csm_console.controller.hardware.opencv_settings.CameraSettings`)."""

    kind: Literal["opencv"] = Field(
        "opencv",
        description="opencv (the default): cv2.VideoCapture on a device index, a device "
        "path, a video file or a URL",
    )
    source: int | str | None = Field(
        None, description="opencv: device index, /dev/videoN, a video file or a URL"
    )
    exposure: float | None = Field(None, allow_inf_nan=False)
    loop: bool = Field(False, description="video file: replay in a loop")

    def check(self) -> None:
        if self.source is None:
            raise ValueError(f"camera {self.id!r}: an opencv camera needs a source")


class OpenCVCameraStatus(CameraStatus):
    """An OpenCV camera's health: what every camera reports."""


def _open(section: OpenCVCameraSection) -> Camera:
    assert section.source is not None  # OpenCVCameraSection.check
    camera = OpenCVCamera(
        CameraSettings(
            source=section.source,
            width=section.width,
            height=section.height,
            fps=section.fps,
            exposure=section.exposure,
            loop=section.loop,
        )
    )
    camera.start()
    return camera


register_camera(
    CameraDriver(
        kind="opencv",
        section=OpenCVCameraSection,
        status=OpenCVCameraStatus,
        open=_open,
        default=True,
    )
)
