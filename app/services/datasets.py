"""Uploaded laxity and gait files through the engine's one validation of each kind of input.

A laxity table is read by :func:`kneebrace.datasets.read_laxity_csv`, a gait file by
:func:`kneebrace.gait_import.read_gait_file`, a whole profile becomes the
:class:`kneebrace.patient.Patient` it describes (:func:`kneebrace.profile.patient_from_profile`):
the same functions the CLI and the dashboard use, so a file accepted by one interface is
accepted by all, with the same message when refused. The engine raises
:class:`kneebrace.errors.KneebraceDataError` with a list of problems; this module turns that
into :class:`InvalidData` (HTTP 422) and never stores anything itself.
"""

from __future__ import annotations

import io
from collections.abc import Callable, Mapping
from datetime import datetime
from typing import Literal, TypeVar

import pandas as pd

from app.schemas import KneeLaxity, ProfileData, UploadedFile, UploadedGait
from app.services.errors import InvalidData
from kneebrace.conventions import KneeSide
from kneebrace.datasets import read_laxity_csv
from kneebrace.errors import DataProblem, KneebraceDataError, OperatingRangeError
from kneebrace.gait import GaitCycle
from kneebrace.gait_import import BINARY_GAIT_FORMATS, GaitFormat, read_gait_file
from kneebrace.gait_reading import FlexionSign
from kneebrace.patient import InputFile, Patient
from kneebrace.profile import patient_from_profile

Knee = Literal["intact", "deficient"]
Dof = Literal["ap", "ie"]
T = TypeVar("T")


#: A stored file by sha256: its bytes and when it was uploaded.
StoredFiles = Mapping[str, tuple[bytes, datetime | None]]


def laxity_kind(dof: str) -> str:
    return f"laxity-{dof}"


def gait_kind(fmt: str) -> str:
    return f"gait-{fmt}"


def decode_text(content: bytes, *, file_name: str) -> str:
    """UTF-8 text (a BOM is allowed) without NUL bytes, or InvalidData."""
    try:
        text = content.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InvalidData(
            "upload is not UTF-8 text",
            problems=[DataProblem(f"not UTF-8 text (byte {exc.start})", file=file_name)],
        ) from None
    if "\x00" in text:
        raise InvalidData(
            "upload is not text", problems=[DataProblem("contains NUL bytes", file=file_name)]
        )
    return text.removeprefix("\ufeff")


def check_gait_bytes(content: bytes, *, file_name: str, fmt: GaitFormat) -> None:
    """A text gait format must be UTF-8 text (:func:`decode_text`); a binary one (C3D) is
    checked by its reader alone."""
    if fmt not in BINARY_GAIT_FORMATS:
        decode_text(content, file_name=file_name)


def checked(call: Callable[[], T], *, file_name: str | None = None) -> T:
    """``call()``, with the engine's refusals as :class:`InvalidData` (422, every problem)."""
    try:
        return call()
    except KneebraceDataError as exc:
        raise InvalidData("the data failed the checks", problems=exc.problems) from None
    except (OperatingRangeError, ValueError) as exc:
        raise InvalidData(
            "the data failed the checks", problems=[DataProblem(str(exc), file=file_name)]
        ) from None


def parse_laxity(content: bytes, *, file_name: str, dof: Dof) -> pd.DataFrame:
    """One laxity table (``dof`` "ap" or "ie") as the engine reads it."""
    text = decode_text(content, file_name=file_name)
    return checked(
        lambda: read_laxity_csv(io.StringIO(text), file_name=file_name, dof=dof),
        file_name=file_name,
    )


def parse_gait(
    content: bytes,
    *,
    file_name: str,
    fmt: GaitFormat,
    body_weight_kg: float,
    knee_side: KneeSide,
    side: KneeSide | None = None,
    flexion_sign: FlexionSign = "auto",
) -> GaitCycle:
    """A gait file as every interface reads it (:func:`kneebrace.gait_import.read_gait_file`)."""
    check_gait_bytes(content, file_name=file_name, fmt=fmt)
    return checked(
        lambda: read_gait_file(
            io.BytesIO(content),
            file_name=file_name,
            format=fmt,
            body_weight_kg=body_weight_kg,
            knee_side=side or knee_side,
            flexion_sign=flexion_sign,
        ),
        file_name=file_name,
    )


def patient_for(code: str, profile: ProfileData, files: StoredFiles) -> Patient:
    """The :class:`kneebrace.patient.Patient` a stored profile describes (InvalidData if a
    referenced file is missing or out of range)."""

    gait = profile.gait
    binary = (
        gait.sha256
        if isinstance(gait, UploadedGait) and gait.format in BINARY_GAIT_FORMATS
        else None
    )

    def lookup(sha256: str, file_name: str) -> InputFile:
        if sha256 not in files:
            raise KneebraceDataError(
                DataProblem(f"no uploaded file with sha256 {sha256}", file=file_name)
            )
        content, uploaded = files[sha256]
        if sha256 != binary:
            decode_text(content, file_name=file_name)
        return InputFile(
            file_name, content, uploaded_at=None if uploaded is None else uploaded.isoformat()
        )

    return checked(
        lambda: patient_from_profile(profile.model_dump(mode="json"), code=code, files=lookup)
    )


def validate_profile_data(profile: ProfileData, files: StoredFiles) -> Patient:
    """Everything a profile refers to parses and fits; raises InvalidData otherwise.

    A profile on the built-in data only is not refitted: the shipped data is checked by the
    engine's own tests, and this keeps profile saves fast.
    """
    patient = patient_for("check", profile, files)
    if referenced_files(profile):
        checked(lambda: patient.knee_models)
        checked(patient.gait_cycle)
    return patient


def referenced_files(profile: ProfileData) -> dict[str, tuple[str, str]]:
    """sha256 -> (kind, file name) of every upload the profile refers to."""
    files: dict[str, tuple[str, str]] = {}
    for knee in ("intact", "deficient"):
        refs: KneeLaxity = getattr(profile.laxity, knee)
        for dof in ("ap", "ie"):
            ref = getattr(refs, dof)
            if isinstance(ref, UploadedFile):
                files[ref.sha256] = (laxity_kind(dof), ref.file_name)
    if isinstance(profile.gait, UploadedGait):
        files[profile.gait.sha256] = (gait_kind(profile.gait.format), profile.gait.file_name)
    return files
