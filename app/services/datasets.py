"""Uploaded laxity and gait files through the engine's own checks (kneebrace.datasets, .laxity,
.gait): strict columns, finite values, physical ranges, monotone fits (thesis Sec. 3.3.5-3.3.6).

The engine raises :class:`kneebrace.errors.KneebraceDataError` with a list of problems; this
module turns that into :class:`InvalidData` (HTTP 422) and never stores anything itself.
"""

from __future__ import annotations

import io
from collections.abc import Callable, Mapping
from typing import Any, Literal

from app.schemas import GaitRef, KneeLaxity, ProfileData, UploadedFile, UploadedGait
from app.services.errors import InvalidData, Unavailable
from kneebrace.errors import DataProblem, KneebraceDataError, OperatingRangeError

Knee = Literal["intact", "deficient"]
Dof = Literal["ap", "ie"]
#: Maps a blob sha256 to its bytes (the caller decides where the bytes come from).
BlobLookup = Callable[[str], bytes]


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


def _engine(module: str, name: str) -> Any:
    import importlib

    try:
        return getattr(importlib.import_module(f"kneebrace.{module}"), name)
    except (ImportError, AttributeError):
        raise Unavailable(f"kneebrace.{module}.{name} is not available in this build") from None


def _run_check(call: Callable[[], Any], *, file_name: str | None) -> Any:
    try:
        return call()
    except KneebraceDataError as exc:
        raise InvalidData("the data failed the checks", problems=exc.problems) from None
    except (OperatingRangeError, ValueError) as exc:
        raise InvalidData(
            "the data failed the checks", problems=[DataProblem(str(exc), file=file_name)]
        ) from None


def parse_laxity(content: bytes, *, file_name: str, dof: str) -> Any:
    """One laxity table (``dof`` "ap" or "ie") as the engine reads it."""
    text = decode_text(content, file_name=file_name)
    read_laxity_csv = _engine("datasets", "read_laxity_csv")
    return _run_check(
        lambda: read_laxity_csv(io.StringIO(text), file_name=file_name, dof=dof),
        file_name=file_name,
    )


def parse_gait(
    content: bytes,
    *,
    file_name: str,
    fmt: str,
    body_weight_kg: float | None = None,
    knee_side: str | None = None,
) -> Any:
    """A gait profile from a CSV or an OpenSim .mot file (kneebrace.gait_import).

    A .mot file carries flexion only; its loads come from the normative profile scaled to the
    patient's body weight (thesis Sec. 4.3).
    """
    text = decode_text(content, file_name=file_name)
    module = "gait_import"
    if fmt == "csv":
        reader = _engine(module, "read_gait_csv")
        options: dict[str, Any] = {"body_weight_kg": body_weight_kg}
    else:
        reader = _engine(module, "read_opensim_mot")
        options = {
            "body_weight_kg": body_weight_kg,
            "fill_missing": "normative",
            "side": {"left": "l", "right": "r"}.get(knee_side or ""),
        }
    return _run_check(
        lambda: reader(io.StringIO(text), file_name=file_name, **options), file_name=file_name
    )


def _knee_data(knee: Knee, refs: KneeLaxity, blobs: BlobLookup) -> Any:
    load_default_laxity = _engine("datasets", "load_default_laxity")
    laxity_data = _engine("datasets", "LaxityData")
    default = load_default_laxity(knee)
    tables: dict[str, Any] = {}
    names = []
    for dof in ("ap", "ie"):
        ref = getattr(refs, dof)
        if isinstance(ref, UploadedFile):
            tables[dof] = parse_laxity(blobs(ref.sha256), file_name=ref.file_name, dof=dof)
            names.append(ref.file_name)
        else:
            tables[dof] = getattr(default, dof)
            names.append(f"{default.name} {dof}")
    if not any(isinstance(getattr(refs, dof), UploadedFile) for dof in ("ap", "ie")):
        return default
    return laxity_data(name=" + ".join(names), ap=tables["ap"], ie=tables["ie"])


def fitted_knees(profile: ProfileData, blobs: BlobLookup) -> tuple[Any, Any]:
    """Fit the intact and the deficient knee of a profile (thesis Sec. 3.3.5-3.3.6).

    Raises InvalidData if a table is malformed or cannot be fitted monotonically.
    """
    model_cls = _engine("laxity", "KneeLaxityModel")
    intact_data = _knee_data("intact", profile.laxity.intact, blobs)
    deficient_data = _knee_data("deficient", profile.laxity.deficient, blobs)
    intact = _run_check(lambda: model_cls.fit(intact_data), file_name=None)
    deficient = _run_check(lambda: model_cls.fit(deficient_data, reference=intact), file_name=None)
    return intact, deficient


def gait_profile(profile: ProfileData, blobs: BlobLookup) -> Any:
    """The profile's gait: the engine's normative gait (scaled to the body weight, thesis
    Sec. 4.3) or the parsed upload."""
    ref: GaitRef = profile.gait
    if isinstance(ref, UploadedGait):
        return parse_gait(
            blobs(ref.sha256),
            file_name=ref.file_name,
            fmt=ref.format,
            body_weight_kg=profile.body_weight_kg,
            knee_side=profile.knee_side,
        )
    normative_gait = _engine("gait", "normative_gait")
    return _run_check(lambda: normative_gait(body_weight_kg=profile.body_weight_kg), file_name=None)


def validate_profile_data(profile: ProfileData, blobs: BlobLookup) -> None:
    """Everything a profile refers to parses and fits; raises InvalidData otherwise.

    A profile on the default dataset only is not refitted: the shipped data is checked by the
    engine's own tests, and this keeps profile saves fast.
    """
    laxity_refs = [
        getattr(getattr(profile.laxity, k), d)
        for k in ("intact", "deficient")
        for d in ("ap", "ie")
    ]
    if any(isinstance(ref, UploadedFile) for ref in laxity_refs):
        fitted_knees(profile, blobs)
    if isinstance(profile.gait, UploadedGait):
        gait_profile(profile, blobs)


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


def blob_lookup(blobs: Mapping[str, bytes]) -> BlobLookup:
    def lookup(sha256: str) -> bytes:
        try:
            return blobs[sha256]
        except KeyError:
            raise InvalidData(
                "the profile refers to a file that does not exist",
                problems=[DataProblem(f"no uploaded file with sha256 {sha256}")],
            ) from None

    return lookup
