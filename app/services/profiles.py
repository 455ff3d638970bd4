"""Patient profiles: versions, optimistic locking, uploads, export/import.

:class:`ProfileService` is the one storage API for the REST routes and for the dashboard
(``app.dashboard``). Every method takes the caller's :class:`~app.security.Principal` and only
ever sees that principal's clinic; a foreign or unknown patient is :class:`NotFound` (HTTP 404),
so existence never leaks. Every save creates a new immutable :class:`ProfileVersion`.
"""

from __future__ import annotations

import csv
import hashlib
import io
import math
import re
from collections.abc import Callable, Mapping
from datetime import UTC, datetime
from typing import Any, NoReturn

from pydantic import ValidationError
from sqlalchemy import func, select, update
from sqlalchemy.orm import Session

from app.core.text import printable
from app.db.models import Blob, Clinic, Patient, ProfileVersion
from app.db.session import Database, as_utc
from app.schemas import (
    PATIENT_CODE_PATTERN,
    ExportedFile,
    ProfileData,
    ProfileExport,
    SuggestedSettings,
    UploadedFile,
    UploadedGait,
    missing_fields,
)
from app.security import Principal
from app.services import audit
from app.services import datasets as ds
from app.services.errors import (
    Conflict,
    Forbidden,
    InvalidData,
    NotFound,
    PayloadTooLarge,
    PreconditionFailed,
    PreconditionRequired,
)
from kneebrace.errors import DataProblem
from kneebrace.gait_import import GAIT_FORMATS
from kneebrace.patient import Patient as PatientModel
from kneebrace.profile import upgrade_profile

_CODE_RE = re.compile(PATIENT_CODE_PATTERN)
_ETAG_RE = re.compile(r'^(?:W/)?"r(\d+)"$')
#: Leading characters that make a spreadsheet treat a cell as a formula (OWASP CSV injection).
FORMULA_PREFIXES = ("=", "+", "-", "@", "\t", "\r")


def etag_for(revision: int) -> str:
    return f'"r{revision}"'


def parse_if_match(if_match: str | None) -> list[int]:
    """Revisions named by an If-Match header; 428 if the header is missing or empty."""
    if if_match is None or not if_match.strip():
        raise PreconditionRequired("this write needs an If-Match header with the profile's ETag")
    revisions = []
    for part in if_match.split(","):
        match = _ETAG_RE.match(part.strip())
        if match:
            revisions.append(int(match.group(1)))
    return revisions


def escape_csv_cell(value: object) -> str:
    """Neutralise spreadsheet formulas: text starting with = + - @ TAB CR gets a leading ';
    control characters (NUL, ESC, C1, bidi overrides such as U+202E) become U+FFFD
    (:func:`app.core.text.printable`).

    Plain numbers (``-3.5``) stay numbers.
    """
    text = printable("" if value is None else str(value))
    if text.startswith(FORMULA_PREFIXES):
        try:
            if math.isfinite(float(text)):
                return text
        except ValueError:
            pass
        return "'" + text
    return text


def flatten(value: Any, prefix: str = "") -> dict[str, Any]:
    """Nested dicts as ``{"controller.r": 1.0, ...}``; lists are compared whole."""
    if isinstance(value, Mapping):
        out: dict[str, Any] = {}
        for key, item in value.items():
            out.update(flatten(item, f"{prefix}.{key}" if prefix else str(key)))
        return out
    return {prefix: value}


def stored_document(data: Mapping[str, Any]) -> dict[str, Any]:
    """A stored version as the current format states it: upgraded (``kneebrace.profile``) and
    with every field present (defaults filled), so reads and diffs compare meaning, not layout.
    The stored row itself is never rewritten."""
    return ProfileData.model_validate(upgrade_profile(data)).model_dump(mode="json")


def merge_patch(target: Any, patch: Any) -> Any:
    """RFC 7396 JSON Merge Patch: objects merge recursively, null removes, anything else
    replaces (lists included)."""
    if not isinstance(patch, Mapping):
        return patch
    result = dict(target) if isinstance(target, Mapping) else {}
    for key, value in patch.items():
        if value is None:
            result.pop(key, None)
        else:
            result[key] = merge_patch(result.get(key), value)
    return result


def diff_profiles(old: Mapping[str, Any], new: Mapping[str, Any]) -> list[dict[str, Any]]:
    """Field-by-field differences, sorted by path."""
    a, b = flatten(old), flatten(new)
    return [
        {"path": path, "old": a.get(path), "new": b.get(path)}
        for path in sorted(set(a) | set(b))
        if a.get(path) != b.get(path)
    ]


def _now() -> datetime:
    return datetime.now(UTC)


class ProfileService:
    """Clinic-scoped patient profiles on top of one :class:`Database`."""

    def __init__(self, db: Database, *, max_upload_bytes: int = 1024 * 1024) -> None:
        self.db = db
        self.max_upload_bytes = max_upload_bytes

    # --- helpers -------------------------------------------------------------------------
    @staticmethod
    def _check_code(code: str) -> None:
        if not _CODE_RE.match(code):
            raise NotFound("no such patient")

    def _patient(self, session: Session, principal: Principal, code: str) -> Patient:
        self._check_code(code)
        patient = session.scalars(
            select(Patient).where(Patient.clinic_id == principal.clinic_id, Patient.code == code)
        ).first()
        if patient is None:
            raise NotFound("no such patient")
        return patient

    @staticmethod
    def _version(session: Session, patient: Patient, version: int) -> ProfileVersion:
        row = session.scalars(
            select(ProfileVersion).where(
                ProfileVersion.patient_id == patient.id, ProfileVersion.version == version
            )
        ).first()
        if row is None:
            raise NotFound("no such version")
        return row

    @staticmethod
    def _require_write(principal: Principal) -> None:
        if not principal.can_write:
            raise Forbidden("this API key is read-only")

    def _out(self, session: Session, patient: Patient, data: Mapping[str, Any]) -> dict[str, Any]:
        clinic = session.get(Clinic, patient.clinic_id)
        return {
            "code": patient.code,
            "clinic": clinic.name if clinic else "",
            "archived": patient.archived,
            "version": patient.head_version,
            "etag": etag_for(patient.revision),
            "updated_at": as_utc(patient.updated_at),
            "profile": dict(data),
        }

    def _blobs_of(self, session: Session, clinic_id: int, shas: list[str]) -> ds.StoredFiles:
        """The clinic's stored files among ``shas``: bytes and upload time."""
        if not shas:
            return {}
        rows = session.scalars(
            select(Blob).where(Blob.clinic_id == clinic_id, Blob.sha256.in_(shas))
        )
        return {row.sha256: (row.content, as_utc(row.created_at)) for row in rows}

    def _validate(self, session: Session, clinic_id: int, profile: ProfileData) -> PatientModel:
        shas = list(ds.referenced_files(profile))
        return ds.validate_profile_data(profile, self._blobs_of(session, clinic_id, shas))

    @staticmethod
    def _check_revision(patient: Patient, wanted: list[int]) -> None:
        """412 (with the current ETag) unless the patient's revision is one of ``wanted``."""
        if patient.revision not in wanted:
            raise PreconditionFailed(
                "the profile changed since it was read",
                headers={"ETag": etag_for(patient.revision)},
            )

    def _bump(
        self,
        session: Session,
        principal: Principal,
        code: str,
        if_match: str | None,
        *,
        new_data: Mapping[str, Any] | None,
        comment: str,
        archived: bool | None = None,
    ) -> Patient:
        """The optimistic-locking write: check the ETag, bump the revision, add a version."""
        self._require_write(principal)
        wanted = parse_if_match(if_match)
        patient = self._patient(session, principal, code)
        if patient.archived and archived is None:
            raise Conflict("the patient is archived")
        self._check_revision(patient, wanted)
        head = patient.head_version + (1 if new_data is not None else 0)
        values: dict[str, Any] = {
            "revision": patient.revision + 1,
            "head_version": head,
            "updated_at": _now(),
        }
        if archived is not None:
            values["archived"] = archived
        # The WHERE on the old revision makes the write safe on PostgreSQL too, where two
        # transactions may both have read the same revision.
        result = session.execute(
            update(Patient)
            .where(Patient.id == patient.id, Patient.revision == patient.revision)
            .values(**values)
            .execution_options(synchronize_session=False)
        )
        if getattr(result, "rowcount", 0) != 1:
            raise PreconditionFailed("the profile changed since it was read")
        if new_data is not None:
            session.add(
                ProfileVersion(
                    patient_id=patient.id,
                    version=head,
                    data=dict(new_data),
                    comment=comment,
                    created_by=principal.actor,
                )
            )
        session.flush()
        session.refresh(patient)
        return patient

    @staticmethod
    def _check_new_code(code: str) -> None:
        if not _CODE_RE.match(code):
            raise InvalidData(
                "invalid patient code", problems=[DataProblem("invalid patient code")]
            )

    @staticmethod
    def _refuse_existing(session: Session, principal: Principal, code: str) -> None:
        exists = session.scalars(
            select(Patient.id).where(Patient.clinic_id == principal.clinic_id, Patient.code == code)
        ).first()
        if exists is not None:
            raise Conflict("a patient with this code exists in your clinic")

    def _add_patient(
        self,
        session: Session,
        principal: Principal,
        code: str,
        data: dict[str, Any],
        *,
        comment: str,
        action: str,
    ) -> dict[str, Any]:
        """A new patient with ``data`` as version 1 (create and import), audited as ``action``."""
        patient = Patient(clinic_id=principal.clinic_id, code=code)
        session.add(patient)
        session.flush()
        session.add(
            ProfileVersion(
                patient_id=patient.id,
                version=1,
                data=data,
                comment=comment,
                created_by=principal.actor,
            )
        )
        audit.record(
            session,
            actor=principal.actor,
            action=action,
            outcome="ok",
            clinic_id=principal.clinic_id,
            target=f"patient:{code}",
        )
        session.flush()
        return self._out(session, patient, data)

    def _current(self, session: Session, patient: Patient) -> dict[str, Any]:
        """The head version, in the current profile format (:func:`stored_document`)."""
        return stored_document(self._version(session, patient, patient.head_version).data)

    # --- patients ------------------------------------------------------------------------
    def list_patients(
        self, principal: Principal, *, include_archived: bool = False
    ) -> list[dict[str, Any]]:
        """Summaries of the principal's clinic's patients."""
        with self.db.read() as session:
            stmt = (
                select(Patient, ProfileVersion.data)
                .join(
                    ProfileVersion,
                    (ProfileVersion.patient_id == Patient.id)
                    & (ProfileVersion.version == Patient.head_version),
                )
                .where(Patient.clinic_id == principal.clinic_id)
                .order_by(Patient.code)
            )
            if not include_archived:
                stmt = stmt.where(Patient.archived.is_(False))
            return [
                {
                    "code": p.code,
                    "archived": p.archived,
                    "version": p.head_version,
                    "knee_side": str(data.get("knee_side", "")),
                    "updated_at": as_utc(p.updated_at),
                    "notes": str(data.get("notes", "")),
                    "body_weight_kg": data.get("body_weight_kg"),
                }
                for p, data in session.execute(stmt).all()
            ]

    def get_profile(self, principal: Principal, patient_code: str) -> dict[str, Any]:
        """The current profile with its ``etag``; records a profile view in the audit log."""
        with self.db.read() as session:
            patient = self._patient(session, principal, patient_code)
            out = self._out(session, patient, self._current(session, patient))
        with self.db.write() as session:
            audit.record(
                session,
                actor=principal.actor,
                action="profile.view",
                outcome="ok",
                clinic_id=principal.clinic_id,
                target=f"patient:{patient_code}",
            )
        return out

    def create_patient(
        self, principal: Principal, patient_code: str, profile: ProfileData, *, comment: str = ""
    ) -> dict[str, Any]:
        self._require_write(principal)
        self._check_new_code(patient_code)
        with self.db.write() as session:
            self._refuse_existing(session, principal, patient_code)
            self._validate(session, principal.clinic_id, profile)
            return self._add_patient(
                session,
                principal,
                patient_code,
                profile.model_dump(mode="json"),
                comment=comment or "created",
                action="patient.create",
            )

    def save_profile(
        self,
        principal: Principal,
        patient_code: str,
        profile: ProfileData,
        if_match: str | None,
        *,
        comment: str = "",
    ) -> dict[str, Any]:
        """Save a new version (412 on a stale ETag, 428 without one)."""
        data = profile.model_dump(mode="json")
        parse_if_match(if_match)
        self._require_write(principal)
        # Validate outside the write transaction (fits take time); the ETag check in _bump
        # still refuses the write if the profile changed meanwhile.
        with self.db.read() as session:
            self._patient(session, principal, patient_code)
            self._validate(session, principal.clinic_id, profile)
        with self.db.write() as session:
            patient = self._bump(
                session, principal, patient_code, if_match, new_data=data, comment=comment
            )
            audit.record(
                session,
                actor=principal.actor,
                action="profile.update",
                outcome="ok",
                clinic_id=principal.clinic_id,
                target=f"patient:{patient_code}",
                detail=f"version={patient.head_version}",
            )
            return self._out(session, patient, data)

    def patch_profile(
        self,
        principal: Principal,
        patient_code: str,
        patch: Mapping[str, Any],
        if_match: str | None,
        *,
        comment: str = "",
    ) -> dict[str, Any]:
        """Apply a JSON Merge Patch (RFC 7396) to the current profile and save the result as a
        new version (same ETag rules as a PUT; the result must be a whole valid profile)."""
        parse_if_match(if_match)
        self._require_write(principal)
        with self.db.read() as session:
            patient = self._patient(session, principal, patient_code)
            current = self._current(session, patient)
        merged = merge_patch(current, patch)
        missing = missing_fields(ProfileData, merged)
        if missing:
            raise InvalidData(
                "the patch removes fields a profile needs",
                problems=[DataProblem(f"{path} is required (null deletes it)") for path in missing],
            )
        try:
            profile = ProfileData.model_validate(merged)
        except ValidationError as exc:
            raise InvalidData("invalid profile", problems=problems_of(exc)) from None
        return self.save_profile(principal, patient_code, profile, if_match, comment=comment)

    def store_file(
        self,
        principal: Principal,
        patient_code: str,
        *,
        kind: str,
        content: bytes,
        file_name: str,
        check: Callable[[bytes, str], object],
    ) -> tuple[str, datetime]:
        """Check and store an upload of the patient's clinic without changing the profile
        (the dashboard saves the reference later, with its other changes); returns its sha256
        and the time it was stored. ``check(content, file_name)`` is the kind's validation."""
        self._require_write(principal)
        if len(content) > self.max_upload_bytes:
            raise_too_large(self.max_upload_bytes)
        label = safe_file_name(file_name)
        with self.db.read() as session:
            self._patient(session, principal, patient_code)
        check(content, label)
        with self.db.write() as session:
            digest = self._store_blob(session, principal.clinic_id, kind, content)
            audit.record(
                session,
                actor=principal.actor,
                action=f"upload.{kind.split('-')[0]}",
                outcome="ok",
                clinic_id=principal.clinic_id,
                target=f"patient:{patient_code}",
                detail=f"sha256={digest} (not yet in a version)",
            )
        with self.db.read() as session:
            stored = self._blobs_of(session, principal.clinic_id, [digest])[digest][1]
        return digest, stored or _now()

    def stored_files(self, principal: Principal, shas: list[str]) -> ds.StoredFiles:
        """The clinic's stored files among ``shas`` (bytes and upload time)."""
        with self.db.read() as session:
            return self._blobs_of(session, principal.clinic_id, shas)

    def save_if_changed(
        self,
        principal: Principal,
        patient_code: str,
        profile: ProfileData,
        if_match: str | None,
        *,
        comment: str,
    ) -> tuple[dict[str, Any], list[dict[str, Any]]]:
        """Save ``profile`` as a new version only if it differs from the current one; returns
        the patient and the field-by-field changes (empty: nothing saved)."""
        with self.db.read() as session:
            patient = self._patient(session, principal, patient_code)
            current = self._current(session, patient)
            out = self._out(session, patient, current)
        changes = diff_profiles(current, profile.model_dump(mode="json"))
        if not changes:
            return out, []
        return self.save_profile(principal, patient_code, profile, if_match, comment=comment), (
            changes
        )

    def archive(
        self, principal: Principal, patient_code: str, if_match: str | None, *, archived: bool
    ) -> dict[str, Any]:
        with self.db.write() as session:
            patient = self._bump(
                session,
                principal,
                patient_code,
                if_match,
                new_data=None,
                comment="",
                archived=archived,
            )
            audit.record(
                session,
                actor=principal.actor,
                action="patient.archive" if archived else "patient.unarchive",
                outcome="ok",
                clinic_id=principal.clinic_id,
                target=f"patient:{patient_code}",
            )
            return self._out(session, patient, self._current(session, patient))

    # --- versions ------------------------------------------------------------------------
    def list_versions(self, principal: Principal, patient_code: str) -> list[dict[str, Any]]:
        with self.db.read() as session:
            patient = self._patient(session, principal, patient_code)
            rows = session.scalars(
                select(ProfileVersion)
                .where(ProfileVersion.patient_id == patient.id)
                .order_by(ProfileVersion.version)
            )
            return [
                {
                    "version": v.version,
                    "created_at": as_utc(v.created_at),
                    "created_by": v.created_by,
                    "comment": v.comment,
                }
                for v in rows
            ]

    def get_version(self, principal: Principal, patient_code: str, version: int) -> dict[str, Any]:
        with self.db.read() as session:
            patient = self._patient(session, principal, patient_code)
            v = self._version(session, patient, version)
            return {
                "version": v.version,
                "created_at": as_utc(v.created_at),
                "created_by": v.created_by,
                "comment": v.comment,
                "profile": stored_document(v.data),
            }

    def diff_versions(
        self, principal: Principal, patient_code: str, from_version: int, to_version: int
    ) -> dict[str, Any]:
        with self.db.read() as session:
            patient = self._patient(session, principal, patient_code)
            old = stored_document(self._version(session, patient, from_version).data)
            new = stored_document(self._version(session, patient, to_version).data)
            return {
                "from_version": from_version,
                "to_version": to_version,
                "changes": diff_profiles(old, new),
            }

    def _save_version(
        self,
        session: Session,
        principal: Principal,
        patient_code: str,
        if_match: str | None,
        data: dict[str, Any],
        *,
        comment: str,
        action: str,
        detail: str,
    ) -> dict[str, Any]:
        """A new version of ``data`` (ETag-checked), audited as ``action``; ``detail`` may name
        the new ``{version}``."""
        patient = self._bump(
            session, principal, patient_code, if_match, new_data=data, comment=comment
        )
        audit.record(
            session,
            actor=principal.actor,
            action=action,
            outcome="ok",
            clinic_id=principal.clinic_id,
            target=f"patient:{patient_code}",
            detail=detail.format(version=patient.head_version),
        )
        return self._out(session, patient, data)

    def restore_version(
        self, principal: Principal, patient_code: str, version: int, if_match: str | None
    ) -> dict[str, Any]:
        """Make an old version current again, as a new version."""
        with self.db.write() as session:
            patient = self._patient(session, principal, patient_code)
            data = stored_document(self._version(session, patient, version).data)
            return self._save_version(
                session,
                principal,
                patient_code,
                if_match,
                data,
                comment=f"restored version {version}",
                action="profile.restore",
                detail=f"from={version} version={{version}}",
            )

    # --- suggested settings --------------------------------------------------------------
    def save_suggestion(
        self, principal: Principal, patient_code: str, block: Mapping[str, Any]
    ) -> dict[str, Any]:
        """Store a tuning study's suggestion (``kneebrace.profile``, ``suggested``) as a new
        version: the tuned version with the block added, only if it is still the current one
        (409 otherwise: the suggestion was made for settings or data that changed)."""
        suggested = SuggestedSettings.model_validate(block)
        based_on = suggested.study.based_on_version
        with self.db.write() as session:
            patient = self._patient(session, principal, patient_code)
            if patient.head_version != based_on:
                raise Conflict(
                    f"the profile changed while tuning ran (version {based_on} was tuned, "
                    f"version {patient.head_version} is current); start tuning again"
                )
            data = self._current(session, patient) | {
                "suggested": suggested.model_dump(mode="json")
            }
            return self._save_version(
                session,
                principal,
                patient_code,
                etag_for(patient.revision),
                data,
                comment=f"suggested settings (tuned version {based_on})",
                action="profile.suggestion",
                detail=f"from={based_on} version={{version}}",
            )

    def apply_suggestion(
        self, principal: Principal, patient_code: str, if_match: str | None
    ) -> dict[str, Any]:
        """Use the suggested settings: a new version whose ``settings`` are the suggestion's
        (409 if the profile holds none)."""
        parse_if_match(if_match)
        self._require_write(principal)
        with self.db.write() as session:
            patient = self._patient(session, principal, patient_code)
            current = self._current(session, patient)
            suggested = current.get("suggested")
            if not suggested:
                raise Conflict("the profile holds no suggested settings (start tuning first)")
            data = current | {"settings": dict(suggested["settings"])}
            return self._save_version(
                session,
                principal,
                patient_code,
                if_match,
                data,
                comment="used the suggested settings",
                action="profile.use_suggestion",
                detail="version={version}",
            )

    # --- uploads -------------------------------------------------------------------------
    def _store_blob(self, session: Session, clinic_id: int, kind: str, content: bytes) -> str:
        digest = hashlib.sha256(content).hexdigest()
        exists = session.scalars(
            select(Blob.id).where(Blob.clinic_id == clinic_id, Blob.sha256 == digest)
        ).first()
        if exists is None:
            session.add(
                Blob(
                    clinic_id=clinic_id,
                    sha256=digest,
                    kind=kind,
                    size_bytes=len(content),
                    content=content,
                )
            )
        return digest

    def _store_upload(
        self,
        principal: Principal,
        patient_code: str,
        if_match: str | None,
        *,
        kind: str,
        content: bytes,
        change: Any,
        action: str,
    ) -> dict[str, Any]:
        self._require_write(principal)
        wanted = parse_if_match(if_match)
        if len(content) > self.max_upload_bytes:
            raise_too_large(self.max_upload_bytes)
        digest = hashlib.sha256(content).hexdigest()
        with self.db.read() as session:
            patient = self._patient(session, principal, patient_code)
            self._check_revision(patient, wanted)
            current = ProfileData.model_validate(self._current(session, patient))
            profile = change(current, digest)
            shas = [s for s in ds.referenced_files(profile) if s != digest]
            blobs = self._blobs_of(session, principal.clinic_id, shas)
        blobs = {**blobs, digest: (content, None)}
        ds.validate_profile_data(profile, blobs)
        with self.db.write() as session:
            self._store_blob(session, principal.clinic_id, kind, content)
            data = profile.model_dump(mode="json")
            patient = self._bump(
                session,
                principal,
                patient_code,
                if_match,
                new_data=data,
                comment=f"uploaded {kind}",
            )
            audit.record(
                session,
                actor=principal.actor,
                action=action,
                outcome="ok",
                clinic_id=principal.clinic_id,
                target=f"patient:{patient_code}",
                detail=f"sha256={digest} version={patient.head_version}",
            )
            return {
                "sha256": digest,
                "size_bytes": len(content),
                "kind": kind,
                "patient": self._out(session, patient, data),
            }

    def store_laxity_upload(
        self,
        principal: Principal,
        patient_code: str,
        *,
        knee: str,
        dof: str,
        content: bytes,
        file_name: str,
        if_match: str | None,
    ) -> dict[str, Any]:
        """Check a laxity CSV (parse + monotone fit of the whole knee) and make it current.

        ``knee`` is "intact" or "deficient", ``dof`` "ap" or "ie". On any problem raises
        InvalidData (its ``problems`` name row/column/reason) and stores nothing.
        """
        if knee not in ("intact", "deficient") or dof not in ("ap", "ie"):
            raise NotFound("no such dataset")
        label = safe_file_name(file_name)

        def change(current: ProfileData, digest: str) -> ProfileData:
            ref = UploadedFile(sha256=digest, file_name=label)
            knee_refs = getattr(current.laxity, knee).model_copy(update={dof: ref})
            laxity = current.laxity.model_copy(update={knee: knee_refs})
            return current.model_copy(update={"laxity": laxity})

        return self._store_upload(
            principal,
            patient_code,
            if_match,
            kind=ds.laxity_kind(dof),
            content=content,
            change=change,
            action="upload.laxity",
        )

    def store_gait_upload(
        self,
        principal: Principal,
        patient_code: str,
        *,
        fmt: str,
        content: bytes,
        file_name: str,
        if_match: str | None,
        side: str | None = None,
        flexion_sign: str = "auto",
    ) -> dict[str, Any]:
        """Check a gait CSV, OpenSim .mot or C3D file and make it the profile's gait (``side`` and
        ``flexion_sign`` say how to read a motion file, :class:`app.schemas.UploadedGait`)."""
        if fmt not in GAIT_FORMATS:
            raise NotFound("no such gait format")
        label = safe_file_name(file_name)

        def change(current: ProfileData, digest: str) -> ProfileData:
            gait = UploadedGait(
                sha256=digest,
                file_name=label,
                format=fmt,
                side=side,  # type: ignore[arg-type]
                flexion_sign=flexion_sign,  # type: ignore[arg-type]
            )
            return current.model_copy(update={"gait": gait})

        return self._store_upload(
            principal,
            patient_code,
            if_match,
            kind=ds.gait_kind(fmt),
            content=content,
            change=change,
            action="upload.gait",
        )

    def dataset_bytes(self, principal: Principal, patient_code: str, sha256: str) -> bytes:
        """An uploaded file the patient's current profile refers to."""
        with self.db.read() as session:
            patient = self._patient(session, principal, patient_code)
            profile = ProfileData.model_validate(self._current(session, patient))
            if sha256 not in ds.referenced_files(profile):
                raise NotFound("no such dataset")
            blobs = self._blobs_of(session, principal.clinic_id, [sha256])
            if sha256 not in blobs:
                raise NotFound("no such dataset")
            return blobs[sha256][0]

    def snapshot(
        self, principal: Principal, patient_code: str
    ) -> tuple[int, int, ProfileData, ds.StoredFiles]:
        """(patient id, version, profile, referenced files) for a simulation run."""
        with self.db.read() as session:
            patient = self._patient(session, principal, patient_code)
            profile = ProfileData.model_validate(self._current(session, patient))
            blobs = self._blobs_of(session, principal.clinic_id, list(ds.referenced_files(profile)))
            return patient.id, patient.head_version, profile, blobs

    # --- export / import -----------------------------------------------------------------
    def export_profile(self, principal: Principal, patient_code: str) -> dict[str, Any]:
        """The current profile with every referenced file embedded (:class:`ProfileExport`)."""
        with self.db.read() as session:
            patient = self._patient(session, principal, patient_code)
            data = self._current(session, patient)
            profile = ProfileData.model_validate(data)
            refs = ds.referenced_files(profile)
            blobs = self._blobs_of(session, principal.clinic_id, list(refs))
            files = {
                sha: {"kind": kind, "file_name": name, "content": blobs[sha][0].decode("utf-8")}
                for sha, (kind, name) in refs.items()
                if sha in blobs
            }
            version = patient.head_version
        with self.db.write() as session:
            audit.record(
                session,
                actor=principal.actor,
                action="profile.export",
                outcome="ok",
                clinic_id=principal.clinic_id,
                target=f"patient:{patient_code}",
                detail=f"version={version}",
            )
        return {
            "format": "kneebrace-profile",
            "format_version": 1,
            "code": patient_code,
            "exported_at": _now(),
            "version": version,
            "profile": data,
            "files": files,
        }

    def import_profile(
        self, principal: Principal, document: ProfileExport, *, code: str | None = None
    ) -> dict[str, Any]:
        """Create a patient from an export; validates every file before storing anything."""
        self._require_write(principal)
        patient_code = code or document.code
        self._check_new_code(patient_code)
        refs = ds.referenced_files(document.profile)
        problems = check_embedded_files(refs, document.files, self.max_upload_bytes)
        if problems:
            raise InvalidData("the export's files do not match its profile", problems=problems)
        contents = {sha: f.content.encode("utf-8") for sha, f in document.files.items()}
        ds.validate_profile_data(document.profile, {s: (c, None) for s, c in contents.items()})
        with self.db.write() as session:
            self._refuse_existing(session, principal, patient_code)
            for sha, exported in document.files.items():
                self._store_blob(session, principal.clinic_id, exported.kind, contents[sha])
            return self._add_patient(
                session,
                principal,
                patient_code,
                document.profile.model_dump(mode="json"),
                comment=f"imported (exported version {document.version})",
                action="profile.import",
            )

    def patients_csv(self, principal: Principal, *, include_archived: bool = False) -> str:
        """The patient list as CSV, every cell formula-escaped (:func:`escape_csv_cell`)."""
        rows = self.list_patients(principal, include_archived=include_archived)
        buffer = io.StringIO()
        writer = csv.writer(buffer, lineterminator="\r\n")
        columns = ["code", "archived", "version", "knee_side", "body_weight_kg", "updated_at"]
        writer.writerow([*columns, "notes"])
        for row in rows:
            writer.writerow(
                [escape_csv_cell(row[c]) for c in columns] + [escape_csv_cell(row["notes"])]
            )
        with self.db.write() as session:
            audit.record(
                session,
                actor=principal.actor,
                action="patients.export_csv",
                outcome="ok",
                clinic_id=principal.clinic_id,
                detail=f"rows={len(rows)}",
            )
        return buffer.getvalue()

    def count_rows(self) -> dict[str, int]:
        """Row counts of the data tables (used by tests and the health of imports)."""
        with self.db.read() as session:
            return {
                model.__tablename__: int(
                    session.scalar(select(func.count()).select_from(model)) or 0
                )
                for model in (Patient, ProfileVersion, Blob)
            }


def safe_file_name(file_name: str | None) -> str:
    """A label for messages only: the last path component, printable, at most 120 chars."""
    name = (file_name or "upload").replace("\\", "/").rsplit("/", 1)[-1]
    name = "".join(ch for ch in name if ch.isprintable()).strip()[:120]
    return name if name not in ("", ".", "..") else "upload"


def raise_too_large(limit: int) -> NoReturn:
    raise PayloadTooLarge(f"the upload is larger than {limit} bytes")


def check_embedded_files(
    refs: Mapping[str, tuple[str, str]], files: Mapping[str, ExportedFile], limit: int
) -> list[DataProblem]:
    """Every referenced file embedded with its kind, its sha256 matching, within the size limit."""
    problems = []
    for sha, (kind, name) in refs.items():
        exported = files.get(sha)
        if exported is None:
            problems.append(DataProblem(f"file {sha} is referenced but not embedded", file=name))
        elif exported.kind != kind:
            problems.append(DataProblem(f"file {sha} should be {kind}", file=name))
    for sha, exported in files.items():
        content = exported.content.encode("utf-8")
        if sha not in refs:
            problems.append(DataProblem(f"file {sha} is not used by the profile"))
        if hashlib.sha256(content).hexdigest() != sha:
            problems.append(
                DataProblem("content does not match its sha256", file=exported.file_name)
            )
        if len(content) > limit:
            problems.append(DataProblem(f"larger than {limit} bytes", file=exported.file_name))
    return problems


def problems_of(exc: ValidationError) -> list[DataProblem]:
    """Pydantic errors as DataProblems (column = dotted field path)."""
    return [
        DataProblem(
            reason=str(err.get("msg", "invalid")),
            column=".".join(str(p) for p in err.get("loc", ())) or None,
        )
        for err in exc.errors()
    ]
