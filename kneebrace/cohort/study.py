"""A cohort study: every patient of a cohort under every arm (controller and settings), as one
tidy table with a row per patient and arm (:data:`RESULT_COLUMNS`).

The work is done in chunks of patients (:func:`simulate_chunk`): each chunk builds its
patients' models (:mod:`kneebrace.cohort.virtual`) and steps all their runs at once on the
compiled kernel (:func:`kneebrace.kernel.run_batch`, patients as models of one batch). A chunk
depends on its rows and the arms only, so any engine (:mod:`kneebrace.cohort.engine`) that
runs the chunks gives the same table, bit for bit.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Final

import numpy as np
import numpy.typing as npt
import pandas as pd

from kneebrace.bounds import prioritised_pct_of_bound
from kneebrace.cohort.bounds import oracle_recovery_pct
from kneebrace.cohort.population import check_cohort
from kneebrace.cohort.runs import run_isolated
from kneebrace.cohort.virtual import (
    internal_rotation_increase_deg,
    virtual_gait,
    virtual_loop_model,
)
from kneebrace.kernel import LoopModel
from kneebrace.laxity.scaling import anterior_side_to_side_mm
from kneebrace.loop import run_config
from kneebrace.metrics import _recovery_from_means  # Eq. 5.1 from two mean absolute errors
from kneebrace.settings import BraceSettings

__all__ = [
    "CONVERGED_WITHIN_PCT",
    "ORACLE_EVERY",
    "RESULT_COLUMNS",
    "WINDOW_S",
    "StudyArm",
    "controller_arms",
    "scoring_slice",
    "simulate_chunk",
]

#: The shortest run, s (recovery is scored over the last 2 complete strides, as a run's
#: ``last_window``: :func:`scoring_slice`).
WINDOW_S: Final = 2.0
#: A run has converged from the first stride after which every stride's recovery (AP and IE)
#: stays within this many percentage points of the final window's.
CONVERGED_WITHIN_PCT: Final = 5.0
#: The bound is solved on every ``ORACLE_EVERY``-th sample of the final window: every sample,
#: so that it bounds the run's recovery over the same samples (a subsample's optimum only
#: estimates the window's, and a run could beat the estimate). It is the per-sample optimum of
#: the window's J (kneebrace.oracle), a bound at any slew rate, looser than the slew-limited
#: bound where the PAMs' slew binds.
ORACLE_EVERY: Final = 1

_RECORDED: Final = ("braced_ap_mm", "braced_ie_deg", "medial_n", "lateral_n", "extrapolated")

#: Column -> description of the study table, in order.
RESULT_COLUMNS: Final[dict[str, str]] = {
    "patient_id": "virtual patient code",
    "arm": "controller and settings name",
    "controller": "controller kind (kneebrace.settings.CONTROLLER_KINDS)",
    "priority_r": "AP-IE priority r",
    "gamma_ap_n_per_mm": "AP learning gain, N/mm",
    "gamma_ie_n_per_deg": "IE learning gain, N/deg",
    "slew_rate_n_per_s": "PAM slew rate, N/s",
    "body_weight_kg": "body weight, kg",
    "stride_time_s": "mean stride time, s",
    "ap_side_to_side_mm": "anterior side-to-side difference (30 deg, 133 N) of the model, mm",
    "ie_increase_deg": "internal-rotation increase (30 deg, 5 N*m) of the model, deg",
    "recovery_ap_pct": "Eq. 5.1 AP recovery over the last 2 complete strides, %",
    "recovery_ie_pct": "Eq. 5.1 IE recovery over the last 2 complete strides, %",
    "oracle_ap_pct": "the bound's AP recovery over the last 2 complete strides, %",
    "oracle_ie_pct": "the bound's IE recovery over the last 2 complete strides, %",
    "pct_of_oracle_ap": "AP recovery as % of the bound's, at r = 1 only (NaN elsewhere, and "
    "where the bound is below 5 %: kneebrace.bounds.prioritised_pct_of_bound)",
    "pct_of_oracle_ie": "IE recovery as % of the bound's, at r = 0 only (NaN elsewhere, and "
    "where the bound is below 5 %)",
    "j_reduction_pct_of_oracle": "J = r Rec_AP + (1 - r) Rec_IE as % of the bound's J, at "
    "0 < r < 1 only (NaN elsewhere)",
    "peak_medial_n": "largest medial PAM force, N",
    "peak_lateral_n": "largest lateral PAM force, N",
    "strides_to_converge": "strides before recovery settles (CONVERGED_WITHIN_PCT); NaN: never",
    "fault": "supervisor fault latched at the end ('' = none)",
    "extrapolated_pct": "samples outside the measured cadaver load range, %",
    "negative_recovery": "AP or IE recovery below 0 (the brace made it worse)",
    "error": "why the run has no result ('' = it ran)",
    "failed": "negative recovery, a fault or an error",
}


@dataclass(frozen=True)
class StudyArm:
    """One arm of a study: a name and the settings every patient runs with."""

    name: str
    settings: BraceSettings


def controller_arms(
    controllers: Sequence[str], *, settings: BraceSettings | None = None
) -> tuple[StudyArm, ...]:
    """One arm per controller kind, each with ``settings`` (default :class:`BraceSettings`).

    Raises
    ------
    ValueError
        For an unknown controller (:data:`kneebrace.settings.CONTROLLER_KINDS`) or none.
    """
    if not controllers:
        raise ValueError("a study needs at least one controller")
    base = settings or BraceSettings()
    return tuple(StudyArm(kind, base.replace(controller=kind)) for kind in controllers)


@dataclass(frozen=True)
class _Patient:
    row: pd.Series
    model: LoopModel
    gait_inputs: dict[str, np.ndarray]
    deficient: tuple[np.ndarray, np.ndarray]
    stride_starts: np.ndarray
    period_samples: int
    rate_hz: float


def _prepare(row: pd.Series, duration_s: float) -> _Patient:
    model = virtual_loop_model(row)
    gait = virtual_gait(row, duration_s=duration_s)
    flex, ap, ie = gait.flexion_deg, gait.ap_force_n, gait.ie_torque_nmm
    # The reference is the healthy knee under the same loads (thesis Sec. 4.3).
    intact_ap, intact_ie, deficient_ap, deficient_ie = model.plant.solve_unbraced(flex, ap, ie)
    return _Patient(
        row=row,
        model=model,
        gait_inputs={
            "flexion_deg": flex,
            "ap_force_n": ap,
            "ie_torque_nmm": ie,
            "reference_ap_mm": intact_ap,
            "reference_ie_deg": intact_ie,
        },
        deficient=(deficient_ap, deficient_ie),
        stride_starts=gait.stride_starts,
        period_samples=gait.period_samples,
        rate_hz=gait.rate_hz,
    )


def scoring_slice(stride_starts: npt.ArrayLike, n: int) -> slice:
    """The samples a run of ``n`` samples is scored over: its last 2 complete strides (heel
    strike to heel strike inside the run), as a run's ``last_window``
    (:func:`kneebrace.metrics.scoring_windows`); the whole run if it has fewer than 2.

    >>> scoring_slice([0, 100, 200, 300], 350)
    slice(100, 300, None)
    """
    starts = [int(a) for a in np.asarray(stride_starts)]
    ends = [k for k in range(len(starts) - 1) if starts[k + 1] <= n]  # the next heel strike
    if len(ends) < 2:
        return slice(0, n)
    return slice(starts[ends[-2]], starts[ends[-1] + 1])


def _mean_abs(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.mean(np.abs(a - b)))


def _recovery(braced_mae: float, deficient_mae: float) -> float:
    value = _recovery_from_means(braced_mae, deficient_mae)
    return math.nan if value is None else value


def _strides_to_converge(
    patient: _Patient, braced: tuple[np.ndarray, np.ndarray], final: tuple[float, float]
) -> float:
    """First complete stride from which every complete stride's recovery (AP and IE) stays
    within :data:`CONVERGED_WITHIN_PCT` of the final window's; NaN if none does."""
    n = braced[0].size
    bounds = np.append(patient.stride_starts, np.iinfo(np.int64).max)
    starts, ends = bounds[:-1], bounds[1:]
    starts, ends = starts[ends <= n], ends[ends <= n]
    settled = np.ones(starts.size, dtype=bool)
    refs = (patient.gait_inputs["reference_ap_mm"], patient.gait_inputs["reference_ie_deg"])
    for dof in range(2):
        maes = []
        for signal in (braced[dof], patient.deficient[dof]):
            total = np.concatenate([[0.0], np.cumsum(np.abs(signal - refs[dof]))])
            maes.append((total[ends] - total[starts]) / (ends - starts))
        with np.errstate(divide="ignore", invalid="ignore"):
            stride = 100.0 - 100.0 * maes[0] / maes[1]
        settled &= np.abs(stride - final[dof]) <= CONVERGED_WITHIN_PCT
    unsettled = np.flatnonzero(~settled)
    first = 0 if unsettled.size == 0 else int(unsettled[-1]) + 1
    return math.nan if first >= starts.size else float(first)


def simulate_chunk(
    cohort: pd.DataFrame,
    arms: Sequence[StudyArm],
    *,
    duration_s: float = 12.0,
    threads: int = 1,
    with_oracle: bool = True,
) -> pd.DataFrame:
    """The study table (:data:`RESULT_COLUMNS`) of these patients under these arms.

    Parameters
    ----------
    cohort:
        Cohort rows (:func:`kneebrace.cohort.draw_cohort` or an edited CSV).
    arms:
        Controllers and settings (:func:`controller_arms`).
    duration_s:
        Walking per run, s (> WINDOW_S).
    threads:
        Threads of the kernel batch.
    with_oracle:
        Also solve the oracle per patient and r (the ``oracle_*`` and ``pct_of_oracle_*``
        columns; NaN without).
    """
    if not duration_s > WINDOW_S:
        raise ValueError(f"duration_s must exceed the {WINDOW_S:g} s scoring window")
    rows = check_cohort(cohort)
    patients = [_prepare(row, duration_s) for _, row in rows.iterrows()]
    n = int(round(duration_s * patients[0].rate_hz))
    window = int(round(WINDOW_S * patients[0].rate_hz))
    dt_s = 1.0 / patients[0].rate_hz
    runs = [
        run_config(arm.settings, period_samples=p.period_samples, model=i)
        for i, p in enumerate(patients)
        for arm in arms
    ]
    inputs = {
        name: np.repeat(np.stack([p.gait_inputs[name] for p in patients]), len(arms), axis=0)
        for name in patients[0].gait_inputs
    }
    outcomes = run_isolated(
        [p.model for p in patients],
        runs,
        inputs,
        n_samples=n,
        dt_s=dt_s,
        window_samples=window,
        record=_RECORDED,
        threads=threads,
    )
    oracle_cache: dict[tuple[int, float, float], tuple[float, float]] = {}
    records = []
    for i, patient in enumerate(patients):
        refs = (patient.gait_inputs["reference_ap_mm"], patient.gait_inputs["reference_ie_deg"])
        tail = scoring_slice(patient.stride_starts, n)
        deficient_mae = tuple(
            _mean_abs(patient.deficient[d][tail], refs[d][tail]) for d in range(2)
        )
        plant = patient.model.plant
        laxity = {
            "ap_side_to_side_mm": anterior_side_to_side_mm(plant.intact, plant.deficient),
            "ie_increase_deg": internal_rotation_increase_deg(plant.intact, plant.deficient),
        }
        for a, arm in enumerate(arms):
            r = i * len(arms) + a
            settings = arm.settings
            record: dict[str, object] = {
                "patient_id": patient.row["patient_id"],
                "arm": arm.name,
                "controller": settings.controller,
                "priority_r": settings.priority_r,
                "gamma_ap_n_per_mm": settings.gamma_ap_n_per_mm,
                "gamma_ie_n_per_deg": settings.gamma_ie_n_per_deg,
                "slew_rate_n_per_s": settings.slew_rate_n_per_s,
                "body_weight_kg": float(patient.row["body_weight_kg"]),
                "stride_time_s": float(patient.row["stride_time_s"]),
                **laxity,
            }
            outcome = outcomes[r]
            cols = outcome.columns
            recovery = (
                (math.nan, math.nan)
                if cols is None
                else (
                    _recovery(
                        _mean_abs(cols["braced_ap_mm"][tail], refs[0][tail]), deficient_mae[0]
                    ),
                    _recovery(
                        _mean_abs(cols["braced_ie_deg"][tail], refs[1][tail]), deficient_mae[1]
                    ),
                )
            )
            oracle = (math.nan, math.nan)
            if with_oracle:
                key = (i, settings.priority_r, settings.f_max_n)
                if key not in oracle_cache:
                    pick = slice(tail.start, tail.stop, ORACLE_EVERY)
                    oracle_cache[key] = oracle_recovery_pct(
                        plant,
                        flexion_deg=patient.gait_inputs["flexion_deg"][pick],
                        ap_force_n=patient.gait_inputs["ap_force_n"][pick],
                        ie_torque_nmm=patient.gait_inputs["ie_torque_nmm"][pick],
                        intact_ap_mm=refs[0][pick],
                        intact_ie_deg=refs[1][pick],
                        deficient_ap_mm=patient.deficient[0][pick],
                        deficient_ie_deg=patient.deficient[1][pick],
                        priority_r=settings.priority_r,
                        f_max_n=settings.f_max_n,
                    )
                oracle = oracle_cache[key]
            record |= {
                "recovery_ap_pct": recovery[0],
                "recovery_ie_pct": recovery[1],
                "oracle_ap_pct": oracle[0],
                "oracle_ie_pct": oracle[1],
                **{
                    column: math.nan if value is None else value
                    for column, value in zip(
                        ("pct_of_oracle_ap", "pct_of_oracle_ie", "j_reduction_pct_of_oracle"),
                        prioritised_pct_of_bound(
                            settings.priority_r,
                            (_finite(recovery[0]), _finite(recovery[1])),
                            (_finite(oracle[0]), _finite(oracle[1])),
                        ).values(),
                        strict=True,
                    )
                },
                "peak_medial_n": math.nan if cols is None else float(cols["medial_n"].max()),
                "peak_lateral_n": math.nan if cols is None else float(cols["lateral_n"].max()),
                "strides_to_converge": math.nan
                if cols is None
                else _strides_to_converge(
                    patient, (cols["braced_ap_mm"], cols["braced_ie_deg"]), recovery
                ),
                "fault": outcome.fault,
                "extrapolated_pct": math.nan
                if cols is None
                else 100.0 * float(np.count_nonzero(cols["extrapolated"])) / n,
                "negative_recovery": bool(recovery[0] < 0 or recovery[1] < 0),
                "error": outcome.error,
            }
            record["failed"] = bool(
                record["negative_recovery"] or record["fault"] or record["error"]
            )
            records.append(record)
    table = pd.DataFrame.from_records(records, columns=list(RESULT_COLUMNS))
    return table


def _finite(value: float) -> float | None:
    return value if math.isfinite(value) else None
