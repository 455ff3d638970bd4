"""Pydantic models of the REST API and of a stored patient profile (one version's ``data``)."""

from __future__ import annotations

import dataclasses
from datetime import datetime
from typing import TYPE_CHECKING, Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, create_model, field_validator, model_validator

from kneebrace.conventions import DEFAULT_BODY_WEIGHT_KG, FLEXION_MAX_DEG, FLEXION_MIN_DEG
from kneebrace.gait_import import GaitFormat
from kneebrace.profile import PROFILE_FORMAT_VERSION, upgrade_profile
from kneebrace.settings import (
    BODY_WEIGHT,
    CONTROLLER_KINDS,
    SOFT_LIMIT_RANGES,
    BraceSettings,
    field_docs,
    number_specs,
)
from kneebrace.simulation import DEFAULT_DURATION_S, RunSummary

#: Pseudonymous patient code: no names, no dots or slashes (never usable as a path).
PATIENT_CODE_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_-]{1,31}$"
PatientCode = Annotated[str, Field(pattern=PATIENT_CODE_PATTERN, examples=["P-0001"])]
Sha256 = Annotated[str, Field(pattern=r"^[0-9a-f]{64}$")]
SafeFileName = Annotated[str, Field(min_length=1, max_length=120, pattern=r"^[^/\\\x00-\x1f]+$")]

DEFAULT_DATASET_NAME = "cadaver C926B_R"
#: Named brace geometries the engine knows (kneebrace.geometry default placement).
KNOWN_GEOMETRIES = ("default",)


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class DefaultDataset(_Strict):
    """The shipped cadaver data (thesis Sec. 2.6.2, App. F/G)."""

    source: Literal["default"] = "default"
    name: Literal["cadaver C926B_R"] = "cadaver C926B_R"


class UploadedFile(_Strict):
    """An upload, stored content-addressed; ``file_name`` is only a label for messages."""

    source: Literal["upload"] = "upload"
    sha256: Sha256
    file_name: SafeFileName


DatasetRef = Annotated[DefaultDataset | UploadedFile, Field(discriminator="source")]


class KneeLaxity(_Strict):
    """Laxity data of one knee state: AP (force vs displacement) and IE (torque vs rotation)."""

    ap: DatasetRef = Field(default_factory=DefaultDataset)
    ie: DatasetRef = Field(default_factory=DefaultDataset)


class LaxityDatasets(_Strict):
    intact: KneeLaxity = Field(default_factory=KneeLaxity, description="healthy (ACL intact) knee")
    deficient: KneeLaxity = Field(default_factory=KneeLaxity, description="injured (ACL deficient)")


class DefaultGait(_Strict):
    source: Literal["default"] = "default"


class UploadedGait(_Strict):
    """An uploaded gait file and how to read it (``kneebrace.gait_import.read_gait_file``)."""

    source: Literal["upload"] = "upload"
    sha256: Sha256
    file_name: SafeFileName
    format: GaitFormat = Field(description="csv, mot (OpenSim .mot/.sto) or c3d")
    side: Literal["left", "right"] | None = Field(
        default=None,
        description="knee of a motion or C3D file with both knees; null = the patient's knee",
    )
    flexion_sign: Literal["auto", "positive", "negative"] = Field(
        default="auto",
        description="knee-angle sign of a motion file: negative in flexion (OpenSim gait2392), "
        "positive, or detected from the data",
    )


GaitRef = Annotated[DefaultGait | UploadedGait, Field(discriminator="source")]


class BracePlacement(_Strict):
    geometry: Literal["default"] = Field(default="default", description="named brace geometry")


def _soft_limit_row_model() -> type[BaseModel]:
    """One soft-limit row, with the column ranges of :mod:`kneebrace.safety`."""
    ap_low, ap_high = SOFT_LIMIT_RANGES["max_anterior_ap_mm"]
    ie_low, ie_high = SOFT_LIMIT_RANGES["max_internal_ie_deg"]
    return create_model(
        "SoftLimitRow",
        __base__=_Strict,
        __doc__="One row of the clinician's soft-limit table (thesis Sec. 2.4.2).",
        flexion_deg=(float, Field(ge=FLEXION_MIN_DEG, le=FLEXION_MAX_DEG, description="deg")),
        max_anterior_ap_mm=(
            float | None,
            Field(
                default=None,
                ge=ap_low,
                le=ap_high,
                description="mm, positive anterior; null = no AP limit",
            ),
        ),
        max_internal_ie_deg=(
            float | None,
            Field(
                default=None,
                ge=ie_low,
                le=ie_high,
                description="deg, positive internal; null = no IE limit",
            ),
        ),
    )


SoftLimitRow = _soft_limit_row_model()


class _SettingsBase(_Strict):
    """Every setting a clinician tunes: :class:`kneebrace.settings.BraceSettings` as JSON."""

    def to_engine(self) -> BraceSettings:
        """The engine's :class:`kneebrace.settings.BraceSettings` (its checks apply)."""
        return BraceSettings.from_dict(self.model_dump())

    @model_validator(mode="after")
    def _check_with_engine(self) -> _SettingsBase:
        self.to_engine()  # cross-field checks (the soft-limit table) are the engine's
        return self


def _settings_model() -> type[_SettingsBase]:
    """The REST/storage model of :class:`kneebrace.settings.BraceSettings`, generated from its
    fields: the same names, defaults, ranges and descriptions (one source of truth)."""
    defaults = BraceSettings()
    specs = number_specs()
    docs = field_docs()
    fields: dict[str, Any] = {}
    for f in dataclasses.fields(BraceSettings):
        if f.name in specs:
            spec = specs[f.name]
            unit = f" [{spec.unit}]" if spec.unit else ""
            annotation: Any = float
            info = Field(
                default=getattr(defaults, f.name),
                ge=spec.low,
                le=spec.high,
                description=f"{spec.label}{unit}, {spec.low:g}-{spec.high:g}. {spec.doc}",
            )
        elif f.name == "soft_limits":
            annotation = list[SoftLimitRow]  # type: ignore[valid-type]
            info = Field(default_factory=list, max_length=91, description=docs[f.name])
        elif f.name == "controller":
            annotation = Literal[CONTROLLER_KINDS]
            info = Field(default=defaults.controller, description=docs[f.name])
        else:
            annotation = bool
            info = Field(default=getattr(defaults, f.name), description=docs[f.name])
        fields[f.name] = (annotation, info)
    # named as its module attribute, so it pickles (process pools) and reads as such in OpenAPI
    return create_model("SettingsModel", __base__=_SettingsBase, **fields)


if TYPE_CHECKING:  # the generated model's fields are the engine's; its base has to_engine()
    SettingsModel = _SettingsBase
else:
    SettingsModel = _settings_model()


class Recovery(_Strict):
    """Eq. 5.1 recovery over the final 2 s of the walk, % (null: the run failed)."""

    ap_pct: float | None = None
    ie_pct: float | None = None


class PatientLaxity(_Strict):
    """The patient's injury as the cohort study measures it (``kneebrace.cohort.position``)."""

    ap_side_to_side_mm: float = Field(description="anterior side-to-side difference, mm")
    ie_increase_deg: float = Field(description="internal-rotation increase, deg")


class TuningStudy(_Strict):
    """The search that produced a suggestion (``kneebrace.tuning.suggestion_document``)."""

    optimiser: str = Field(max_length=200)
    bounds: dict[str, tuple[float, float]] = Field(description="tuned setting -> [low, high]")
    ap_weight: float = Field(ge=0.0, le=1.0, description="score = w AP + (1 - w) IE")
    min_recovery_pct: float | None = None
    score: float
    current_score: float | None = None
    evaluations: int = Field(ge=0)
    seconds: float = Field(ge=0.0)
    seed: int
    duration_s: float = Field(gt=0.0)
    time_budget_s: float = Field(gt=0.0)
    based_on_version: int = Field(ge=1, description="the profile version that was tuned")
    software_version: str = Field(max_length=64)
    created_at: datetime


class SuggestedSettings(_Strict):
    """Settings a tuning study suggests for this patient; they run only once applied (a new
    version whose ``settings`` are these)."""

    settings: SettingsModel
    expected_recovery: Recovery
    current_settings: SettingsModel = Field(description="the settings that were tuned")
    current_recovery: Recovery = Field(description="of the settings that were tuned")
    laxity: PatientLaxity
    study: TuningStudy


class ProfileData(_Strict):
    """Everything saved in one profile version (``kneebrace.profile`` documents the format)."""

    format_version: Literal[2] = PROFILE_FORMAT_VERSION
    knee_side: Literal["left", "right"] = "right"
    body_weight_kg: float = Field(
        default=DEFAULT_BODY_WEIGHT_KG,
        ge=BODY_WEIGHT.low,
        le=BODY_WEIGHT.high,
        description=f"kg, {BODY_WEIGHT.low:g}-{BODY_WEIGHT.high:g}. {BODY_WEIGHT.doc}",
    )
    laxity: LaxityDatasets = Field(default_factory=LaxityDatasets)
    gait: GaitRef = Field(default_factory=DefaultGait)
    brace: BracePlacement = Field(default_factory=BracePlacement)
    settings: SettingsModel = Field(default_factory=SettingsModel)
    suggested: SuggestedSettings | None = Field(
        default=None, description="the last tuning study's suggestion (POST .../tuning)"
    )
    notes: str = Field(default="", max_length=10_000)


def missing_fields(model: type[BaseModel], data: object, path: str = "") -> list[str]:
    """Paths of the fields ``data`` leaves out (recursively through nested models): a full
    replacement (PUT) must state every field whose default is not null."""
    if not isinstance(data, dict):
        return []
    out: list[str] = []
    for name, info in model.model_fields.items():
        where = f"{path}{name}"
        if name not in data:
            if info.default is not None or info.default_factory is not None:
                out.append(where)
            continue
        annotation = info.annotation
        if isinstance(annotation, type) and issubclass(annotation, BaseModel):
            out += missing_fields(annotation, data[name], f"{where}.")
    return out


class PatientCreate(_Strict):
    code: PatientCode
    profile: ProfileData = Field(default_factory=ProfileData)


class ProfileUpdate(_Strict):
    """A whole new profile version (PUT): every field must be given; use PATCH to change some."""

    profile: ProfileData
    comment: str = Field(default="", max_length=500)

    @model_validator(mode="before")
    @classmethod
    def _complete(cls, data: Any) -> Any:
        if isinstance(data, dict):
            missing = missing_fields(ProfileData, data.get("profile"))
            if missing:
                raise ValueError(
                    "a PUT replaces the whole profile, so every field is needed; missing: "
                    + ", ".join(missing)
                    + " (send only the changes with PATCH, application/merge-patch+json)"
                )
        return data


class PatientOut(BaseModel):
    code: str
    clinic: str
    archived: bool
    version: int
    etag: str
    updated_at: datetime
    profile: ProfileData


class PatientSummary(BaseModel):
    code: str
    archived: bool
    version: int
    knee_side: str
    updated_at: datetime


class VersionOut(BaseModel):
    version: int
    created_at: datetime
    created_by: str
    comment: str


class VersionDetail(VersionOut):
    profile: ProfileData


class DiffEntry(BaseModel):
    path: str
    old: Any = None
    new: Any = None


class VersionDiff(BaseModel):
    from_version: int
    to_version: int
    changes: list[DiffEntry]


class ProblemOut(BaseModel):
    file: str | None = None
    row: int | None = None
    column: str | None = None
    flexion_deg: float | None = None
    reason: str


class ErrorDetail(BaseModel):
    code: str
    message: str
    problems: list[ProblemOut] = Field(default_factory=list)


class ErrorBody(BaseModel):
    """The one error shape of every 4xx/5xx response."""

    error: ErrorDetail


class LoginIn(_Strict):
    username: str = Field(min_length=1, max_length=64)
    password: str = Field(min_length=1, max_length=256)


class PasswordChangeIn(_Strict):
    current_password: str = Field(min_length=1, max_length=256)
    new_password: str = Field(min_length=1, max_length=256)


class MeOut(BaseModel):
    user_id: int | None
    clinic_id: int
    clinic: str
    role: str
    via: str
    scope: str
    display_name: str
    must_change_password: bool = False


class UploadOut(BaseModel):
    sha256: str
    size_bytes: int
    kind: str
    patient: PatientOut


class ExportedFile(_Strict):
    kind: Literal["laxity-ap", "laxity-ie", "gait-csv", "gait-mot"]
    file_name: SafeFileName
    content: str = Field(max_length=64 * 1024 * 1024)


class ProfileExport(_Strict):
    """A whole profile as one portable JSON document, datasets embedded."""

    format: Literal["kneebrace-profile"] = "kneebrace-profile"
    format_version: Literal[1] = Field(
        default=1, description="the export wrapper's format; the profile has its own"
    )
    code: PatientCode
    exported_at: datetime | None = None
    version: int | None = Field(default=None, ge=1)
    profile: ProfileData
    files: dict[Sha256, ExportedFile] = Field(default_factory=dict)

    @field_validator("profile", mode="before")
    @classmethod
    def _current_format(cls, value: Any) -> Any:
        """Exports of kneebrace 0.1 hold version-1 profiles: read them as version 2."""
        return upgrade_profile(value) if isinstance(value, dict) else value


class SimulationRequest(_Strict):
    """A run of the patient's current profile; left at its defaults it is the run
    ``kneebrace simulate --profile <export>`` makes (gait flexion, 12 s)."""

    background: bool = Field(default=False, description="run as a background job (202 + job id)")
    flexion_deg: float | None = Field(
        default=None,
        ge=FLEXION_MIN_DEG,
        le=FLEXION_MAX_DEG,
        description="fixed flexion in deg (the thesis's discrete runs, Sec. 5.2); null = the "
        "gait's own flexion",
    )
    duration_s: float = Field(
        default=DEFAULT_DURATION_S, gt=0.0, le=120.0, description="simulated time in s"
    )


class SimulationOut(BaseModel):
    """A finished run: the summary (what determined it and what came out), the time series
    (decimated evenly to at most 2000 points per column) and the supervisor's log."""

    summary: RunSummary
    series: dict[str, list[float | int | None]]
    fault_log: list[dict[str, Any]]


class SimulationJobOut(BaseModel):
    job_id: int
    status: Literal["queued", "running", "done", "failed"]
    patient_code: str
    profile_version: int
    error: str = ""
    result: SimulationOut | None = None


class TuningRequest(_Strict):
    """A tuning study of the patient's current profile (``kneebrace.tuning.tune_settings``)."""

    ap_weight: float = Field(
        default=0.5, ge=0.0, le=1.0, description="weight of AP recovery against IE, 0-1"
    )
    bounds: dict[str, tuple[float, float]] = Field(
        default_factory=dict,
        description="the clinician's [low, high] per tuned setting (priority_r, "
        "gamma_ap_n_per_mm, gamma_ie_n_per_deg, slew_rate_n_per_s); missing: its full range",
    )
    min_recovery_pct: float | None = Field(
        default=None, ge=-100.0, le=100.0, description="floor on each DoF's recovery, %"
    )
    time_budget_s: float = Field(default=60.0, ge=0.1, le=60.0, description="search time, s")
    seed: int = Field(default=0, ge=0, le=2**31 - 1)


class TuningJobOut(BaseModel):
    job_id: int
    status: Literal["queued", "running", "done", "failed"]
    patient_code: str
    profile_version: int = Field(description="the version that was tuned")
    error: str = ""
    suggested_version: int | None = Field(
        default=None, description="the new version holding the suggestion (when done)"
    )
    suggested: SuggestedSettings | None = None


class AuditOut(BaseModel):
    id: int
    at: datetime
    actor: str
    action: str
    target: str
    outcome: str
    detail: str


class HealthOut(BaseModel):
    status: Literal["ok"]
