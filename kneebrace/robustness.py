"""The robustness study (issue 11): every controller under every run condition, as % of the bound.

``kneebrace robustness --out DIR`` runs each controller of
:data:`kneebrace.settings.CONTROLLER_KINDS` through the conditions of :data:`STUDY_CONDITIONS`
(nominal, stride variability, sensor noise, both, and model mismatch on top, slow PAMs) at
r in {1, 0.5, 0} with both normative load timings (:data:`kneebrace.gait.LOAD_TIMINGS`), 16
strides each, and scores every run against its bound over the last 2 complete strides
(:func:`score`). Conditions with randomness (stride times, noise) run with several seeds and
report the median and the worst seed. The results go to ``results.json`` and ``report.md``
with one figure per load timing.

"Nominal" has the thesis's ideal actuators (5120 N/s = 64 N_max/s, the supervisor's ceiling,
thesis Sec. 5.2-5.4); the slow-PAM conditions lower it to 16 and 8 N_max/s and are scored against
the slew-aware bound.
"""

from __future__ import annotations

import dataclasses
import json
import os
import statistics
import sys
from collections.abc import Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

from matplotlib.figure import Figure
from tqdm import tqdm

from kneebrace.conditions import RunConditions
from kneebrace.conventions import PAM_MAX_FORCE_N
from kneebrace.gait import LOAD_TIMINGS
from kneebrace.patient import Patient
from kneebrace.plots import save_figure
from kneebrace.safety import MAX_SLEW_RATE_N_PER_S
from kneebrace.settings import CONTROLLER_KINDS, BraceSettings
from kneebrace.simulation import RunSummary, simulate_patient

__all__ = [
    "NOISE",
    "PRIORITIES",
    "STRIDES",
    "STUDY_CONDITIONS",
    "StudyCondition",
    "StudyRun",
    "TARGETS",
    "run_study",
    "score",
    "study_runs",
]

#: Strides per run (the issue's 16 strides of normative gait).
STRIDES: Final = 16
#: Priorities studied.
PRIORITIES: Final = (1.0, 0.5, 0.0)
#: The sensor noise of the noisy conditions (standard deviations: AP 0.2 mm, IE 0.3 deg, flexion
#: 0.3 deg, the issue's figures).
NOISE: Final = RunConditions(noise_ap_mm=0.2, noise_ie_deg=0.3, noise_flexion_deg=0.3)
#: Stride variability of the varied conditions (+-10 % of the stride time).
STRIDE_VARIABILITY: Final = 0.1


@dataclass(frozen=True)
class StudyCondition:
    """One row group of the study: run conditions and the PAMs' slew rate."""

    name: str
    conditions: RunConditions
    slew_rate_n_per_s: float = MAX_SLEW_RATE_N_PER_S

    @property
    def random(self) -> bool:
        """True if seeds change the run (stride times or noise)."""
        c = self.conditions
        return bool(c.stride_variability) or c.noisy


STUDY_CONDITIONS: Final = (
    StudyCondition("nominal", RunConditions()),
    StudyCondition("stride +-10 %", RunConditions(stride_variability=STRIDE_VARIABILITY)),
    StudyCondition("noise", NOISE),
    StudyCondition(
        "stride + noise", dataclasses.replace(NOISE, stride_variability=STRIDE_VARIABILITY)
    ),
    StudyCondition(
        "stride + noise + mismatch",
        dataclasses.replace(NOISE, stride_variability=STRIDE_VARIABILITY, model_mismatch=True),
    ),
    StudyCondition("PAMs 16 N_max/s", RunConditions(), 16.0 * PAM_MAX_FORCE_N),
    StudyCondition("PAMs 8 N_max/s", RunConditions(), 8.0 * PAM_MAX_FORCE_N),
)

#: The issue's targets, % of the bound: (condition, r) -> target (None: not set).
TARGETS: Final[dict[tuple[str, float], float]] = {
    ("nominal", 1.0): 99.0,
    ("stride +-10 %", 1.0): 98.0,
    ("noise", 1.0): 96.0,
    ("stride + noise", 1.0): 96.0,
    ("stride + noise + mismatch", 1.0): 95.0,
    ("nominal", 0.5): 99.5,
    ("stride + noise", 0.5): 99.0,
    ("stride + noise + mismatch", 0.5): 92.0,
    ("nominal", 0.0): 90.0,
    ("stride +-10 %", 0.0): 88.0,
    ("noise", 0.0): 75.0,
    ("stride + noise + mismatch", 0.0): 75.0,
    ("PAMs 16 N_max/s", 1.0): 85.0,
    ("PAMs 16 N_max/s", 0.5): 85.0,
    ("PAMs 16 N_max/s", 0.0): 85.0,
    ("PAMs 8 N_max/s", 1.0): 60.0,
    ("PAMs 8 N_max/s", 0.5): 60.0,
    ("PAMs 8 N_max/s", 0.0): 60.0,
}


@dataclass(frozen=True)
class StudyRun:
    """One simulated run of the study."""

    controller: str
    condition: str
    priority_r: float
    load_timing: str
    seed: int

    def settings(self) -> BraceSettings:
        slew = _condition(self.condition).slew_rate_n_per_s
        return BraceSettings(
            controller=self.controller,  # type: ignore[arg-type]
            priority_r=self.priority_r,
            slew_rate_n_per_s=slew,
        )

    def conditions(self) -> RunConditions:
        base = _condition(self.condition).conditions
        return dataclasses.replace(base, seed=self.seed, load_timing=self.load_timing)


def _condition(name: str) -> StudyCondition:
    return next(c for c in STUDY_CONDITIONS if c.name == name)


def study_runs(
    *,
    controllers: Sequence[str] = CONTROLLER_KINDS,
    seeds: int = 5,
    conditions: Sequence[str] | None = None,
    priorities: Sequence[float] = PRIORITIES,
    load_timings: Sequence[str] = tuple(LOAD_TIMINGS),
) -> Iterator[StudyRun]:
    """Every run of the study (a condition without randomness runs once, seed 0)."""
    names = [c.name for c in STUDY_CONDITIONS] if conditions is None else list(conditions)
    for timing in load_timings:
        for name in names:
            for r in priorities:
                for controller in controllers:
                    for seed in range(seeds if _condition(name).random else 1):
                        yield StudyRun(controller, name, float(r), timing, seed)


def score(summary: RunSummary, priority_r: float) -> dict[str, Any]:
    """What the study reads of a run's summary (its scoring window: the last 2 complete
    strides): recoveries, and the run as % of its bound in the prioritised DOF (r = 1: AP,
    r = 0: IE) or in the weighted objective (0 < r < 1)."""
    if priority_r in (0.0, 1.0):
        pct = summary.pct_of_oracle.get("ap" if priority_r == 1.0 else "ie")
    else:
        pct = summary.j_reduction_pct_of_oracle
    return {
        "recovery_ap_pct": summary.last_window.recovery_ap_pct,
        "recovery_ie_pct": summary.last_window.recovery_ie_pct,
        "pct_of_bound": pct,
    }


def _run(run: StudyRun) -> dict[str, Any]:
    patient = Patient()
    result = simulate_patient(
        patient,
        run.settings(),
        duration_s=STRIDES * patient.gait_cycle().stride_time_s,
        conditions=run.conditions(),
    )
    return {**dataclasses.asdict(run), **score(result.summary, run.priority_r)}


def run_study(
    out_dir: Path,
    *,
    runs: Sequence[StudyRun] | None = None,
    workers: int | None = None,
    progress: bool | None = None,
) -> dict[str, Any]:
    """Run the study (default :func:`study_runs`) in ``workers`` processes; write
    ``results.json``, ``report.md`` and the figures to ``out_dir``."""
    plan = list(study_runs() if runs is None else runs)
    workers = workers or os.cpu_count() or 1
    show = sys.stderr.isatty() if progress is None else progress
    bar = tqdm(total=len(plan), desc="robustness", unit="run", disable=not show)
    rows: list[dict[str, Any]] = []
    if workers == 1:
        for r in plan:
            rows.append(_run(r))
            bar.update()
    else:
        with ProcessPoolExecutor(workers) as pool:
            for row in pool.map(_run, plan, chunksize=2):
                rows.append(row)
                bar.update()
    bar.close()
    table = summarize(rows)
    out_dir.mkdir(parents=True, exist_ok=True)
    payload = {
        "strides": STRIDES,
        "scoring": "last 2 complete strides",
        "table": table,
        "runs": rows,
    }
    (out_dir / "results.json").write_text(json.dumps(payload, indent=1) + "\n")
    figures = [
        save_figure(plot_study(table, timing), out_dir / f"robustness_{timing}.png")
        for timing in sorted({row["load_timing"] for row in table})
    ]
    (out_dir / "report.md").write_text(report(table, [f.name for f in figures]))
    return payload


def summarize(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per (load timing, condition, r, controller): median and worst % of the bound over
    the seeds, the target and whether the median meets it."""
    groups: dict[tuple[str, str, float, str], list[dict[str, Any]]] = {}
    for row in rows:
        key = (row["load_timing"], row["condition"], row["priority_r"], row["controller"])
        groups.setdefault(key, []).append(row)
    out = []
    for (timing, condition, r, controller), members in groups.items():
        values = [m["pct_of_bound"] for m in members]
        finite = [v for v in values if v is not None]
        target = TARGETS.get((condition, r))
        median = statistics.median(finite) if finite else None
        out.append(
            {
                "load_timing": timing,
                "condition": condition,
                "priority_r": r,
                "controller": controller,
                "seeds": len(members),
                "median_pct_of_bound": median,
                "worst_pct_of_bound": min(finite) if finite else None,
                "target_pct": target,
                "meets_target": None if target is None or median is None else median >= target,
                "median_recovery_ap_pct": _median([m["recovery_ap_pct"] for m in members]),
                "median_recovery_ie_pct": _median([m["recovery_ie_pct"] for m in members]),
            }
        )
    return out


def _median(values: Sequence[float | None]) -> float | None:
    finite = [v for v in values if v is not None]
    return statistics.median(finite) if finite else None


def _fmt(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.1f}"


def report(table: Sequence[dict[str, Any]], figures: Sequence[str]) -> str:
    """``report.md``: one table per load timing, % of the bound per controller side by side."""
    controllers = sorted({row["controller"] for row in table}, key=_controller_order)
    lines = [
        "# Robustness study",
        "",
        f"Each run: {STRIDES} strides of the demo patient's normative gait, scored over the last 2 "
        "complete strides against its bound (r = 1: AP, r = 0: IE, 0 < r < 1: the weighted "
        "objective; slow PAMs: the slew-aware bound). Conditions with stride variability or "
        "noise: median over the seeds (worst seed in brackets). n/a: no meaningful bound.",
        "",
    ]
    for timing in sorted({row["load_timing"] for row in table}):
        lines += [f"## Load timing `{timing}`", ""]
        header = "| condition | r | " + " | ".join(controllers) + " | target |"
        lines += [header, "|" + "---|" * (len(controllers) + 3)]
        keys = [(c.name, r) for c in STUDY_CONDITIONS for r in PRIORITIES]
        for condition, r in keys:
            cells = []
            for controller in controllers:
                row = _find(table, timing, condition, r, controller)
                if row is None:
                    cells.append("")
                    continue
                cell = _fmt(row["median_pct_of_bound"])
                if row["seeds"] > 1:
                    cell += f" ({_fmt(row['worst_pct_of_bound'])})"
                if row["meets_target"] is False:
                    cell += " ✗"
                cells.append(cell)
            if not any(cells):
                continue
            target = TARGETS.get((condition, r))
            lines.append(
                f"| {condition} | {r:g} | "
                + " | ".join(cells)
                + f" | {_fmt(target) if target else ''} |"
            )
        lines.append("")
    lines += [f"![{name}]({name})" for name in figures]
    return "\n".join(lines) + "\n"


def _controller_order(name: str) -> tuple[int, str]:
    return (
        CONTROLLER_KINDS.index(name) if name in CONTROLLER_KINDS else len(CONTROLLER_KINDS),
        name,
    )


def _find(table, timing, condition, r, controller) -> dict[str, Any] | None:
    for row in table:
        if (row["load_timing"], row["condition"], row["priority_r"], row["controller"]) == (
            timing,
            condition,
            r,
            controller,
        ):
            return row
    return None


def plot_study(table: Sequence[dict[str, Any]], timing: str) -> Figure:
    """Median % of the bound per condition, one panel per r, one bar per controller."""
    controllers = sorted({row["controller"] for row in table}, key=_controller_order)
    fig = Figure(figsize=(11.0, 7.5), layout="constrained")
    axes = fig.subplots(len(PRIORITIES), 1, sharex=True)
    names = [c.name for c in STUDY_CONDITIONS]
    width = 0.8 / max(len(controllers), 1)
    for ax, r in zip(axes, PRIORITIES, strict=True):
        for i, controller in enumerate(controllers):
            values = []
            for name in names:
                row = _find(table, timing, name, r, controller)
                value = None if row is None else row["median_pct_of_bound"]
                values.append(float("nan") if value is None else value)
            ax.bar([k + i * width for k in range(len(names))], values, width, label=controller)
        for k, name in enumerate(names):
            target = TARGETS.get((name, r))
            if target is not None:
                ax.hlines(target, k - 0.1, k + 0.8, colors="k", linestyles="dotted")
        ax.axhline(0.0, color="grey", linewidth=0.8)
        ax.set_ylabel(f"% of bound, r = {r:g}")
        ax.set_ylim(-50.0, 110.0)
    axes[-1].set_xticks([k + 0.4 - width / 2 for k in range(len(names))], names, rotation=15)
    axes[0].legend(loc="lower left")
    fig.suptitle(f"Robustness, load timing {timing} (dotted: target; bars clipped at -50 %)")
    return fig
