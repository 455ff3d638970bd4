"""Pydantic models of the REST API and of a stored patient profile (one version's ``data``)."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from kneebrace.conventions import DEFAULT_BODY_WEIGHT_KG, FLEXION_MAX_DEG, PAM_MAX_FORCE_N
from kneebrace.safety import MAX_SLEW_RATE_N_PER_S, MIN_SLEW_RATE_N_PER_S, SoftLimits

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
    source: Literal["upload"] = "upload"
    sha256: Sha256
    file_name: SafeFileName
    format: Literal["csv", "mot"]


GaitRef = Annotated[DefaultGait | UploadedGait, Field(discriminator="source")]


class BracePlacement(_Strict):
    geometry: Literal["default"] = Field(default="default", description="named brace geometry")


class SoftLimitRow(_Strict):
    """One row of the clinician's soft-limit table (thesis Sec. 2.4.2; kneebrace.safety)."""

    flexion_deg: float = Field(ge=0.0, le=FLEXION_MAX_DEG, description="deg, 0-90")
    max_anterior_ap_mm: float | None = Field(
        default=None, ge=-30.0, le=50.0, description="mm, positive anterior; null = no AP limit"
    )
    max_internal_ie_deg: float | None = Field(
        default=None, ge=-45.0, le=60.0, description="deg, positive internal; null = no IE limit"
    )


class ControllerSettings(_Strict):
    """Thesis controller (Ch. 4) settings; defaults are the thesis values of Sec. 5.2-5.4."""

    r: float = Field(
        default=1.0, ge=0.0, le=1.0, description="AP-IE prioritisation (App. E), 1 = AP"
    )
    gamma_ap: float = Field(default=4.0, ge=0.0, le=20.0, description="AP learning gain (Eq. 4.3)")
    gamma_ie: float = Field(default=1.0, ge=0.0, le=20.0, description="IE learning gain (Eq. 4.3)")
    inverse_plant: bool = Field(
        default=True, description="inverse plant controller on (Sec. 4.4.1)"
    )
    f_max_n: float = Field(
        default=PAM_MAX_FORCE_N,
        gt=0.0,
        le=PAM_MAX_FORCE_N,
        description="PAM force limit in N, <= 80",
    )
    slew_rate_n_per_s: float = Field(
        default=16 * PAM_MAX_FORCE_N,
        ge=MIN_SLEW_RATE_N_PER_S,
        le=MAX_SLEW_RATE_N_PER_S,
        description="PAM rise/fall slew limit in N/s, 80-5120 (1-64 N_max/s, Sec. 5.5)",
    )
    soft_limits: list[SoftLimitRow] = Field(default_factory=list, max_length=91)

    @model_validator(mode="after")
    def _valid_table(self) -> ControllerSettings:
        angles = [row.flexion_deg for row in self.soft_limits]
        if any(b <= a for a, b in zip(angles, angles[1:], strict=False)):
            raise ValueError("soft_limits rows need strictly increasing flexion_deg")
        if self.soft_limits:
            self.soft_limits_for_engine()
        return self

    def soft_limits_for_engine(self) -> SoftLimits | None:
        """The table as :class:`kneebrace.safety.SoftLimits` (its checks apply: increasing
        flexion, a column given at every row or at none)."""
        if not self.soft_limits:
            return None
        return SoftLimits.from_points(
            [(r.flexion_deg, r.max_anterior_ap_mm, r.max_internal_ie_deg) for r in self.soft_limits]
        )


class ProfileData(_Strict):
    """Everything saved in one profile version."""

    knee_side: Literal["left", "right"] = "right"
    body_weight_kg: float = Field(
        default=DEFAULT_BODY_WEIGHT_KG, ge=20.0, le=300.0, description="kg"
    )
    laxity: LaxityDatasets = Field(default_factory=LaxityDatasets)
    gait: GaitRef = Field(default_factory=DefaultGait)
    brace: BracePlacement = Field(default_factory=BracePlacement)
    controller: ControllerSettings = Field(default_factory=ControllerSettings)
    notes: str = Field(default="", max_length=10_000)


class PatientCreate(_Strict):
    code: PatientCode
    profile: ProfileData = Field(default_factory=ProfileData)


class ProfileUpdate(_Strict):
    profile: ProfileData
    comment: str = Field(default="", max_length=500)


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


class MeOut(BaseModel):
    user_id: int | None
    clinic_id: int
    clinic: str
    role: str
    via: str
    scope: str
    display_name: str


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
    format_version: Literal[1] = 1
    code: PatientCode
    exported_at: datetime | None = None
    version: int | None = Field(default=None, ge=1)
    profile: ProfileData
    files: dict[Sha256, ExportedFile] = Field(default_factory=dict)


class SimulationRequest(_Strict):
    background: bool = Field(default=False, description="run as a background job (202 + job id)")
    flexion_deg: float | None = Field(
        default=None,
        ge=0.0,
        le=FLEXION_MAX_DEG,
        description="discrete flexion (Sec. 5.2); None = gait",
    )
    duration_s: float = Field(default=12.0, gt=0.0, le=120.0, description="simulated time in s")


class SimulationJobOut(BaseModel):
    job_id: int
    status: Literal["queued", "running", "done", "failed"]
    patient_code: str
    profile_version: int
    error: str = ""
    result: dict[str, Any] | None = None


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
