"""Fitting a finished pre-plan in a worker process, beside the control loop.

The fit (the view parameters of every camera, then the loop identification) takes about
half a second of CPU. Inside the loop's cycle it would stop the cycles for that long: the
drives' bus watchdog and the stale-frame rule need them to go on. A thread would share
Python's GIL with the loop and the drives' I/O, so the fit runs in a process of its own,
as the pure function :func:`csm_console.controller.control.preplan.fit_preplan` of the logged
arrays.
"""

from __future__ import annotations

import logging
import multiprocessing
from collections.abc import Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool

from csm_console.controller.control.preplan import PreplanLog, PreplanSamples, fit_preplan

__all__ = ["PreplanFitError", "PreplanFitter"]

log = logging.getLogger(__name__)


class PreplanFitError(Exception):
    """The fit did not give samples; the message says why, for the operator."""


class PreplanFitter:
    """At most one pre-plan fit at a time, in a worker process started on first use.

    Owned by the control loop's thread: :meth:`submit`, :meth:`result` and
    :meth:`discard` are called there, :meth:`close` once the loop has ended.
    """

    def __init__(self) -> None:
        self._pool: ProcessPoolExecutor | None = None
        self._job: Future[PreplanSamples] | None = None

    @property
    def pending(self) -> bool:
        """A fit was submitted and its result not yet taken."""
        return self._job is not None

    def submit(self, log: PreplanLog, rig_id: str, camera_ids: Sequence[str]) -> None:
        """Start fitting ``log`` (see :func:`fit_preplan`); replaces a pending fit."""
        self.discard()
        if self._pool is None:
            # spawn: a fresh interpreter, nothing inherited from the console's threads
            self._pool = ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"))
        self._job = self._pool.submit(fit_preplan, log, rig_id, tuple(camera_ids))

    def result(self) -> PreplanSamples | None:
        """The fitted samples once the fit has ended (taken once), else None.

        Raises:
            PreplanFitError: the samples could not be fitted, or the worker process died.
        """
        job = self._job
        if job is None or not job.done():
            return None
        self._job = None
        try:
            return job.result()
        except ValueError as exc:  # samples that cannot be used: too few, degenerate
            raise PreplanFitError(str(exc)) from None
        except BrokenProcessPool:
            self._close_pool(wait=False)  # a new worker for the next fit
            raise PreplanFitError(
                "the fitting process ended unexpectedly; run the pre-plan again"
            ) from None
        except Exception as exc:  # a bug in the fit: the loop goes on, the operator is told
            log.error("the pre-plan fit failed", exc_info=exc)
            raise PreplanFitError(f"{type(exc).__name__}: {exc} (see the console's log)") from None

    def discard(self) -> None:
        """Forget the pending fit (a cancelled or stopped pre-plan): its result is dropped."""
        if self._job is not None:
            self._job.cancel()  # only if it has not started; otherwise it is ignored
            self._job = None

    def close(self) -> None:
        """End the worker process (waits for a running fit)."""
        self.discard()
        self._close_pool(wait=True)

    def _close_pool(self, *, wait: bool) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=wait, cancel_futures=True)
            self._pool = None
