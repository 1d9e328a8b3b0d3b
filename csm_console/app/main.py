"""The console app: ``create_app(settings)`` with a lifespan that starts and stops the
runtime (control loop), the frame publisher and the viser view."""

from __future__ import annotations

import asyncio
import dataclasses
import gc
import json
import logging
import sys
import threading
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from datetime import UTC, datetime
from importlib import resources
from pathlib import Path

from fastapi import FastAPI, Request
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import HTMLResponse, JSONResponse
from fastapi.staticfiles import StaticFiles
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from csm_console.app.access import ControlLease, LeaseMonitor
from csm_console.app.edge import protect
from csm_console.app.recorder import Recorder
from csm_console.app.replay_servers import ReplayServers
from csm_console.app.routes import (
    control,
    jog,
    mjpeg,
    preplan,
    recording,
    session,
    status,
    trials,
    ws,
)
from csm_console.app.runtime import ConflictError, Runtime
from csm_console.app.scene import SceneView
from csm_console.app.settings import Settings
from csm_console.app.snapshot import StopReason
from csm_console.app.streams import Publisher
from csm_console.app.viser_guard import viser_host_check
from csm_console.controller.arrays import FloatArray
from csm_console.controller.control.preplan import PreplanSamples
from csm_console.controller.math.camera_space import (
    CameraPose,
    camera_pose_from_view_parameters,
    fit_view_parameters,
)
from csm_console.controller.math.validation import InputError
from csm_console.controller.sim.camera_model import camera_pose_from_pinhole

__all__ = ["create_app", "frontend_dir"]

log = logging.getLogger(__name__)
SCENE_RATE_HZ = 20.0


def frontend_dir() -> Path:
    """The browser UI to serve: the copy inside an installed wheel (``csm_console/app/_frontend``,
    made by the build), else the ``frontend/`` folder of the checkout this package runs
    from (a source tree or an editable install, which then serves the live files).

    Raises:
        FileNotFoundError: neither exists (a wheel built without its UI).
    """
    packaged = resources.files("csm_console.app").joinpath("_frontend")
    if isinstance(packaged, Path) and (packaged / "index.html").is_file():
        return packaged
    checkout = Path(__file__).resolve().parents[2] / "frontend"
    if (checkout / "index.html").is_file():
        return checkout
    raise FileNotFoundError(
        f"the console's UI is missing: neither {packaged} nor {checkout} holds index.html "
        "(reinstall csm-console from a complete wheel)"
    )


def _fitted_cameras(runtime: Runtime, samples: PreplanSamples) -> list[CameraPose]:
    """Camera poses estimated from the pre-plan's view parameters (real cameras are
    uncalibrated: this is the only pose the console knows)."""
    w, h = runtime.setup.image_size
    centre = runtime.geom.workspace_center
    return [
        camera_pose_from_view_parameters(
            fit_view_parameters(samples.X, samples.uv[c]), w, h, cid, toward_mm=centre
        )
        for c, cid in enumerate(runtime.camera_ids)
    ]


def _drive_scene(runtime: Runtime, scene: SceneView, closing: threading.Event) -> None:
    """Draw the newest snapshot in the viser view at up to SCENE_RATE_HZ; show the
    pre-plan samples whenever another set is loaded."""
    seq = 0
    samples = None
    while not closing.is_set():
        snap = runtime.wait_snapshot(seq, timeout=0.2)
        if snap is None:
            continue
        seq = snap.seq
        try:
            if runtime.samples is not samples:
                samples = runtime.samples
                scene.set_preplan(samples.X if samples is not None else None)
                if samples is not None and runtime.setup.true_cameras is None:
                    scene.set_cameras(_fitted_cameras(runtime, samples))
            scene.draw(snap)
        except Exception:
            log.exception("viser view: drawing snapshot %d failed", seq)
        closing.wait(1.0 / SCENE_RATE_HZ)


def _start_scene(app: FastAPI, settings: Settings, runtime: Runtime) -> None:
    def on_target_mm(point_mm: FloatArray) -> None:
        runtime.call(lambda: runtime.targets.propose(point_mm))

    # viser has no notion of roles: its gizmo only *proposes* a target, which the
    # operator holding the control lease applies from the console
    with viser_host_check(settings):  # viser's port checks Host and Origin as ours do
        scene = SceneView(
            runtime.geom, host=settings.host, port=settings.viser_port, on_target_mm=on_target_mm
        )
    if runtime.setup.true_cameras is not None:
        scene.set_cameras(
            [
                camera_pose_from_pinhole(cam, cid)
                for cam, cid in zip(runtime.setup.true_cameras, runtime.camera_ids, strict=True)
            ]
        )
    closing = threading.Event()
    thread = threading.Thread(
        target=_drive_scene, args=(runtime, scene, closing), name="viser-view", daemon=True
    )
    thread.start()
    app.state.scene = scene
    app.state.scene_stop = (closing, thread)
    host = "127.0.0.1" if settings.host in ("0.0.0.0", "::") else settings.host
    app.state.viser_url = f"http://{host}:{scene.port}"


def _recorder(runtime: Runtime, settings: Settings) -> Recorder | None:
    """The MCAP recorder of trials (None: ``record_trials`` is off)."""
    if not settings.record_trials:
        return None

    def metadata(trial_id: int | None) -> dict[str, dict[str, str]]:
        trial = runtime.store.get_trial(trial_id) if trial_id is not None else None
        config = trial["config"] if trial else runtime.control.model_dump()
        rig = trial["rig"] if trial else {"id": runtime.rig_id, "kind": runtime.setup.kind}
        text = {k: json.dumps(v) if not isinstance(v, str) else v for k, v in config.items()}
        return {
            "controller": text,
            "rig": {k: json.dumps(v) if not isinstance(v, str) else v for k, v in rig.items()},
            "recording": {
                "trial_id": "" if trial_id is None else str(trial_id),
                "protocol": trial["protocol"] if trial else "free",
                "params": json.dumps(trial["params"]) if trial else "{}",
                "camera_ids": json.dumps(list(runtime.camera_ids)),
                "image_size_px": json.dumps(list(runtime.setup.image_size)),
                "period_s": str(runtime.period_s),
            },
            # the nominal geometry the 3D view draws the robot through (replay)
            "geometry": {
                f.name: json.dumps(getattr(runtime.geom, f.name))
                for f in dataclasses.fields(runtime.geom)
                if f.init
            },
        }

    return Recorder(
        Path(settings.data_dir) / "recordings",
        tuple(runtime.camera_ids),
        metadata,
        max_total_bytes=int(settings.recordings_max_mb * 1e6),
        queue_size=settings.recording_queue,
        jpeg_quality=settings.jpeg_quality,
        space_refusal=runtime.disk.refusal_now,
    )


class ServerErrors:
    """ASGI middleware: an exception no handler claimed is a bug of the console, not of
    the request. Log it with its traceback and answer 500 with a pointer to the log
    (an operator action that fails this way also latches a fault in the runtime, so it
    never moves the robot)."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        started = False

        async def send_tracked(message: Message) -> None:
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        try:
            await self.app(scope, receive, send_tracked)
        except Exception as exc:
            log.exception("%s %s failed", scope.get("method"), scope.get("path"))
            if started:  # too late for a status code: the server closes the response
                raise
            detail = f"internal error ({type(exc).__name__}); see the console's log"
            await JSONResponse({"detail": detail}, status_code=500)(scope, receive, send)


def _halt_on_expiry(runtime: Runtime, lease: ControlLease) -> Callable[[str], None]:
    def halt(holder: str) -> None:
        log.warning("control lease of %r expired (no heartbeat): halting the robot", holder)
        at = datetime.now(UTC).isoformat(timespec="seconds")
        reason = StopReason("lease_expired", at, holder=holder, timeout_s=lease.timeout_s)
        try:
            runtime.call(lambda: runtime.motion.stop(reason))
        except (ConflictError, TimeoutError) as exc:
            log.error("halting the robot after the lease expired failed: %s", exc)

    return halt


def create_app(settings: Settings | None = None) -> FastAPI:
    """The FastAPI app on the simulated rig described by ``settings``."""
    settings = settings or Settings()
    lease = ControlLease(settings.lease_timeout_s)

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        # A full collection of the heap the console has built (the modules, the rig, the
        # pre-plan) holds the GIL about as long as a hardware rig's bus thread may go
        # silent (the servos' bus watchdog and the link timeout are 100 ms; measured in
        # docs/hardware-dynamixel.md). Those objects live as long as the console: they are
        # taken out of the collector's reach, collected once before any rig runs, so a full
        # collection walks only what came after.
        gc.collect()
        gc.freeze()
        # The loop thread shares the GIL with the web and viser threads; at CPython's
        # default 5 ms switch interval it may wait that long each time it needs the GIL
        # back. With the CPU contended a shorter interval keeps the loop's p99 from
        # growing with the number of viewers (docs/reports/2026-12-12-console-bench.md).
        switch_interval = sys.getswitchinterval()
        sys.setswitchinterval(settings.gil_switch_interval_s)
        try:
            runtime = Runtime(settings)
        except (ValueError, OSError, TimeoutError) as exc:  # a bad rig, an absent robot
            log.error("the console cannot start on its rig: %s", exc)
            sys.setswitchinterval(switch_interval)
            gc.unfreeze()
            raise
        gc.freeze()  # the rig and the pre-plan too (cheap: no collection)
        publisher = Publisher(runtime, settings.jpeg_quality)
        publisher.bind(asyncio.get_running_loop())
        recorder = _recorder(runtime, settings)
        if recorder is not None:
            publisher.on_encoded.append(recorder.encoded)
            runtime.add_listener(recorder.offer)
            recorder.start()
        app.state.runtime = runtime
        app.state.publisher = publisher
        app.state.recorder = recorder
        app.state.replays = ReplayServers(
            settings.host, viser=settings.viser, viser_port=settings.viser_port
        )
        app.state.viser_url = None
        app.state.scene = None
        runtime.start()
        publisher.start()
        # a lease whose heartbeats stop halts the robot (category-1 stop, latched)
        lease.on_expire = _halt_on_expiry(runtime, lease)
        monitor = LeaseMonitor(lease, interval_s=min(0.1, settings.lease_timeout_s / 5))
        monitor.start()
        if settings.viser:
            _start_scene(app, settings, runtime)
        try:
            yield
        finally:
            monitor.close()
            lease.on_expire = None
            if app.state.scene is not None:
                closing, thread = app.state.scene_stop
                closing.set()
                thread.join(timeout=5.0)
                app.state.scene.close()
            publisher.close()
            runtime.close()
            if recorder is not None:
                recorder.close()
            app.state.replays.close()
            sys.setswitchinterval(switch_interval)
            gc.unfreeze()

    app = FastAPI(
        title="csm-console",
        version="0.1.0",
        summary="Velocity-based camera-space manipulation of a Delta robot (Loredo et al. 2022)",
        lifespan=lifespan,
        docs_url=None,
        redoc_url=None,
    )
    app.state.settings = settings
    app.state.lease = lease
    # body limits, Host (DNS rebinding), Origin and cross-site (CSRF), rate limits, streams
    protect(app, settings, lease)
    app.add_middleware(ServerErrors)  # outermost (added last): the guard's own bugs too
    for module in (status, session, preplan, control, jog, trials, recording, ws, mjpeg):
        app.include_router(module.router)

    @app.exception_handler(ConflictError)
    async def conflict(request: Request, exc: ConflictError) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=409)

    # only the project's input errors are the client's fault (pydantic's request
    # validation is FastAPI's own 422); any other exception is a bug (ServerErrors: 500)
    @app.exception_handler(InputError)
    async def invalid(request: Request, exc: InputError) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=422)

    @app.exception_handler(TimeoutError)
    async def timeout(request: Request, exc: TimeoutError) -> JSONResponse:
        return JSONResponse(
            {"detail": "the control loop did not answer in time; check the console's log"},
            status_code=503,
        )

    @app.get("/docs", include_in_schema=False)
    async def docs() -> HTMLResponse:
        """Swagger UI from local assets (an offline lab network has no CDN)."""
        return get_swagger_ui_html(
            openapi_url="/openapi.json",
            title="csm-console API",
            swagger_js_url="/vendor/swagger-ui-bundle.js",
            swagger_css_url="/vendor/swagger-ui.css",
            swagger_favicon_url="/vendor/favicon-32x32.png",
        )

    app.mount("/", StaticFiles(directory=frontend_dir(), html=True), name="frontend")
    return app
