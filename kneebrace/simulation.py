"""Batch closed-loop runs and their summary (thesis Ch. 5).

One module of about 590 lines on purpose: :class:`RunSummary` (what every interface reports)
is defined beside the code that computes each of its fields from a run, so that a field and
its computation are read together.

:func:`simulate` runs a plant through a gait profile with one :class:`~kneebrace.loop.ClosedLoop`
(built by :func:`kneebrace.loop.build_closed_loop`, the same compiled loop a live dashboard
session steps, here in one call over the whole gait); :func:`simulate_patient` does so for a
:class:`~kneebrace.patient.Patient`, which is what ``kneebrace simulate --profile``, a REST
simulation and a dashboard session of that patient all run. Every run ends in a
:class:`RunSummary` that names what determined it: each setting, the sources of the knee data and
the gait with their content hashes, the scoring windows and the software version.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import numpy.typing as npt
import pandas as pd

from kneebrace.bounds import MIN_BOUND_RECOVERY_PCT, RunBounds, pct_of_bound, run_bounds
from kneebrace.conditions import RunConditions, mismatched_controller_model
from kneebrace.control.inverse_plant import InversePlantVariant
from kneebrace.conventions import DOFS, FLEXION_MAX_DEG, FLEXION_MIN_DEG
from kneebrace.datasets import COLUMNS
from kneebrace.extrapolation import ExtrapolationCount
from kneebrace.gait import CONTROL_RATE_HZ, GaitProfile
from kneebrace.gait_strides import estimate_stride_time_s
from kneebrace.geometry import BraceGeometry
from kneebrace.loop import (
    ControllerModel,
    Sensor,
    build_closed_loop,
    identify_patient_inverse_plant,
    patient_plant,
)
from kneebrace.metrics import (
    CycleRecovery,
    RecoveryAccumulator,
    ScoringKind,
    ScoringWindow,
    complete_stride_flags,
    complete_strides,
    first_stride_staying_above,
    max_sign_alternating_steps,
    recovery_over_window,
    scoring_windows,
    weighted_recovery,
)
from kneebrace.oracle import OracleSolution
from kneebrace.patient import DataSource, Patient, sha256_hex
from kneebrace.plant import KneeBracePlant, check_operating_range
from kneebrace.settings import BraceSettings
from kneebrace.version import __version__

__all__ = [
    "CYCLES_TO_FRACTION",
    "MIN_ORACLE_RECOVERY_PCT",
    "OracleSummary",
    "RecoveryWindow",
    "RunSummary",
    "SimulationResult",
    "simulate",
    "simulate_patient",
]

Array = npt.NDArray[np.float64]
Flexion = float | Literal["gait"]

#: "% of the oracle" is reported only where the bound's recovery is at least this (%).
MIN_ORACLE_RECOVERY_PCT = MIN_BOUND_RECOVERY_PCT
#: ``cycles_to_90pct_of_oracle``: the fraction of the bound a stride must reach and keep.
CYCLES_TO_FRACTION = 0.9
#: Default duration of a batch run, s (thesis Ch. 5 runs 12 s).
DEFAULT_DURATION_S = 12.0
#: What a batch run records of the loop (the series keeps all but ``reachable``, which is
#: counted; ``extrapolated`` is kept and counted, :mod:`kneebrace.extrapolation`).
RECORDED = (
    "braced_ap_mm",
    "braced_ie_deg",
    "requested_medial_n",
    "requested_lateral_n",
    "medial_n",
    "lateral_n",
    "pressure_medial_kpa",
    "pressure_lateral_kpa",
    "feedforward_ap_n",
    "feedforward_ie_n",
    "learned_ap_n",
    "learned_ie_n",
    "saturation_state",
    "reachable",
    "extrapolated",
)


@dataclass(frozen=True)
class RecoveryWindow:
    """Recovery (Eq. 5.1) over one scoring window (:class:`kneebrace.metrics.ScoringWindow`),
    both ends included.

    Attributes
    ----------
    start_s, end_s:
        The window, s since the start of the run.
    recovery_ap_pct, recovery_ie_pct:
        Recovery in percent; None where the deficient knee moves like the intact one.
    kind:
        How the window was chosen: ``"last_2_strides"`` (whole strides) or ``"thesis_2s"``.
    strides:
        The stride numbers in the window (:attr:`kneebrace.metrics.ScoringWindow.strides`).
    """

    start_s: float
    end_s: float
    recovery_ap_pct: float | None
    recovery_ie_pct: float | None
    kind: str
    strides: tuple[int, ...]

    def scoring_window(self) -> ScoringWindow:
        """The window without its recoveries."""
        return ScoringWindow(self.kind, self.start_s, self.end_s, tuple(self.strides))


@dataclass(frozen=True)
class OracleSummary:
    """The bounds of :mod:`kneebrace.bounds` over the same windows and strides as the run.

    Attributes
    ----------
    kind:
        The bound over ``last_window``: ``"per_sample"`` (the per-sample optimum) or
        ``"slew_limited"`` (the best trajectory within the PAM slew rate, used where the
        per-sample optimum steps faster than the slew rate allows).
    last_window, first_window:
        The bound's recovery over the run's windows (``first_window``: always per sample).
    per_cycle:
        The per-sample bound's recovery per complete stride (each stride's own Eq. 5.1).
    weighted_recovery_pct:
        The bound of ``J = r Rec_AP + (1 - r) Rec_IE`` over ``last_window``, %.
    peak_force_n:
        Largest force per PAM of the ``last_window`` bound, N.
    """

    kind: str
    last_window: RecoveryWindow
    first_window: RecoveryWindow
    per_cycle: list[CycleRecovery]
    weighted_recovery_pct: float | None
    peak_force_n: dict[str, float]


@dataclass(frozen=True)
class RunSummary:
    """Everything that determined a run and what came out of it (the JSON of
    ``kneebrace simulate --json`` and of a REST simulation).

    Attributes
    ----------
    software_version:
        ``kneebrace`` version that ran it.
    settings:
        Every clinician setting (:meth:`BraceSettings.to_dict`).
    inverse_plant_relaxation:
        Research option of the thesis controller (0.5; 1 = literal Eq. 4.1).
    patient:
        Patient code, knee side and body weight (kg); None for a plant given directly.
    sources:
        Where the knee data (``intact_ap`` ... ``deficient_ie``) and the gait come from, each
        ``{name, sha256, built_in}``; laxity entries are absent for a plant given directly.
    flexion:
        ``"gait"`` (the gait's own flexion) or the fixed flexion angle, deg.
    duration_s, rate_hz, n_samples, stride_samples:
        Length of the run, its sample rate, and the ILC iteration (gait cycle) in samples.
    scoring:
        How the windows were chosen (:data:`kneebrace.metrics.SCORING_KINDS`): the last and the
        first 2 complete strides (default), or the thesis's last and first 2 s.
    last_window, first_window:
        Recovery over the last and the first scoring window, each naming its kind, time span
        and strides.
    weighted_recovery_pct:
        ``J = r Rec_AP + (1 - r) Rec_IE`` over ``last_window`` (%), None where undefined.
    per_cycle:
        Recovery of every gait cycle (the first and the last may be partial).
    complete_strides:
        The numbers of the complete strides (heel strike to heel strike inside the run).
    max_sign_alternating_steps:
        Per PAM, the longest run of consecutive delivered-force steps in sustained sign
        alternation (:func:`kneebrace.metrics.max_sign_alternating_steps`).
    peak_force_n:
        Largest delivered force per PAM, N.
    unreachable_samples:
        Samples where a PAM could not deliver the commanded force (pressure or contraction).
    extrapolated_samples, outside_measured_range_pct:
        Samples where the knee model extrapolated beyond the measured laxity data, and their
        share of the run in % (:mod:`kneebrace.extrapolation`).
    beyond_thesis_range_samples, beyond_thesis_range_pct:
        Samples whose external load is beyond the thesis's operating range (+-400 N,
        +-12 500 N*mm; Sec. 3.7), and their share in %.
    extrapolation_notice:
        The clinician's line, e.g. "outside the measured cadaver range: 57 % of samples,
        extrapolated" (empty if nothing was extrapolated).
    measured_load_range:
        The measured load range the count refers to: ``{"ap_force_n": [low, high],
        "ie_torque_nmm": [low, high]}`` (N, N*mm), empty for a plant given without data.
    oracle:
        The oracle bound, or None if not computed.
    pct_of_oracle:
        The run's last-window recovery as % of the bound's, per DOF, where the bound is one:
        AP at r = 1, IE at r = 0; None with a reason in ``pct_of_oracle_reason`` otherwise
        (the other DOF, any DOF at 0 < r < 1, or a bound below
        :data:`MIN_ORACLE_RECOVERY_PCT`).
    j_reduction_pct_of_oracle:
        At 0 < r < 1: the run's ``J`` as % of the bound's ``J`` over ``last_window``; None with
        ``j_reduction_pct_of_oracle_reason`` otherwise.
    cycles_to_90pct_of_oracle:
        The first complete stride from which the prioritised DOF's recovery per stride (``J``
        at 0 < r < 1) stays at or above 90 % of the bound: each stride's own per-sample bound,
        or, where the slew rate binds, the ``last_window`` slew-limited bound. None if the
        last stride misses it or the oracle was not computed.
    """

    software_version: str
    settings: dict[str, Any]
    inverse_plant_relaxation: float
    patient: dict[str, Any] | None
    sources: dict[str, dict[str, Any]]
    flexion: Flexion
    duration_s: float
    rate_hz: float
    n_samples: int
    stride_samples: int
    scoring: str
    last_window: RecoveryWindow
    first_window: RecoveryWindow
    weighted_recovery_pct: float | None
    per_cycle: list[CycleRecovery]
    complete_strides: list[int]
    max_sign_alternating_steps: dict[str, int]
    peak_force_n: dict[str, float]
    unreachable_samples: int
    extrapolated_samples: int
    outside_measured_range_pct: float
    beyond_thesis_range_samples: int
    beyond_thesis_range_pct: float
    extrapolation_notice: str
    measured_load_range: dict[str, list[float]] = field(default_factory=dict)
    oracle: OracleSummary | None = None
    pct_of_oracle: dict[str, float | None] = field(default_factory=dict)
    pct_of_oracle_reason: dict[str, str | None] = field(default_factory=dict)
    conditions: dict[str, Any] = field(default_factory=dict)
    j_reduction_pct_of_oracle: float | None = None
    j_reduction_pct_of_oracle_reason: str | None = None
    cycles_to_90pct_of_oracle: int | None = None

    @property
    def recovery_ap_pct(self) -> float | None:
        """Last-window AP recovery, %."""
        return self.last_window.recovery_ap_pct

    @property
    def recovery_ie_pct(self) -> float | None:
        """Last-window IE recovery, %."""
        return self.last_window.recovery_ie_pct

    @property
    def extrapolation(self) -> ExtrapolationCount:
        """The extrapolation counts as one :class:`~kneebrace.extrapolation.ExtrapolationCount`."""
        return ExtrapolationCount(
            self.n_samples, self.extrapolated_samples, self.beyond_thesis_range_samples
        )

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready nested dict (non-finite numbers become None)."""
        return _jsonable(dataclasses.asdict(self))


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, float | np.floating):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    return value


@dataclass(frozen=True)
class SimulationResult:
    """A closed-loop run: the time series, the summary and the supervisor's log."""

    series: pd.DataFrame
    summary: RunSummary
    settings: BraceSettings
    fault_log: list[dict[str, object]] = field(default_factory=list)


def _stride_samples(gait: GaitProfile) -> int:
    stride_s = gait.stride_time_s
    if stride_s is None:
        stride_s = estimate_stride_time_s(gait.flexion_deg, gait.rate_hz)
    return max(2, int(round(stride_s * gait.rate_hz)))


def _cycle_index(gait: GaitProfile, stride_samples: int) -> npt.NDArray[np.intp]:
    if gait.stride_time_s is not None:
        return gait.cycle_index()
    return (np.arange(gait.n_samples) // stride_samples).astype(np.intp)


def _flexion_series(
    plant: KneeBracePlant, gait: GaitProfile, flexion: Flexion
) -> tuple[Array, tuple[float, ...] | None]:
    """Flexion per sample and the inverse-plant grid (None = every fitted angle)."""
    if flexion == "gait":
        return np.asarray(gait.flexion_deg, dtype=float), None
    angle = float(flexion)
    if not (math.isfinite(angle) and FLEXION_MIN_DEG <= angle <= FLEXION_MAX_DEG):
        raise ValueError(f"flexion must be 'gait' or an angle in [0, 90] deg, got {flexion!r}")
    return np.full(gait.n_samples, angle), (angle,)


def simulate(
    *,
    plant: KneeBracePlant,
    geometry: BraceGeometry,
    gait: GaitProfile,
    flexion: Flexion = "gait",
    settings: BraceSettings | None = None,
    with_oracle: bool = True,
    inverse_plant_relaxation: float = 0.5,
    reference: tuple[Array, Array, Array, Array] | None = None,
    sources: dict[str, DataSource] | None = None,
    patient: Patient | None = None,
    sensor: Sensor | None = None,
    controller_model: ControllerModel | None = None,
    conditions: RunConditions | None = None,
    scoring: ScoringKind = "last_2_strides",
    inverse_plant_identification: InversePlantVariant = "fine",
) -> SimulationResult:
    """Run the braced knee through ``gait`` with the clinician's settings.

    Parameters
    ----------
    plant, geometry:
        The knee plant and the brace geometry it was built with.
    gait:
        External loads (and flexion, for ``flexion="gait"``).
    flexion:
        ``"gait"`` (default) for the gait's own flexion (thesis Sec. 5.6), or a fixed angle in
        deg (the thesis's "discrete" experiments, Sec. 5.2-5.5).
    settings:
        The clinician's settings (default :class:`BraceSettings`); for the thesis's ideal
        actuators use ``slew_rate_n_per_s=5120`` (the supervisor's ceiling).
    with_oracle:
        Also compute the bounds (:mod:`kneebrace.bounds`).
    inverse_plant_relaxation:
        Research option of the thesis controller (1 = literal Eq. 4.1).
    scoring:
        Run option, not a clinician setting: score over whole strides (``"last_2_strides"``,
        default) or over the thesis's 2 s windows (``"thesis_2s"``, for reproduction).
    reference:
        The unbraced intact and deficient motion per sample ``(intact_ap_mm, intact_ie_deg,
        deficient_ap_mm, deficient_ie_deg)`` if already known (default: solved here).
    sources, patient:
        What the summary records about the inputs (:func:`simulate_patient` passes them).
    sensor:
        What the sensors report (:data:`kneebrace.loop.Sensor`: noise, NaN, dropouts); default
        the true pose, exactly.
    controller_model:
        The controller's own model of the knee and brace (default: the plant itself); the
        thesis controller's inverse plant is identified on it (model mismatch,
        :mod:`kneebrace.conditions`).
    conditions:
        What the summary records about the run's conditions (:func:`simulate_patient` passes
        them; the gait, sensor and controller model above already carry them out).
    inverse_plant_identification:
        Research option of the thesis controller (:func:`kneebrace.loop.
        identify_patient_inverse_plant`): ``"fine"`` (default) or ``"thesis"`` (tables only at
        the fitted flexion angles, extrapolated linearly; its loop chatters).
    """
    settings = settings or BraceSettings()
    n = gait.n_samples
    dt_s = 1.0 / gait.rate_hz
    flexion_deg, grid = _flexion_series(plant, gait, flexion)
    ap_force = np.asarray(gait.ap_force_n, dtype=float)
    ie_torque = np.asarray(gait.ie_torque_nmm, dtype=float)
    check_operating_range(flexion_deg, ap_force, ie_torque, what="gait")
    internal = plant if controller_model is None else controller_model[0]
    tables = identify_patient_inverse_plant(
        internal, flexion_deg=grid, variant=inverse_plant_identification
    )
    stride = _stride_samples(gait)
    loop = build_closed_loop(
        plant=plant,
        geometry=geometry,
        settings=settings,
        period_samples=stride,
        dt_s=dt_s,
        tables=tables,
        inverse_plant_relaxation=inverse_plant_relaxation,
        controller_model=controller_model,
    )
    if reference is None:
        unbraced = plant.solve(flexion_deg, ap_force, ie_torque, 0.0, 0.0)
        reference = (
            unbraced.intact_ap_mm,
            unbraced.intact_ie_deg,
            unbraced.deficient_ap_mm,
            unbraced.deficient_ie_deg,
        )
    reference_ap, reference_ie, deficient_ap, deficient_ie = (np.asarray(r) for r in reference)
    loop.sensor = sensor
    inputs = loop.inputs(
        flexion_deg=flexion_deg,
        ap_force_n=ap_force,
        ie_torque_nmm=ie_torque,
        reference_ap_mm=reference_ap,
        reference_ie_deg=reference_ie,
    )
    columns = loop.step(inputs, n, record=RECORDED)
    unreachable = int(n - np.count_nonzero(columns.pop("reachable")))
    saturation_state = columns.pop("saturation_state")

    cycle = _cycle_index(gait, stride)
    series = pd.DataFrame(
        {
            "time_s": np.asarray(gait.time_s, dtype=float),
            "cycle": cycle,
            "flexion_deg": flexion_deg,
            "ap_force_n": ap_force,
            "ie_torque_nmm": ie_torque,
            "intact_ap_mm": reference_ap,
            "intact_ie_deg": reference_ie,
            "deficient_ap_mm": deficient_ap,
            "deficient_ie_deg": deficient_ie,
            **columns,
            "saturation_state": saturation_state,
        }
    )
    if sources is None:
        samples = np.stack([gait.flexion_deg, gait.ap_force_n, gait.ie_torque_nmm])
        gait_source = DataSource(
            gait.source or "gait profile", sha256_hex(samples.astype("<f8").tobytes()), False
        )
        sources = {"gait": gait_source}
    summary = summarize(
        series,
        settings=settings,
        inverse_plant_relaxation=inverse_plant_relaxation,
        flexion=flexion,
        rate_hz=gait.rate_hz,
        stride_samples=stride,
        scoring=scoring,
        complete=complete_strides(
            cycle,
            complete_stride_flags(
                cycle, None if gait.stride_time_s is None else gait.gait_phase_pct, stride
            ),
        ),
        unreachable_samples=unreachable,
        sources=sources,
        patient=patient,
        measured_load_range={COLUMNS[dof][1]: list(plant.measured_load_range(dof)) for dof in DOFS},
    )
    if conditions is not None:
        summary = dataclasses.replace(summary, conditions=conditions.to_dict())
    if with_oracle:
        summary = with_oracle_bound(summary, plant, series)
    return SimulationResult(
        series=series, summary=summary, settings=settings, fault_log=loop.supervisor.fault_log()
    )


def simulate_patient(
    patient: Patient,
    settings: BraceSettings,
    *,
    duration_s: float = DEFAULT_DURATION_S,
    flexion: Flexion = "gait",
    with_oracle: bool = True,
    inverse_plant_relaxation: float = 0.5,
    conditions: RunConditions | None = None,
    scoring: ScoringKind = "last_2_strides",
) -> SimulationResult:
    """A batch run of this patient: the loop of :func:`kneebrace.loop.build_closed_loop` on the
    patient's knees, over the patient's gait cycle repeated for ``duration_s`` (s).

    ``conditions`` (:class:`kneebrace.conditions.RunConditions`, default nominal) vary the
    stride times, add sensor noise, choose the normative load timing or give the controller a
    mismatched model.

    This is the run a REST simulation and ``kneebrace simulate --profile`` make, and the sample
    stream a dashboard session of the patient plays (bit for bit: the unbraced reference is
    solved once per cycle and repeated, as the live session does).

    Raises
    ------
    KneebraceDataError
        An uploaded file that cannot be read or fitted (naming file, row and column).
    OperatingRangeError
        Gait loads beyond the knee model's hard limit (loads beyond the measured range inside
        it are extrapolated and counted in the summary).
    """
    conditions = conditions or RunConditions()
    plant, geometry = patient_plant(patient)
    cycle = conditions.gait_cycle(patient, CONTROL_RATE_HZ)
    gait = conditions.profile(cycle, duration_s)
    reference = None
    if flexion == "gait" and not conditions.stride_variability:
        unbraced = plant.solve(cycle.flexion_deg, cycle.ap_force_n, cycle.ie_torque_nmm, 0.0, 0.0)
        at = cycle.sample_index(0, gait.n_samples)
        reference = (
            np.asarray(unbraced.intact_ap_mm)[at],
            np.asarray(unbraced.intact_ie_deg)[at],
            np.asarray(unbraced.deficient_ap_mm)[at],
            np.asarray(unbraced.deficient_ie_deg)[at],
        )
    return simulate(
        plant=plant,
        geometry=geometry,
        gait=gait,
        flexion=flexion,
        settings=settings,
        with_oracle=with_oracle,
        inverse_plant_relaxation=inverse_plant_relaxation,
        reference=reference,
        sources=patient.sources(),
        patient=patient,
        sensor=conditions.sensor(),
        controller_model=mismatched_controller_model(patient)
        if conditions.model_mismatch
        else None,
        conditions=conditions,
        scoring=scoring,
    )


def _window(series: pd.DataFrame, window: ScoringWindow, prefix: str = "") -> RecoveryWindow:
    t = series["time_s"].to_numpy()
    values: dict[str, float | None] = {}
    for dof, unit in (("ap", "mm"), ("ie", "deg")):
        try:
            values[dof] = recovery_over_window(
                t,
                series[f"{prefix}braced_{dof}_{unit}"].to_numpy(),
                series[f"intact_{dof}_{unit}"].to_numpy(),
                series[f"deficient_{dof}_{unit}"].to_numpy(),
                window.start_s,
                window.end_s,
            )
        except ValueError:
            values[dof] = None
    return RecoveryWindow(
        window.start_s, window.end_s, values["ap"], values["ie"], window.kind, window.strides
    )


def _weighted(r: float, ap: float | None, ie: float | None) -> float | None:
    """J (%) from the two recoveries: the prioritised one at r = 1 or 0."""
    if r == 1.0:
        return ap
    if r == 0.0:
        return ie
    return None if ap is None or ie is None else weighted_recovery(r, ap, ie)


def summarize(
    series: pd.DataFrame,
    *,
    settings: BraceSettings,
    inverse_plant_relaxation: float,
    flexion: Flexion,
    rate_hz: float,
    stride_samples: int,
    scoring: ScoringKind,
    complete: list[int],
    unreachable_samples: int,
    sources: dict[str, DataSource],
    patient: Patient | None,
    measured_load_range: dict[str, list[float]] | None = None,
) -> RunSummary:
    """The :class:`RunSummary` of a run's time series (without the oracle); ``complete``: the
    complete strides' numbers, ``scoring``: how the windows are chosen."""
    t = series["time_s"].to_numpy()
    windows = scoring_windows(t, series["cycle"].to_numpy(), complete, scoring)
    last, first = (_window(series, w) for w in windows)
    accumulator = RecoveryAccumulator()
    accumulator.add(
        series["cycle"].to_numpy(),
        braced_ap=series["braced_ap_mm"].to_numpy(),
        intact_ap=series["intact_ap_mm"].to_numpy(),
        deficient_ap=series["deficient_ap_mm"].to_numpy(),
        braced_ie=series["braced_ie_deg"].to_numpy(),
        intact_ie=series["intact_ie_deg"].to_numpy(),
        deficient_ie=series["deficient_ie_deg"].to_numpy(),
    )
    count = ExtrapolationCount.from_flags(
        series["extrapolated"].to_numpy(),
        series["ap_force_n"].to_numpy(),
        series["ie_torque_nmm"].to_numpy(),
    )
    return RunSummary(
        software_version=__version__,
        settings=settings.to_dict(),
        inverse_plant_relaxation=inverse_plant_relaxation,
        patient=None
        if patient is None
        else {
            "code": patient.code,
            "knee_side": patient.knee_side,
            "body_weight_kg": patient.body_weight_kg,
        },
        sources={name: source.as_dict() for name, source in sources.items()},
        flexion=flexion,
        duration_s=float(t[-1] - t[0]),
        rate_hz=float(rate_hz),
        n_samples=int(t.size),
        stride_samples=int(stride_samples),
        scoring=scoring,
        last_window=last,
        first_window=first,
        weighted_recovery_pct=_weighted(
            settings.priority_r, last.recovery_ap_pct, last.recovery_ie_pct
        ),
        per_cycle=accumulator.cycles(),
        complete_strides=list(complete),
        max_sign_alternating_steps={
            pam: max_sign_alternating_steps(series[f"{pam}_n"].to_numpy())
            for pam in ("medial", "lateral")
        },
        peak_force_n={
            "medial": float(series["medial_n"].max()),
            "lateral": float(series["lateral_n"].max()),
        },
        unreachable_samples=int(unreachable_samples),
        extrapolated_samples=count.extrapolated_samples,
        outside_measured_range_pct=count.extrapolated_pct,
        beyond_thesis_range_samples=count.beyond_thesis_range_samples,
        beyond_thesis_range_pct=count.beyond_thesis_range_pct,
        extrapolation_notice=count.notice(),
        measured_load_range=measured_load_range or {},
    )


def oracle_bounds(plant: KneeBracePlant, series: pd.DataFrame, summary: RunSummary) -> RunBounds:
    """The bounds (:func:`kneebrace.bounds.run_bounds`) of a run's conditions, windows, r, f_max
    and slew rate: they depend on nothing the controller does, so runs that share these share
    them."""
    settings = summary.settings
    return run_bounds(
        plant,
        series,
        last=summary.last_window.scoring_window(),
        first=summary.first_window.scoring_window(),
        complete_strides=summary.complete_strides,
        priority_r=float(settings["priority_r"]),
        f_max_n=float(settings["f_max_n"]),
        slew_rate_n_per_s=float(settings["slew_rate_n_per_s"]),
        rate_hz=summary.rate_hz,
    )


def _bound_frame(series: pd.DataFrame, at: npt.NDArray[np.intp], solution: OracleSolution):
    return series.iloc[at].assign(
        oracle_braced_ap_mm=solution.braced_ap_mm, oracle_braced_ie_deg=solution.braced_ie_deg
    )


def with_oracle_bound(
    summary: RunSummary,
    plant: KneeBracePlant,
    series: pd.DataFrame,
    *,
    bounds: RunBounds | None = None,
) -> RunSummary:
    """``summary`` with the bounds' recovery over the same windows and strides and the run's %
    of them (``bounds``: those of these conditions if already known, :func:`oracle_bounds`)."""
    if bounds is None:
        bounds = oracle_bounds(plant, series, summary)
    r = float(summary.settings["priority_r"])
    last = _window(
        _bound_frame(series, bounds.last_at, bounds.last),
        summary.last_window.scoring_window(),
        "oracle_",
    )
    first = _window(
        _bound_frame(series, bounds.first_at, bounds.first),
        summary.first_window.scoring_window(),
        "oracle_",
    )
    strides = _bound_frame(series, bounds.per_stride_at, bounds.per_stride)
    accumulator = RecoveryAccumulator()
    if len(strides):
        accumulator.add(
            strides["cycle"].to_numpy(),
            braced_ap=strides["oracle_braced_ap_mm"].to_numpy(),
            intact_ap=strides["intact_ap_mm"].to_numpy(),
            deficient_ap=strides["deficient_ap_mm"].to_numpy(),
            braced_ie=strides["oracle_braced_ie_deg"].to_numpy(),
            intact_ie=strides["intact_ie_deg"].to_numpy(),
            deficient_ie=strides["deficient_ie_deg"].to_numpy(),
        )
    oracle = OracleSummary(
        kind=bounds.last_kind,
        last_window=last,
        first_window=first,
        per_cycle=accumulator.cycles(),
        weighted_recovery_pct=_weighted(r, last.recovery_ap_pct, last.recovery_ie_pct),
        peak_force_n={
            "medial": float(bounds.last.f_medial_n.max()),
            "lateral": float(bounds.last.f_lateral_n.max()),
        },
    )
    pct: dict[str, float | None] = {}
    reason: dict[str, str | None] = {}
    for dof, bounded in (("ap", r == 1.0), ("ie", r == 0.0)):
        if not bounded:
            pct[dof] = None
            reason[dof] = (
                f"at r = {r:g} the bound is of the weighted objective J (see "
                "j_reduction_pct_of_oracle), not of each DOF"
                if 0.0 < r < 1.0
                else f"at r = {r:g} the bound is of the prioritised DOF only; this one only "
                "breaks ties"
            )
            continue
        value = getattr(summary.last_window, f"recovery_{dof}_pct")
        best = getattr(last, f"recovery_{dof}_pct")
        pct[dof], reason[dof] = pct_of_bound(value, best)
    j_pct: float | None = None
    j_reason: str | None = f"at r = {r:g} J is one DOF's recovery: see pct_of_oracle"
    if 0.0 < r < 1.0:
        j_pct, j_reason = pct_of_bound(summary.weighted_recovery_pct, oracle.weighted_recovery_pct)
    return dataclasses.replace(
        summary,
        oracle=oracle,
        pct_of_oracle=pct,
        pct_of_oracle_reason=reason,
        j_reduction_pct_of_oracle=j_pct,
        j_reduction_pct_of_oracle_reason=j_reason,
        cycles_to_90pct_of_oracle=_cycles_to_fraction(summary, oracle, r),
    )


def _cycles_to_fraction(summary: RunSummary, oracle: OracleSummary, r: float) -> int | None:
    """:attr:`RunSummary.cycles_to_90pct_of_oracle`."""
    ours = {c.cycle: c for c in summary.per_cycle}
    bound = {c.cycle: c for c in oracle.per_cycle}
    strides = [k for k in summary.complete_strides if k in ours and k in bound]

    def j(cycle: CycleRecovery) -> float | None:
        return _weighted(r, cycle.recovery_ap_pct, cycle.recovery_ie_pct)

    values = [j(ours[k]) for k in strides]
    if oracle.kind == "slew_limited":
        bounds = [oracle.weighted_recovery_pct] * len(strides)
    else:
        bounds = [j(bound[k]) for k in strides]
    return first_stride_staying_above(strides, values, bounds, CYCLES_TO_FRACTION)
