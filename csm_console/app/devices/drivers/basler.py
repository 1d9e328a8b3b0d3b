"""Basler (GenICam) cameras through pypylon (the extra ``[basler]``):
``[[cameras]] kind = "pylon"``, also spelled ``"basler"``
(:class:`~csm_console.controller.hardware.basler_camera.BaslerCamera`,
docs/hardware-basler.md)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from csm_console.app.devices.registry import (
    CameraDriver,
    CameraSection,
    CameraStatus,
    Positive,
    register_camera,
)
from csm_console.controller.hardware.basler_camera import BaslerCamera, BaslerSettings
from csm_console.controller.hardware.camera import Camera

__all__ = ["BaslerCameraSection", "BaslerCameraStatus"]


class BaslerCameraSection(CameraSection):
    """A ``[[cameras]]`` table of a Basler camera
    (:class:`~csm_console.controller.hardware.basler_camera.BaslerSettings`)."""

    kind: Literal["pylon", "basler"] = Field(
        description="pylon (or basler): a Basler camera through pypylon (extra [basler])"
    )
    serial_number: str | None = Field(None, description="basler: open by serial number")
    user_name: str | None = Field(None, description="basler: or by user-defined name")
    offset_x: int = Field(0, ge=0, description="basler: ROI left, px")
    offset_y: int = Field(0, ge=0, description="basler: ROI top, px")
    exposure_us: Positive | None = Field(None, description="basler: ExposureTime, µs")
    gain_db: float | None = Field(None, ge=0, le=48, allow_inf_nan=False)
    trigger: Literal["free", "hardware"] = Field("free", description="basler: trigger mode")
    trigger_line: str = Field("Line1", description="basler: hardware trigger input")
    trigger_edge: Literal["RisingEdge", "FallingEdge"] = "RisingEdge"
    emulator_images: str | None = Field(
        None, description="basler, pylon's emulation only: an image file or folder to deliver"
    )


class BaslerCameraStatus(CameraStatus):
    """A camera's health plus the Basler camera's own counters
    (:class:`~csm_console.controller.hardware.basler_camera.BaslerStatus`)."""

    model: str | None = Field(description="the camera's model name")
    serial_number: str | None
    block_id_gaps: int = Field(description="frames missing from the block IDs")
    device_removals: int = Field(description="times the camera disappeared")
    timestamp_offset_s: float | None = Field(description="host − camera time, s")
    timestamp_drift: float | None = Field(description="that offset's drift, s/s")


def _open(section: BaslerCameraSection) -> Camera:
    camera = BaslerCamera(
        BaslerSettings(
            serial_number=section.serial_number,
            user_name=section.user_name,
            width=section.width,
            height=section.height,
            offset_x=section.offset_x,
            offset_y=section.offset_y,
            exposure_us=section.exposure_us,
            gain_db=section.gain_db,
            fps=section.fps,
            trigger=section.trigger,
            trigger_line=section.trigger_line,
            trigger_edge=section.trigger_edge,
            emulator_images=section.emulator_images,
        ),
        name=section.id,
    )
    camera.start()
    return camera


def _ready(camera: Camera) -> None:
    """A Basler camera opens in its grab thread: let it connect."""
    camera.wait_frame(timeout=5.0)


register_camera(
    CameraDriver(
        kind="pylon",
        aliases=("basler",),
        section=BaslerCameraSection,
        status=BaslerCameraStatus,
        open=_open,
        ready=_ready,
    )
)
