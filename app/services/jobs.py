"""Simulations: synchronous runs and background jobs whose status lives in the database."""

from __future__ import annotations

import json
import threading
from concurrent.futures import ThreadPoolExecutor
from datetime import UTC, datetime
from typing import Any

from sqlalchemy import select

from app.db.models import Patient, SimulationJob
from app.db.session import Database
from app.schemas import SimulationOut, SimulationRequest
from app.security import Principal
from app.services import audit
from app.services.errors import Forbidden, NotFound, ServiceError
from app.services.profiles import ProfileService
from app.services.simulation import run_simulation

#: Error of a job that was still queued or running when its server stopped.
STOPPED_ERROR = "the server stopped before the job finished; submit it again"


class SimulationService:
    """Background jobs run on a thread pool that is (re)created on demand: the app's lifespan
    may stop it (``shutdown``) and start serving again (a second lifespan, tests)."""

    def __init__(self, db: Database, profiles: ProfileService, *, workers: int = 1) -> None:
        self.db = db
        self.profiles = profiles
        self._workers = workers
        self._lock = threading.Lock()
        self._pool: ThreadPoolExecutor | None = None
        self._pending: set[int] = set()

    def _executor(self) -> ThreadPoolExecutor:
        with self._lock:
            if self._pool is None:
                self._pool = ThreadPoolExecutor(
                    max_workers=self._workers, thread_name_prefix="kneebrace-sim"
                )
            return self._pool

    def run(
        self, principal: Principal, patient_code: str, request: SimulationRequest
    ) -> SimulationOut:
        """Run now and return the summary, series and fault log; audited as simulation.run."""
        _, version, profile, blobs = self.profiles.snapshot(principal, patient_code)
        result = run_simulation(profile, request, blobs, patient_code=patient_code)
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
        return result

    def submit(
        self, principal: Principal, patient_code: str, request: SimulationRequest
    ) -> dict[str, Any]:
        """Queue a background run; returns the job (status "queued")."""
        if not principal.can_write:
            raise Forbidden("this API key is read-only")
        patient_id, version, profile, blobs = self.profiles.snapshot(principal, patient_code)
        with self.db.write() as session:
            job = SimulationJob(
                clinic_id=principal.clinic_id,
                patient_id=patient_id,
                profile_version=version,
                status="queued",
                request=request.model_dump(mode="json"),
            )
            session.add(job)
            audit.record(
                session,
                actor=principal.actor,
                action="simulation.submit",
                outcome="ok",
                clinic_id=principal.clinic_id,
                target=f"patient:{patient_code}",
            )
            session.flush()
            job_id = job.id
        with self._lock:
            self._pending.add(job_id)
        self._executor().submit(self._work, job_id, patient_code, profile, request, blobs)
        return self.get(principal, job_id)

    def _set(self, job_id: int, **values: Any) -> None:
        with self.db.write() as session:
            job = session.get(SimulationJob, job_id)
            if job is not None:
                for key, value in values.items():
                    setattr(job, key, value)

    def _work(
        self, job_id: int, code: str, profile: Any, request: SimulationRequest, blobs: Any
    ) -> None:
        try:
            self._run_job(job_id, code, profile, request, blobs)
        finally:
            with self._lock:
                self._pending.discard(job_id)

    def _run_job(
        self, job_id: int, code: str, profile: Any, request: SimulationRequest, blobs: Any
    ) -> None:
        self._set(job_id, status="running")
        try:
            out = run_simulation(profile, request, blobs, patient_code=code)
            # Round-trip through JSON now, so a bad value fails the job, not a later read.
            result = json.loads(json.dumps(out.model_dump(mode="json"), allow_nan=False))
        except ServiceError as exc:
            self._set(job_id, status="failed", error=exc.message, finished_at=datetime.now(UTC))
        except Exception as exc:  # a crashing engine must not leave the job "running"
            self._set(
                job_id,
                status="failed",
                error=f"internal error: {type(exc).__name__}",
                finished_at=datetime.now(UTC),
            )
        else:
            self._set(job_id, status="done", result=result, finished_at=datetime.now(UTC))

    def get(self, principal: Principal, job_id: int) -> dict[str, Any]:
        with self.db.read() as session:
            row = session.execute(
                select(SimulationJob, Patient.code)
                .join(Patient, Patient.id == SimulationJob.patient_id)
                .where(SimulationJob.id == job_id, SimulationJob.clinic_id == principal.clinic_id)
            ).first()
            if row is None:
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

    def shutdown(self) -> None:
        """Wait for the running job, cancel the queued ones and mark them failed (a client
        polling them sees ``failed`` instead of ``queued`` forever)."""
        with self._lock:
            pool, self._pool = self._pool, None
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)
        with self._lock:
            stopped, self._pending = sorted(self._pending), set()
        for job_id in stopped:
            self._set(job_id, status="failed", error=STOPPED_ERROR, finished_at=datetime.now(UTC))
