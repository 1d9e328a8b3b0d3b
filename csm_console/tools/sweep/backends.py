"""Where a sweep's tasks run: a local process pool or a Dask cluster (:class:`Backend`)."""

from __future__ import annotations

import threading
import uuid
from collections.abc import Callable
from concurrent.futures import Future, ProcessPoolExecutor
from multiprocessing import get_context
from typing import Any, Protocol, TypeVar

__all__ = [
    "Backend",
    "DaskBackend",
    "LocalBackend",
]


R = TypeVar("R")


class Backend(Protocol):
    """Where tasks run: a local process pool or a Dask cluster."""

    name: str

    @property
    def workers(self) -> int: ...

    def submit(self, fn: Callable[..., R], /, *args: object, key: str) -> Future[R]:
        """Run ``fn(*args)`` on a worker; ``key`` names the task (Dask dashboard)."""
        ...

    def share(self, obj: object) -> object:
        """A handle to pass ``obj`` to many tasks without sending it with each."""
        ...

    def recover(self) -> None:
        """Replace workers after the pool broke (a worker process died)."""
        ...

    def close(self) -> None: ...


class LocalBackend:
    """A pool of ``workers`` local processes (forkserver: clean children even when the
    parent runs threads)."""

    name = "local"

    def __init__(self, workers: int) -> None:
        if workers < 1:
            raise ValueError(f"workers must be ≥ 1; got {workers}")
        self._workers = workers
        self._pool = self._new_pool()

    def _new_pool(self) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(self._workers, mp_context=get_context("forkserver"))

    @property
    def workers(self) -> int:
        return self._workers

    def submit(self, fn: Callable[..., R], /, *args: object, key: str) -> Future[R]:
        return self._pool.submit(fn, *args)

    def share(self, obj: object) -> object:
        return obj

    def recover(self) -> None:
        self._pool.shutdown(wait=False, cancel_futures=True)
        self._pool = self._new_pool()

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)


class DaskBackend:
    """A ``dask.distributed`` cluster: an existing one (``address``) or a LocalCluster of
    ``n_workers`` single-threaded processes. The scheduler re-runs the tasks of a worker
    that dies (up to its ``allowed-failures``, 3 by default)."""

    name = "dask"

    def __init__(self, address: str | None = None, n_workers: int | None = None) -> None:
        from distributed import Client, LocalCluster

        self._cluster: Any = None  # distributed is untyped
        make_cluster: Any = LocalCluster
        make_client: Any = Client
        if address is None:
            self._cluster = make_cluster(
                n_workers=n_workers or 2,
                threads_per_worker=1,
                processes=True,
                host="127.0.0.1",
                dashboard_address=_dashboard_address(),
            )
            address = self._cluster.scheduler_address
            self.name = f"dask-local {n_workers or 2}"
        else:
            self.name = f"dask {address}"
        self.client: Any = make_client(address)
        self._live: dict[str, Any] = {}
        self._lock = threading.Lock()

    @property
    def dashboard(self) -> str | None:
        link: str | None = self.client.dashboard_link if _dashboard_address() else None
        return link

    @property
    def workers(self) -> int:
        threads: dict[str, int] = self.client.nthreads()
        return max(1, sum(threads.values()))

    def submit(self, fn: Callable[..., R], /, *args: object, key: str) -> Future[R]:
        out: Future[R] = Future()
        name = f"{key}-{uuid.uuid4().hex[:8]}"
        dfut = self.client.submit(fn, *args, key=name, pure=False)
        with self._lock:
            self._live[name] = dfut

        def done(f: Any) -> None:
            try:
                out.set_result(f.result())
            except BaseException as exc:  # handed to the waiting driver
                out.set_exception(exc)
            with self._lock:
                self._live.pop(name, None)

        dfut.add_done_callback(done)
        return out

    def share(self, obj: object) -> object:
        """Scattered to every worker: scattered data cannot be recomputed, so a copy on
        each keeps it when one worker dies (a new worker fetches it from its peers)."""
        return self.client.scatter(obj, hash=False, broadcast=True)

    def recover(self) -> None:
        """Nothing to do: the scheduler replaces lost workers' tasks itself."""

    def close(self) -> None:
        self.client.close()
        if self._cluster is not None:
            self._cluster.close()


def _dashboard_address() -> str | None:
    """The dashboard needs bokeh; without it, no dashboard (and no warning)."""
    try:
        import bokeh  # noqa: F401
    except ImportError:
        return None
    return "127.0.0.1:0"
