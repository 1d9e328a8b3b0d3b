"""FastAPI dependencies: the runtime and the publisher of the running app."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Request

from csm_console.app.recorder import Recorder
from csm_console.app.runtime import Runtime
from csm_console.app.streams import Publisher

__all__ = ["PublisherDep", "RecorderDep", "RuntimeDep"]


def get_runtime(request: Request) -> Runtime:
    runtime: Runtime = request.app.state.runtime
    return runtime


def get_publisher(request: Request) -> Publisher:
    publisher: Publisher = request.app.state.publisher
    return publisher


RuntimeDep = Annotated[Runtime, Depends(get_runtime)]
PublisherDep = Annotated[Publisher, Depends(get_publisher)]


def get_recorder(request: Request) -> Recorder | None:
    recorder: Recorder | None = getattr(request.app.state, "recorder", None)
    return recorder


RecorderDep = Annotated[Recorder | None, Depends(get_recorder)]
