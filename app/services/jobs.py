"""Simulations: synchronous runs and background jobs whose status lives in the database.

Both run in the bounded process pool (:mod:`app.services.workers`), never on the event loop.
A synchronous run may simulate at most :data:`MAX_SYNC_DURATION_S`; longer ones must be jobs.

Jobs and several servers: each server has a random ``server_id`` and renews a lease on its
queued and running jobs every :data:`HEARTBEAT_S` (``heartbeat_at``). A job whose lease is older
than :data:`LEASE_S` belongs to a server that died; every server fails such orphans at start and
at every heartbeat (one atomic UPDATE, so two servers sharing a PostgreSQL database never fight
over a job and never touch a live server's jobs). A graceful stop kills the running workers and
fails this server's unfinished jobs at once (:data:`STOPPED_ERROR`).
"""

from __future__ import annotations

import secrets
import threading
from collections.abc import Callable
from concurrent.futures import CancelledError, Future
from datetime import UTC, datetime, timedelta
from typing import Any

from sqlalchemy import or_, select, update

from app.db.models import Patient, SimulationJob
from app.db.session import Database
from app.schemas import ProfileData, SimulationRequest
from app.security import Principal
from app.services import audit
from app.services.datasets import StoredFiles
from app.services.errors import Forbidden, InvalidData, NotFound, ServiceError
from app.services.profiles import ProfileService
from app.services.workers import WorkerPool, simulate_task
from kneebrace.errors import DataProblem

#: Error of a job that was still queued or running when its server stopped.
STOPPED_ERROR = "the server stopped before the job finished; submit it again"
#: Error of a job whose server died without stopping (found by another server or a restart).
ORPHANED_ERROR = "the server running this job stopped responding; submit it again"
#: Longest synchronous simulation (simulated seconds); longer runs must be background jobs.
MAX_SYNC_DURATION_S = 30.0
#: How often a server renews the lease of its jobs, and how old a lease may get (s).
HEARTBEAT_S = 5.0
LEASE_S = 30.0
UNFINISHED = ("queued", "running")


def _now() -> datetime:
    return datetime.now(UTC)


class SimulationService:
    """Synchronous runs and jobs on the shared :class:`WorkerPool`; see the module docstring."""

    def __init__(self, db: Database, profiles: ProfileService, *, pool: WorkerPool) -> None:
        self.db = db
        self.profiles = profiles
        self.pool = pool
        self.server_id = secrets.token_hex(8)
        self._lock = threading.Lock()
        self._futures: dict[int, Future[dict[str, Any]]] = {}
        self._stopping = False
        self._stop = threading.Event()
        self._heartbeat: threading.Thread | None = None

    # -------------------------------------------------------------- lifecycle
    def start(self) -> None:
        """Fail orphaned jobs and start renewing this server's leases (the app's lifespan)."""
        self._stopping = False
        self._stop.clear()
        self.fail_orphans()
        self._heartbeat = threading.Thread(
            target=self._beat, name="kneebrace-job-heartbeat", daemon=True
        )
        self._heartbeat.start()

    def fail_orphans(self, *, lease_s: float = LEASE_S) -> int:
        """Fail every unfinished job whose lease expired (any server's); returns how many."""
        now = _now()
        stale = or_(
            SimulationJob.heartbeat_at.is_(None),
            SimulationJob.heartbeat_at < now - timedelta(seconds=lease_s),
        )
        with self.db.write() as session:
            result = session.execute(
                update(SimulationJob)
                .where(SimulationJob.status.in_(UNFINISHED), stale)
                .values(status="failed", error=ORPHANED_ERROR, finished_at=now)
                .execution_options(synchronize_session=False)
            )
            return int(getattr(result, "rowcount", 0) or 0)

    def _beat(self) -> None:
        while not self._stop.wait(HEARTBEAT_S):
            try:
                self._renew()
                self.fail_orphans()
            except Exception:  # the database is briefly unavailable: try again next beat
                import logging

                logging.getLogger("kneebrace.app").exception("job heartbeat failed")

    def _renew(self) -> None:
        with self._lock:
            running = [job_id for job_id, f in self._futures.items() if f.running()]
            mine = list(self._futures)
        if not mine:
            return
        now = _now()
        with self.db.write() as session:
            session.execute(
                update(SimulationJob)
                .where(SimulationJob.id.in_(mine), SimulationJob.status.in_(UNFINISHED))
                .values(heartbeat_at=now)
                .execution_options(synchronize_session=False)
            )
            if running:
                session.execute(
                    update(SimulationJob)
                    .where(SimulationJob.id.in_(running), SimulationJob.status == "queued")
                    .values(status="running")
                    .execution_options(synchronize_session=False)
                )

    def shutdown(self) -> None:
        """Stop at once: kill the running workers, cancel the queued jobs and mark this
        server's unfinished jobs failed (a client polling them sees ``failed``)."""
        self._stopping = True
        self._stop.set()
        if self._heartbeat is not None:
            self._heartbeat.join(HEARTBEAT_S + 5)
            self._heartbeat = None
        self.pool.shutdown()
        with self._lock:
            stopped, self._futures = sorted(self._futures), {}
        if stopped:
            self._fail(stopped, STOPPED_ERROR)
        self._stopping = False  # a later submit starts a new pool (tests, a second lifespan)

    def _fail(self, job_ids: list[int], error: str) -> None:
        with self.db.write() as session:
            session.execute(
                update(SimulationJob)
                .where(SimulationJob.id.in_(job_ids), SimulationJob.status.in_(UNFINISHED))
                .values(status="failed", error=error, finished_at=_now())
                .execution_options(synchronize_session=False)
            )

    # --------------------------------------------------------------------- runs
    async def run(
        self, principal: Principal, patient_code: str, request: SimulationRequest
    ) -> dict[str, Any]:
        """Run now (in a worker) and return ``{"summary", "series"}``; audited as
        simulation.run. At most MAX_SYNC_DURATION_S simulated (422 beyond: use a job)."""
        from starlette.concurrency import run_in_threadpool

        if request.duration_s > MAX_SYNC_DURATION_S:
            raise InvalidData(
                f"a synchronous simulation may last at most {MAX_SYNC_DURATION_S:g} s; "
                'submit a background job ("background": true) for longer runs',
                problems=[
                    DataProblem(
                        f"duration_s {request.duration_s:g} > {MAX_SYNC_DURATION_S:g}",
                        column="duration_s",
                    )
                ],
            )
        _, version, profile, blobs = await run_in_threadpool(
            self.profiles.snapshot, principal, patient_code
        )
        result = await self.pool.run(
            principal.clinic_id, simulate_task, profile, request, blobs, patient_code
        )
        await run_in_threadpool(self._audit_run, principal, patient_code, version)
        return result

    def _audit_run(self, principal: Principal, patient_code: str, version: int) -> None:
        with self.db.write() as session:
            audit.record(
                session,
                actor=principal.actor,
                action="simulation.run",
                outcome="ok",
                clinic_id=principal.clinic_id,
                target=f"patient:{patient_code}",
                detail=f"version={version}",
            )

    def submit(
        self, principal: Principal, patient_code: str, request: SimulationRequest
    ) -> dict[str, Any]:
        """Queue a background run; returns the job (status "queued"). 429 when the pool's
        queue or the clinic's quota is full (nothing is stored then)."""
        job_id = self.submit_job(
            principal,
            patient_code,
            request=request.model_dump(mode="json"),
            action="simulation.submit",
            task=lambda profile, blobs, _version: (
                simulate_task,
                (profile, request, blobs, patient_code),
            ),
        )
        return self.get(principal, job_id)

    def submit_job(
        self,
        principal: Principal,
        patient_code: str,
        *,
        request: dict[str, Any],
        action: str,
        task: Callable[[ProfileData, StoredFiles, int], tuple[Callable[..., Any], tuple[Any, ...]]],
        finish: Callable[[dict[str, Any]], dict[str, Any]] | None = None,
    ) -> int:
        """Queue ``fn(*args)`` (``task(profile, files, version)`` of the current profile) as a
        job of ``request`` (its ``kind`` tells simulations and tuning studies apart); its result
        passes through ``finish`` (on this server) before it is stored. Returns the job id."""
        if not principal.can_write:
            raise Forbidden("this API key is read-only")
        patient_id, version, profile, blobs = self.profiles.snapshot(principal, patient_code)
        fn, args = task(profile, blobs, version)
        with self.pool.admit(principal.clinic_id) as release:
            with self.db.write() as session:
                job = SimulationJob(
                    clinic_id=principal.clinic_id,
                    patient_id=patient_id,
                    profile_version=version,
                    status="queued",
                    request=request,
                    server_id=self.server_id,
                    heartbeat_at=_now(),
                )
                session.add(job)
                audit.record(
                    session,
                    actor=principal.actor,
                    action=action,
                    outcome="ok",
                    clinic_id=principal.clinic_id,
                    target=f"patient:{patient_code}",
                )
                session.flush()
                job_id = job.id
            future = self.pool.submit_admitted(release, fn, *args)
        with self._lock:
            self._futures[job_id] = future
        future.add_done_callback(lambda f: self._finished(job_id, f, finish))
        return job_id

    def _finished(
        self,
        job_id: int,
        future: Future[dict[str, Any]],
        finish: Callable[[dict[str, Any]], dict[str, Any]] | None = None,
    ) -> None:
        with self._lock:
            if self._futures.pop(job_id, None) is None:
                return  # shutdown() took it
        if self._stopping:
            self._fail([job_id], STOPPED_ERROR)
            return
        try:
            result = future.result()
            if finish is not None:
                result = finish(result)
        except ServiceError as exc:
            self._set(job_id, status="failed", error=exc.message, finished_at=_now())
        except CancelledError:
            self._set(job_id, status="failed", error=STOPPED_ERROR, finished_at=_now())
        except Exception as exc:  # a crashing engine or worker must not leave it "running"
            self._set(
                job_id,
                status="failed",
                error=f"internal error: {type(exc).__name__}",
                finished_at=_now(),
            )
        else:
            self._set(job_id, status="done", result=result, finished_at=_now())

    def _set(self, job_id: int, **values: Any) -> None:
        with self.db.write() as session:
            job = session.get(SimulationJob, job_id)
            if job is not None:
                for key, value in values.items():
                    setattr(job, key, value)

    def get(self, principal: Principal, job_id: int, *, kind: str = "simulation") -> dict[str, Any]:
        """One of the clinic's jobs of ``kind`` (another kind's id is not found)."""
        with self.db.read() as session:
            row = session.execute(
                select(SimulationJob, Patient.code)
                .join(Patient, Patient.id == SimulationJob.patient_id)
                .where(SimulationJob.id == job_id, SimulationJob.clinic_id == principal.clinic_id)
            ).first()
            if row is None or dict(row[0].request).get("kind", "simulation") != kind:
                raise NotFound("no such job")
            job, code = row
            return {
                "job_id": job.id,
                "status": job.status,
                "patient_code": code,
                "profile_version": job.profile_version,
                "error": job.error,
                "result": job.result,
            }
