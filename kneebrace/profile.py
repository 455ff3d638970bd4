"""The patient profile document: what a clinic stores, exports and runs.

A profile (one stored version, or the ``profile`` of an export) is a JSON object::

    {"format_version": 2,
     "knee_side": "right", "body_weight_kg": 87.5,
     "laxity": {"intact": {"ap": REF, "ie": REF}, "deficient": {"ap": REF, "ie": REF}},
     "gait": {"source": "default"} | {"source": "upload", "sha256": ..., "file_name": ...,
              "format": "csv" | "mot" | "c3d", "side": null | "left" | "right",
              "flexion_sign": "auto" | "positive" | "negative"},
     "brace": {"geometry": "default"},
     "settings": {... kneebrace.settings.BraceSettings.to_dict() ...},
     "suggested": null | SUGGESTED,
     "notes": ""}

with ``REF = {"source": "default"} | {"source": "upload", "sha256": ..., "file_name": ...}``.
``SUGGESTED`` is what a tuning study (:func:`kneebrace.tuning.tune_settings`, written by
:func:`kneebrace.tuning.suggestion_document`) suggests for this patient, and the study::

    {"settings": {... BraceSettings.to_dict() ...},
     "expected_recovery": {"ap_pct": ..., "ie_pct": ...},   # of the suggested settings
     "current_settings": {...},                             # the settings that were tuned
     "current_recovery": {"ap_pct": ..., "ie_pct": ...},    # and their recovery
     "laxity": {"ap_side_to_side_mm": ..., "ie_increase_deg": ...},
     "study": {"optimiser": ..., "bounds": {NAME: [LOW, HIGH]}, "ap_weight": ...,
               "min_recovery_pct": null | ..., "score": ..., "current_score": ...,
               "evaluations": ..., "seconds": ..., "seed": ..., "duration_s": ...,
               "time_budget_s": ..., "based_on_version": ..., "software_version": ...,
               "created_at": ISO 8601}}

Recoveries are Eq. 5.1 over the final 2 s of the walk, % (null if the run failed). A
suggestion never runs by itself: using it writes a new version whose ``settings`` are the
suggested ones (:func:`suggested_settings_from_profile`); what runs is always ``settings``.

The REST schema (``app.schemas``) describes the same document for clients and validates its
shape; what the values mean (ranges, files, fits) is checked here, by building the
:class:`~kneebrace.patient.Patient` and :class:`~kneebrace.settings.BraceSettings` it describes.

Version 1 documents (kneebrace 0.1) kept the settings under ``controller`` with other names;
:func:`upgrade_profile` reads them as version 2 (``docs/api.md`` lists the mapping). Stored
versions are never rewritten: the upgrade happens on every read.

An export (``GET /api/patients/{code}/export``) wraps a profile with the files it refers to;
:func:`read_profile_export` turns one into the patient and settings a run uses, which is how
``kneebrace simulate --profile`` reproduces a clinic's run.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, Final

from kneebrace.conventions import DEFAULT_BODY_WEIGHT_KG
from kneebrace.errors import DataProblem, KneebraceDataError
from kneebrace.patient import InputFile, LaxitySlot, Patient
from kneebrace.settings import BraceSettings

__all__ = [
    "PROFILE_FORMAT_VERSION",
    "patient_from_profile",
    "read_profile_export",
    "settings_from_profile",
    "suggested_settings_from_profile",
    "upgrade_profile",
]

PROFILE_FORMAT_VERSION: Final = 2

#: Version 1 names of the settings (``controller`` block) -> version 2 names (``settings``).
_V1_SETTING_NAMES: Final = {
    "r": "priority_r",
    "gamma_ap": "gamma_ap_n_per_mm",
    "gamma_ie": "gamma_ie_n_per_deg",
    "inverse_plant": "inverse_plant",
    "f_max_n": "f_max_n",
    "slew_rate_n_per_s": "slew_rate_n_per_s",
    "soft_limits": "soft_limits",
}

#: Files an export may embed, by kind.
FILE_KINDS: Final = ("laxity-ap", "laxity-ie", "gait-csv", "gait-mot")

FileLookup = Callable[[str, str], InputFile]
"""``(sha256, file_name) -> InputFile``: where the bytes of an uploaded file come from."""


def upgrade_profile(document: Mapping[str, Any]) -> dict[str, Any]:
    """A profile document in the current format (version 1 -> 2; version 2 unchanged).

    Version 1 had no ``format_version`` and kept the settings under ``controller`` with the
    names ``r``, ``gamma_ap``, ``gamma_ie``; the ILC anti-windup was not stored (the REST
    simulation ran without it, the dashboard with it): it reads as the current default (on).
    Version 1 knew only the thesis controller, so an upgraded profile keeps it (the default
    controller is now the phase-learning one).

    >>> upgrade_profile({"controller": {"r": 0.5, "gamma_ap": 2.0}})["settings"]
    {'priority_r': 0.5, 'gamma_ap_n_per_mm': 2.0, 'controller': 'thesis'}
    """
    doc = dict(document)
    version = doc.get("format_version", 1)
    if version == PROFILE_FORMAT_VERSION:
        return doc
    if version != 1:
        raise ValueError(f"unknown profile format_version {version!r}")
    old = dict(doc.pop("controller", None) or {})
    unknown = sorted(set(old) - set(_V1_SETTING_NAMES))
    if unknown:
        raise ValueError(f"unknown version-1 controller setting(s): {', '.join(unknown)}")
    doc["settings"] = {_V1_SETTING_NAMES[k]: v for k, v in old.items()}
    doc["settings"]["controller"] = "thesis"
    doc["format_version"] = PROFILE_FORMAT_VERSION
    return doc


def settings_from_profile(document: Mapping[str, Any]) -> BraceSettings:
    """The :class:`BraceSettings` a profile document stores (missing fields: defaults).

    Raises
    ------
    ValueError
        Naming the setting that is unknown or out of range.
    """
    return BraceSettings.from_dict(upgrade_profile(document).get("settings") or {})


def suggested_settings_from_profile(document: Mapping[str, Any]) -> BraceSettings | None:
    """The suggested settings a profile document stores, or None if it has none.

    >>> suggested_settings_from_profile({"format_version": 2, "suggested": None}) is None
    True
    >>> block = {"settings": {"priority_r": 0.8}}
    >>> suggested_settings_from_profile({"format_version": 2, "suggested": block}).priority_r
    0.8

    Raises
    ------
    ValueError
        Naming the suggested setting that is unknown or out of range.
    """
    block = upgrade_profile(document).get("suggested")
    if not block:
        return None
    return BraceSettings.from_dict(block.get("settings") or {})


def _ref_file(ref: Mapping[str, Any], files: FileLookup, where: str) -> InputFile | None:
    source = ref.get("source", "default")
    if source == "default":
        return None
    if source != "upload":
        raise KneebraceDataError(DataProblem(f"{where}: unknown source {source!r}"))
    try:
        return files(str(ref["sha256"]), str(ref["file_name"]))
    except KeyError as missing:
        raise KneebraceDataError(DataProblem(f"{where}: {missing} is missing")) from None


def patient_from_profile(document: Mapping[str, Any], *, code: str, files: FileLookup) -> Patient:
    """The :class:`Patient` a profile document describes.

    Parameters
    ----------
    document:
        A stored profile version (either format version).
    code:
        The patient's code.
    files:
        Looks up an uploaded file by its sha256 (and stored name).

    Raises
    ------
    KneebraceDataError
        A reference the lookup cannot resolve, naming it. (Problems inside the files show when
        the patient's knees or gait are used: :attr:`Patient.knee_models`,
        :meth:`Patient.gait_cycle`.)
    ValueError
        Body weight or knee side out of range.
    """
    doc = upgrade_profile(document)
    laxity = doc.get("laxity") or {}
    uploads: dict[LaxitySlot, InputFile | None] = {}
    for knee in ("intact", "deficient"):
        for dof in ("ap", "ie"):
            ref = (laxity.get(knee) or {}).get(dof) or {}
            slot: LaxitySlot = f"{knee}_{dof}"  # type: ignore[assignment]
            uploads[slot] = _ref_file(ref, files, f"laxity.{knee}.{dof}")
    gait_ref = doc.get("gait") or {}
    gait = _ref_file(gait_ref, files, "gait")
    options: dict[str, Any] = {}
    if gait is not None:
        options = {
            "gait_format": gait_ref.get("format"),
            "gait_side": gait_ref.get("side"),
            "gait_flexion_sign": gait_ref.get("flexion_sign", "auto"),
        }
    return Patient(
        code=code,
        knee_side=doc.get("knee_side", "right"),
        body_weight_kg=doc.get("body_weight_kg", DEFAULT_BODY_WEIGHT_KG),
        intact_ap=uploads["intact_ap"],
        intact_ie=uploads["intact_ie"],
        deficient_ap=uploads["deficient_ap"],
        deficient_ie=uploads["deficient_ie"],
        gait=gait,
        **options,
    )


def read_profile_export(
    source: str | os.PathLike[str] | bytes,
) -> tuple[Patient, BraceSettings]:
    """The patient and settings of a profile export (``GET /api/patients/{code}/export``).

    Raises
    ------
    KneebraceDataError
        Not an export, or a referenced file missing from it (naming the file).
    ValueError
        A setting or the body weight out of range (naming it).
    """
    if isinstance(source, bytes):
        text, name = source.decode("utf-8"), "profile export"
    else:
        path = Path(source)
        text, name = path.read_text(encoding="utf-8"), path.name
    try:
        export = json.loads(text)
    except json.JSONDecodeError as error:
        raise KneebraceDataError(
            DataProblem(f"not JSON: {error.msg}", file=name, row=error.lineno)
        ) from None
    if not isinstance(export, dict) or export.get("format") != "kneebrace-profile":
        raise KneebraceDataError(
            DataProblem("not a kneebrace profile export (format 'kneebrace-profile')", file=name)
        )
    embedded = export.get("files") or {}

    def lookup(sha256: str, file_name: str) -> InputFile:
        entry = embedded.get(sha256)
        if not isinstance(entry, dict) or "content" not in entry:
            raise KneebraceDataError(
                DataProblem(
                    f"file {file_name!r} (sha256 {sha256[:12]}...) is not in the export", file=name
                )
            )
        if entry.get("kind") not in FILE_KINDS:
            raise KneebraceDataError(
                DataProblem(f"file {file_name!r} has unknown kind {entry.get('kind')!r}", file=name)
            )
        upload = InputFile(
            file_name=str(entry.get("file_name", file_name)),
            content=str(entry["content"]).encode("utf-8"),
        )
        if upload.sha256 != sha256:
            raise KneebraceDataError(
                DataProblem(f"file {file_name!r}: content does not match its sha256", file=name)
            )
        return upload

    profile = export.get("profile") or {}
    patient = patient_from_profile(profile, code=str(export.get("code", "DEMO")), files=lookup)
    return patient, settings_from_profile(profile)
