"""Per-patient tuning: the settings that recover a patient's knee best, within a clinician's
bounds and AP/IE preference, as a suggestion.

The search varies r, the learning gains the patient's controller reads (the phase-learning
controller's learning speed, or the thesis controller's two ILC gains;
:func:`kneebrace.settings.reads_setting`) and the slew rate (:data:`TUNED`); every other
setting (controller, f_max, inverse plant, anti-windup, soft limits) is the patient's current one.
A candidate is scored by its Eq. 5.1 recovery over the last 2 complete strides of a 12 s walk of
the patient (the same run and window as :func:`kneebrace.simulation.simulate_patient`, on the
compiled kernel):
``score = w * AP + (1 - w) * IE`` with the clinician's AP weight ``w``. The safety limits are the
supervisor's (force limit and slew are enforced on every sample); a candidate whose supervisor
latches a fault or whose plant solve fails is infeasible, and so is one below the clinician's
optional floor on either DoF's recovery.

Optimiser: :func:`scipy.optimize.differential_evolution` (scipy is already a dependency). It
needs no gradient (recovery is not smooth in the settings: the saturation handler switches, and
nearly equal knees can differ by a couple of points, ``docs/cohort.md``), keeps to box bounds,
is seeded, and with ``vectorized=True`` asks for a whole generation at once, which is one
:func:`kneebrace.kernel.run_batch` of all candidates on the patient's model. Optuna's samplers
propose one trial at a time (batching needs its ask/tell loop and a new dependency) for no gain on
four bounded parameters.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Final

import numpy as np
from scipy.optimize import differential_evolution

from kneebrace.cohort.runs import run_isolated
from kneebrace.cohort.study import scoring_slice
from kneebrace.kernel import LoopModel
from kneebrace.loop import identify_patient_inverse_plant, patient_plant, run_config
from kneebrace.metrics import _recovery_from_means  # Eq. 5.1 from two mean absolute errors
from kneebrace.patient import Patient
from kneebrace.settings import BraceSettings, number_specs, reads_setting
from kneebrace.version import __version__

__all__ = [
    "TUNED",
    "Evaluation",
    "TuningBounds",
    "TuningCase",
    "TuningResult",
    "evaluate_settings",
    "preference_score",
    "suggestion_document",
    "tune_settings",
    "tuning_case",
]

#: The settings the tuner searches.
TUNED: Final = (
    "priority_r",
    "learning_speed",
    "gamma_ap_n_per_mm",
    "gamma_ie_n_per_deg",
    "slew_rate_n_per_s",
)
#: The shortest walk, s (candidates are scored over the walk's last 2 complete strides, as a
#: run's ``last_window``: :func:`kneebrace.cohort.study.scoring_slice`).
WINDOW_S: Final = 2.0
#: Score of an infeasible candidate (below any feasible one: recovery is <= 100 %).
_INFEASIBLE: Final = -1.0e6


@dataclass(frozen=True)
class TuningBounds:
    """The clinician's bounds per tuned setting: ``name -> (low, high)`` in the setting's unit,
    inside its :class:`~kneebrace.settings.NumberSpec` range; missing names get the full range;
    ``low == high`` fixes a setting."""

    ranges: Mapping[str, tuple[float, float]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        specs = number_specs()
        unknown = sorted(set(self.ranges) - set(TUNED))
        if unknown:
            raise ValueError(f"not tuned: {', '.join(unknown)} (tuned: {', '.join(TUNED)})")
        full = {}
        for name in TUNED:
            spec = specs[name]
            low, high = self.ranges.get(name, (spec.low, spec.high))
            low, high = spec.check(name, low), spec.check(name, high)
            if low > high:
                raise ValueError(f"{name}: low {low:g} above high {high:g}")
            full[name] = (low, high)
        object.__setattr__(self, "ranges", full)

    def contains(self, settings: BraceSettings) -> bool:
        """True if every tuned setting of ``settings`` is within the bounds."""
        return all(lo <= getattr(settings, n) <= hi for n, (lo, hi) in self.ranges.items())


@dataclass(frozen=True)
class TuningCase:
    """One patient prepared for many evaluations: model, inputs, the injury's size."""

    model: LoopModel
    inputs: dict[str, np.ndarray]
    """The walk's loop inputs, ``[1, L]`` (every candidate runs the same walk)."""
    deficient_mae: tuple[float, float]
    """Unbraced injured-vs-healthy mean absolute error over the last 2 complete strides, mm and
    deg."""
    period_samples: int
    n_samples: int
    window_samples: int
    dt_s: float


def tuning_case(patient: Patient, *, duration_s: float = 12.0) -> TuningCase:
    """The patient's plant, inverse plant and ``duration_s`` walk (as ``simulate_patient``).

    Raises
    ------
    ValueError
        If ``duration_s`` is not longer than the scoring window.
    """
    if not duration_s > WINDOW_S:
        raise ValueError(f"duration_s must exceed the {WINDOW_S:g} s scoring window")
    plant, geometry = patient_plant(patient)
    cycle = patient.gait_cycle()
    gait = cycle.profile(duration_s)
    flex, ap, ie = (
        np.asarray(a, dtype=float) for a in (gait.flexion_deg, gait.ap_force_n, gait.ie_torque_nmm)
    )
    # Scored over the last 2 complete strides, as a run's last_window: the walk stops where the
    # last complete stride ends (the loop is causal: the strides before are the run's own).
    tail = scoring_slice(gait.stride_indices(), flex.size)
    n = int(tail.stop)
    window = n - int(tail.start)
    flex, ap, ie = flex[:n], ap[:n], ie[:n]
    intact_ap, intact_ie, deficient_ap, deficient_ie = plant.solve_unbraced(flex, ap, ie)
    return TuningCase(
        model=LoopModel(
            plant=plant, geometry=geometry, tables=identify_patient_inverse_plant(plant)
        ),
        inputs={
            "flexion_deg": flex[None, :],
            "ap_force_n": ap[None, :],
            "ie_torque_nmm": ie[None, :],
            "reference_ap_mm": intact_ap[None, :],
            "reference_ie_deg": intact_ie[None, :],
        },
        deficient_mae=(
            float(np.mean(np.abs(deficient_ap[tail] - intact_ap[tail]))),
            float(np.mean(np.abs(deficient_ie[tail] - intact_ie[tail]))),
        ),
        period_samples=cycle.stride_samples,
        n_samples=n,
        window_samples=window,
        dt_s=1.0 / gait.rate_hz,
    )


@dataclass(frozen=True)
class Evaluation:
    """One candidate's result on the patient."""

    settings: BraceSettings
    recovery_ap_pct: float
    """Eq. 5.1 over the last 2 complete strides, % (NaN if the run failed)."""
    recovery_ie_pct: float
    fault: str
    """Supervisor fault latched at the end, or ''."""
    error: str
    """Why the run failed, or ''."""

    @property
    def feasible(self) -> bool:
        return not (self.fault or self.error) and math.isfinite(self.recovery_ap_pct)

    def to_dict(self) -> dict[str, object]:
        """JSON-ready (settings as :meth:`BraceSettings.to_dict`)."""
        out = dataclasses.asdict(self)
        out["settings"] = self.settings.to_dict()
        return out


def preference_score(recovery_ap_pct: float, recovery_ie_pct: float, ap_weight: float) -> float:
    """The clinician's score of a recovery pair: ``w AP + (1 - w) IE``, %.

    >>> preference_score(60.0, 20.0, 0.75)
    50.0
    """
    if not 0.0 <= ap_weight <= 1.0:
        raise ValueError(f"ap_weight must be in [0, 1], got {ap_weight!r}")
    return ap_weight * recovery_ap_pct + (1.0 - ap_weight) * recovery_ie_pct


def evaluate_settings(
    case: TuningCase, candidates: Sequence[BraceSettings], *, threads: int | None = None
) -> list[Evaluation]:
    """Run every candidate on the patient at once (one kernel batch)."""
    runs = [run_config(s, period_samples=case.period_samples) for s in candidates]
    outcomes = run_isolated(
        [case.model],
        runs,
        case.inputs,
        n_samples=case.n_samples,
        dt_s=case.dt_s,
        window_samples=case.window_samples,
        threads=threads,
    )
    evaluations = []
    for settings, outcome in zip(candidates, outcomes, strict=True):
        recovery = [
            _recovery_from_means(outcome.mean_abs_error[d], case.deficient_mae[d]) for d in range(2)
        ]
        evaluations.append(
            Evaluation(
                settings=settings,
                recovery_ap_pct=math.nan if recovery[0] is None else recovery[0],
                recovery_ie_pct=math.nan if recovery[1] is None else recovery[1],
                fault=outcome.fault,
                error=outcome.error,
            )
        )
    return evaluations


@dataclass(frozen=True)
class TuningResult:
    """The suggestion, what it is expected to give, and what the current settings give."""

    suggested: Evaluation
    current: Evaluation
    ap_weight: float
    score: float
    """The suggestion's :func:`preference_score`, %."""
    current_score: float
    evaluations: int
    """Candidates run."""
    seconds: float
    """Wall time of the search, s."""
    method: str

    def to_dict(self) -> dict[str, object]:
        """JSON-ready."""
        return {
            "suggested": self.suggested.to_dict(),
            "current": self.current.to_dict(),
            "ap_weight": self.ap_weight,
            "score": self.score,
            "current_score": self.current_score,
            "evaluations": self.evaluations,
            "seconds": self.seconds,
            "method": self.method,
        }


def _score(evaluation: Evaluation, ap_weight: float, floor_pct: float | None) -> float:
    if not evaluation.feasible:
        return _INFEASIBLE
    ap, ie = evaluation.recovery_ap_pct, evaluation.recovery_ie_pct
    if not math.isfinite(ie) or (floor_pct is not None and min(ap, ie) < floor_pct):
        return _INFEASIBLE
    return preference_score(ap, ie, ap_weight)


def _on_steps(settings: BraceSettings, bounds: TuningBounds) -> BraceSettings:
    """``settings`` with every tuned value on its slider step, inside the bounds."""
    specs = number_specs()
    changes = {}
    for name, (low, high) in bounds.ranges.items():
        step = specs[name].step
        value = round(getattr(settings, name) / step) * step
        changes[name] = float(min(max(round(value, 10), low), high))
    return settings.replace(**changes)


def tune_settings(
    patient: Patient,
    *,
    current: BraceSettings | None = None,
    bounds: TuningBounds | None = None,
    ap_weight: float = 0.5,
    min_recovery_pct: float | None = None,
    duration_s: float = 12.0,
    seed: int = 0,
    time_budget_s: float = 60.0,
    generations: int = 25,
    population: int = 8,
    threads: int | None = None,
    case: TuningCase | None = None,
) -> TuningResult:
    """Search the tuned settings (module docstring) for the best score on this patient.

    Parameters
    ----------
    patient:
        The patient (knees, gait, body weight).
    current:
        The patient's current settings (default :class:`BraceSettings`): the untuned settings
        and the comparison.
    bounds:
        The clinician's bounds (default: every tuned setting's full range).
    ap_weight:
        The clinician's preference, in [0, 1]: 1 = only AP recovery counts, 0 = only IE.
    min_recovery_pct:
        Optional floor on each DoF's recovery, % (e.g. 0: never worse than no brace).
    duration_s:
        Walk per candidate, s.
    seed:
        The optimiser's seed (same seed, same suggestion).
    time_budget_s:
        The search stops after the generation that passes this wall time, s.
    generations, population:
        Differential evolution's ``maxiter`` and ``popsize`` (candidates per generation:
        ``population`` x the number of tuned settings that are free).
    threads:
        Kernel threads (default: one per core).
    case:
        The prepared patient, if already built (:func:`tuning_case`).
    """
    start = time.perf_counter()
    current = current or BraceSettings()
    bounds = bounds or TuningBounds()
    preference_score(0.0, 0.0, ap_weight)  # validates the weight
    case = case or tuning_case(patient, duration_s=duration_s)
    # only what the patient's controller reads (the others keep their current values)
    free = [
        n
        for n, (lo, hi) in bounds.ranges.items()
        if hi > lo and reads_setting(current.controller, n)
    ]
    fixed = {n: lo for n, (lo, hi) in bounds.ranges.items() if hi == lo}
    base = current.replace(**fixed)
    count = 0

    def candidates(x: np.ndarray) -> list[BraceSettings]:
        return [
            base.replace(**{n: float(v) for n, v in zip(free, column, strict=True)})
            for column in x.T
        ]

    def objective(x: np.ndarray) -> np.ndarray:
        nonlocal count
        x = x.reshape(len(free), -1)
        evaluations = evaluate_settings(case, candidates(x), threads=threads)
        count += len(evaluations)
        return np.array([-_score(e, ap_weight, min_recovery_pct) for e in evaluations])

    best = base
    if free:
        result = differential_evolution(
            objective,
            bounds=[bounds.ranges[n] for n in free],
            maxiter=generations,
            popsize=population,
            seed=seed,
            polish=False,
            vectorized=True,
            updating="deferred",
            init="sobol",
            tol=0.0,
            callback=lambda *_: time.perf_counter() - start > time_budget_s,
        )
        best = candidates(np.asarray(result.x)[:, None])[0]
    suggested_settings = _on_steps(best, bounds)
    suggested, now = evaluate_settings(case, [suggested_settings, current], threads=threads)
    count += 2
    return TuningResult(
        suggested=suggested,
        current=now,
        ap_weight=ap_weight,
        score=_score(suggested, ap_weight, min_recovery_pct),
        current_score=_score(now, ap_weight, min_recovery_pct),
        evaluations=count,
        seconds=time.perf_counter() - start,
        method=f"scipy differential_evolution (seed {seed}), then rounded to the slider steps",
    )


def _finite_or_none(value: float) -> float | None:
    return value if math.isfinite(value) else None


def suggestion_document(
    result: TuningResult,
    *,
    bounds: TuningBounds,
    min_recovery_pct: float | None,
    seed: int,
    duration_s: float,
    time_budget_s: float,
    laxity: tuple[float, float],
    based_on_version: int,
    created_at: str,
) -> dict[str, object]:
    """The profile's ``suggested`` block (format in :mod:`kneebrace.profile`) for a result.

    Parameters
    ----------
    result:
        What :func:`tune_settings` found.
    bounds, min_recovery_pct, seed, duration_s, time_budget_s:
        What the search was given (stored as the study that produced the suggestion).
    laxity:
        The patient's anterior side-to-side difference (mm) and internal-rotation increase
        (deg), :func:`kneebrace.cohort.position.plant_laxity`.
    based_on_version:
        The profile version whose patient and settings were tuned.
    created_at:
        ISO 8601 time the search finished (UTC).

    Raises
    ------
    ValueError
        If the suggestion is infeasible (no candidate within the bounds ran without a fault
        and above the floor): there is nothing to suggest.
    """
    if not result.suggested.feasible or result.score == _INFEASIBLE:
        raise ValueError(
            "no settings within the bounds run without a fault"
            + ("" if min_recovery_pct is None else f" and recover at least {min_recovery_pct:g} %")
        )

    def recovery(evaluation: Evaluation) -> dict[str, float | None]:
        return {
            "ap_pct": _finite_or_none(evaluation.recovery_ap_pct),
            "ie_pct": _finite_or_none(evaluation.recovery_ie_pct),
        }

    return {
        "settings": result.suggested.settings.to_dict(),
        "expected_recovery": recovery(result.suggested),
        "current_settings": result.current.settings.to_dict(),
        "current_recovery": recovery(result.current),
        "laxity": {"ap_side_to_side_mm": float(laxity[0]), "ie_increase_deg": float(laxity[1])},
        "study": {
            "optimiser": result.method,
            "bounds": {name: [low, high] for name, (low, high) in bounds.ranges.items()},
            "ap_weight": result.ap_weight,
            "min_recovery_pct": min_recovery_pct,
            "score": result.score,
            "current_score": None if result.current_score == _INFEASIBLE else result.current_score,
            "evaluations": result.evaluations,
            "seconds": result.seconds,
            "seed": seed,
            "duration_s": duration_s,
            "time_budget_s": time_budget_s,
            "based_on_version": based_on_version,
            "software_version": __version__,
            "created_at": created_at,
        },
    }
