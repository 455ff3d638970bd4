"""The bounded process pool for CPU-heavy work: simulations (jobs and synchronous runs) and
dashboard reports.

Why processes: the work is Python under the GIL; on a thread it slows the event loop (``/health``,
every API call, the dashboard proxy) and the live dashboard loop. Worker processes run it beside
them, at a lower CPU priority (``os.nice(WORKER_NICE)``), so a live tab keeps its share of a core.

Admission (:meth:`WorkerPool.admit`): at most ``queue_limit`` tasks queued or running at once and
at most ``clinic_quota`` of them per clinic; beyond, :class:`TooManyRequests` (429 with
``Retry-After``). :meth:`WorkerPool.shutdown` cancels the queued tasks and kills the running
worker processes, so a graceful stop takes a fraction of a second whatever is running.

Workers start from a ``forkserver`` (a clean process that imports this module once), never by
forking the server with its threads.
"""

from __future__ import annotations

import asyncio
import json
import logging
import multiprocessing
import os
import threading
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ProcessPoolExecutor
from contextlib import contextmanager
from typing import Any, TypeVar

from app.schemas import ProfileData, SimulationRequest
from app.services import datasets as ds
from app.services.errors import TooManyRequests
from app.services.simulation import run_simulation

log = logging.getLogger("kneebrace.app")
T = TypeVar("T")

#: Niceness of the worker processes (the API and the live dashboard go first).
WORKER_NICE = 10
#: Seconds a refused caller is told to wait (``Retry-After``).
RETRY_AFTER_S = 5


def _worker_init() -> None:
    os.nice(WORKER_NICE)


def simulate_task(
    profile: ProfileData, request: SimulationRequest, files: ds.StoredFiles, patient_code: str
) -> dict[str, Any]:
    """Runs in a worker: ``app.services.simulation.run_simulation`` on a profile snapshot; the
    result round-trips through JSON here, so a bad value fails the task, not a later read."""
    result = run_simulation(profile, request, files, patient_code=patient_code)
    return dict(json.loads(json.dumps(result.model_dump(mode="json"), allow_nan=False)))


class WorkerPool:
    """A process pool with a queue limit and a per-clinic quota (see the module docstring)."""

    def __init__(self, *, workers: int, queue_limit: int, clinic_quota: int) -> None:
        self.workers = workers
        self.queue_limit = queue_limit
        self.clinic_quota = clinic_quota
        self._lock = threading.Lock()
        self._pool: ProcessPoolExecutor | None = None
        self._per_clinic: dict[int, int] = {}
        self._total = 0

    # ---------------------------------------------------------------- admission
    @contextmanager
    def admit(self, clinic_id: int) -> Iterator[Callable[[], None]]:
        """Reserve a slot for ``clinic_id`` (429 if none is free); yields its release function,
        which the caller hands to the task (the slot is freed when the task ends) or which is
        called here if the block raises."""
        with self._lock:
            if self._total >= self.queue_limit:
                raise _busy(f"the server is busy ({self._total} simulations or reports queued)")
            if self._per_clinic.get(clinic_id, 0) >= self.clinic_quota:
                raise _busy(
                    f"your clinic already has {self.clinic_quota} simulations or reports "
                    "queued or running"
                )
            self._total += 1
            self._per_clinic[clinic_id] = self._per_clinic.get(clinic_id, 0) + 1
        released = threading.Event()

        def release() -> None:
            if released.is_set():
                return
            released.set()
            with self._lock:
                self._total -= 1
                self._per_clinic[clinic_id] -= 1
                if not self._per_clinic[clinic_id]:
                    del self._per_clinic[clinic_id]

        try:
            yield release
        except BaseException:
            release()
            raise

    @property
    def in_flight(self) -> int:
        with self._lock:
            return self._total

    # -------------------------------------------------------------------- tasks
    def _executor(self) -> ProcessPoolExecutor:
        with self._lock:
            if self._pool is None:
                context = multiprocessing.get_context("forkserver")
                context.set_forkserver_preload([__name__])
                self._pool = ProcessPoolExecutor(
                    max_workers=self.workers, mp_context=context, initializer=_worker_init
                )
            return self._pool

    def submit(self, clinic_id: int, fn: Callable[..., T], *args: Any) -> Future[T]:
        """Admit and queue ``fn(*args)`` (a module-level function: it runs in a worker)."""
        with self.admit(clinic_id) as release:
            return self.submit_admitted(release, fn, *args)

    def submit_admitted(
        self, release: Callable[[], None], fn: Callable[..., T], *args: Any
    ) -> Future[T]:
        """Queue ``fn(*args)`` on a slot from :meth:`admit`; ``release`` frees it at the end."""
        future = self._executor().submit(fn, *args)
        future.add_done_callback(lambda _: release())
        return future

    async def run(self, clinic_id: int, fn: Callable[..., T], *args: Any) -> T:
        """``fn(*args)`` in a worker, awaited without blocking the event loop.

        The submission itself runs on a thread: ``ProcessPoolExecutor.submit`` starts a
        worker process when it has fewer than ``workers``, and the first start waits (in
        ``forkserver.read_signed``) until the forkserver has imported this module and its
        imports, seconds of CPU. On the event loop that froze every request and, past the
        re-check timeout, made the dashboard close open tabs."""
        future = await asyncio.to_thread(self.submit, clinic_id, fn, *args)
        return await asyncio.wrap_future(future)

    def shutdown(self) -> None:
        """Cancel queued tasks and kill the running ones' processes (their futures fail with
        ``BrokenProcessPool`` or are cancelled); a later submit starts a new pool."""
        with self._lock:
            pool, self._pool = self._pool, None
        if pool is None:
            return
        # ProcessPoolExecutor.shutdown waits for running tasks; Python 3.11 has no public way to
        # stop them (3.14 adds terminate_workers()), so the worker processes are killed first.
        processes = list((pool._processes or {}).values())
        pool.shutdown(wait=False, cancel_futures=True)
        for process in processes:
            if process.is_alive():
                process.kill()
        for process in processes:
            process.join(5)


def _busy(message: str) -> TooManyRequests:
    return TooManyRequests(message, headers={"Retry-After": str(RETRY_AFTER_S)})
