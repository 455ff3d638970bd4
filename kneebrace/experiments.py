"""Thesis Chapter 5, reproduced: every experiment, our numbers beside the thesis's and the oracle's.

``kneebrace experiments --out DIR`` writes ``results.json`` and ``report.md`` with PNG figures.
The thesis's findings are treated as claims to check (:func:`check_claims`), not as numbers to
tune to: where one does not hold on our model, the report says so and why.
"""

from __future__ import annotations

import contextlib
import json
import os
import sys
import time
from collections.abc import Callable
from concurrent.futures import Executor, ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from kneebrace.conventions import PAM_MAX_FORCE_N
from kneebrace.gait import normative_gait
from kneebrace.model import default_plant
from kneebrace.plots import plot_forces, plot_motion, plot_sweep, save_figure
from kneebrace.safety import MAX_SLEW_RATE_N_PER_S
from kneebrace.settings import BraceSettings
from kneebrace.simulation import oracle_solution, simulate, with_oracle_bound

GAMMAS = (1.0, 2.0, 4.0, 6.0, 8.0)
PRIORITIES = (0.0, 0.25, 0.5, 0.75, 1.0)
SLEW_RATES_NMAX_PER_S = (1.0, 2.0, 4.0, 8.0, 16.0)

#: Thesis numbers (recovery %, last 2 s unless stated), Sec. 5.2-5.6 and Table 5.1.
THESIS = {
    "ilc_only_r1": {"ap": 68.3, "ie": 24.6},
    "ilc_only_r0": {"ap": 52.3, "ie": 54.2},
    "inverse_plant_r1": {"ap": 76.2, "ie": 37.6},
    "inverse_plant_r0": {"ap": 40.0, "ie": 64.3},
    "gait_r1": {"ap": 75.5, "ie": 19.5, "first_ap": 60.5, "first_ie": 16.1},
    "gait_r0": {"ap": 49.5, "ie": 36.8, "first_ap": 35.9, "first_ie": 34.4},
}


@dataclass(frozen=True)
class Run:
    """One closed-loop simulation of the plan."""

    key: str
    flexion: float | str
    settings: BraceSettings
    slew_rate_nmax_per_s: float | None = None
    """PAM slew rate in N_max/s (thesis Sec. 5.5); None = the thesis's ideal actuator (the
    supervisor's 5120 N/s ceiling is then the only rate limit)."""
    relaxation: float = 0.5
    """Inverse-plant relaxation (1 = literal Eq. 4.1)."""
    keep_series: bool = False
    perturbation_seed: int | None = None
    """If set, the AP load is multiplied by ``1 + 1e-12 * noise`` (seeded): a replicate that
    differs from the base run only at round-off level, to measure the loop's sensitivity."""


#: The thesis's Chapter 5 set-up: ideal actuators (the supervisor's 5120 N/s ceiling is the only
#: rate limit) and the unbounded ILC.
THESIS_SETTINGS = BraceSettings(slew_rate_n_per_s=MAX_SLEW_RATE_N_PER_S, anti_windup=False)

#: Relative size of the round-off-level load perturbation of sensitivity replicates.
PERTURBATION = 1e-12
#: Runs replicated with perturbed loads, and how many replicates each.
SENSITIVITY_RUNS = ("gait_r1", "gait_r0")
REPLICATES = 2


@dataclass
class RunResult:
    key: str
    summary: dict[str, object]
    seconds: float
    chatter: dict[str, Any] = field(default_factory=dict)
    series: pd.DataFrame | None = None


def experiment_plan() -> list[Run]:
    """Every run of Chapter 5, each once (shared runs are not repeated)."""
    ilc = THESIS_SETTINGS.replace(inverse_plant=False)
    full = THESIS_SETTINGS.replace(inverse_plant=True)
    runs: dict[str, Run] = {}

    aliases = _aliases()

    def add(run: Run) -> None:
        if run.key not in aliases:
            runs.setdefault(run.key, run)

    add(Run("ilc_only_r1", 30.0, ilc.replace(priority_r=1.0), keep_series=True))
    add(Run("ilc_only_r0", 30.0, ilc.replace(priority_r=0.0), keep_series=True))
    for g in GAMMAS:
        add(Run(f"gamma_ap_{g:g}", 30.0, ilc.replace(priority_r=1.0, gamma_ap_n_per_mm=g)))
        add(Run(f"gamma_ie_{g:g}", 30.0, ilc.replace(priority_r=0.0, gamma_ie_n_per_deg=g)))
    for r in PRIORITIES:
        add(Run(f"priority_{r:g}", 30.0, ilc.replace(priority_r=r)))
    add(Run("inverse_plant_r1", 30.0, full.replace(priority_r=1.0), keep_series=True))
    add(Run("inverse_plant_r0", 30.0, full.replace(priority_r=0.0)))
    add(Run("inverse_plant_literal_r1", 30.0, full, relaxation=1.0, keep_series=True))
    for rate in SLEW_RATES_NMAX_PER_S:
        add(Run(f"slew_{rate:g}", 30.0, full.replace(priority_r=1.0), slew_rate_nmax_per_s=rate))
    add(Run("gait_r1", "gait", full.replace(priority_r=1.0), keep_series=True))
    add(Run("gait_r0", "gait", full.replace(priority_r=0.0), keep_series=True))
    for key in SENSITIVITY_RUNS:
        base = runs[key]
        for seed in range(1, REPLICATES + 1):
            add(replace(base, key=f"{key}_rep{seed}", keep_series=False, perturbation_seed=seed))
    return list(runs.values())


def _aliases() -> dict[str, str]:
    """Plan keys that are the same run as another key (thesis tables reuse runs)."""
    return {
        "gamma_ap_4": "ilc_only_r1",
        "gamma_ie_1": "ilc_only_r0",
        "priority_1": "ilc_only_r1",
        "priority_0": "ilc_only_r0",
    }


def ilc_alternation(learned: np.ndarray, stride: int, *, threshold_n: float = 0.5) -> np.ndarray:
    """Per sample of the gait cycle: does the learned signal zig-zag over the last 3 cycles?

    Arimoto chatter (gamma * b > 1 where the plant is compliant) shows as an update that flips
    sign from cycle to cycle: ``u_{k+1} - u_k`` and ``u_k - u_{k-1}`` of opposite signs, both
    larger than ``threshold_n``. Returns a boolean array over the ``stride`` samples of a cycle.
    """
    cycles = learned.size // stride
    if cycles < 4:
        return np.zeros(stride, dtype=bool)
    u = learned[: cycles * stride].reshape(cycles, stride)[-4:]
    d = np.diff(u, axis=0)
    big = np.abs(d) > threshold_n
    flips = (np.sign(d[1:]) != np.sign(d[:-1])) & big[1:] & big[:-1]
    return np.all(flips, axis=0)


def _phase_windows(mask: np.ndarray) -> list[list[float]]:
    """Contiguous runs of ``mask`` as [start, end] in % of the gait cycle."""
    n = mask.size
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(int), [0]])))
    return [[100.0 * a / n, 100.0 * b / n] for a, b in zip(edges[::2], edges[1::2], strict=True)]


def _chatter(series: pd.DataFrame, start_s: float, stride: int) -> dict[str, Any]:
    """Cycle-to-cycle and sample-to-sample restlessness.

    ``ie_excess_step_deg``: over the window from ``start_s``, RMS sample-to-sample change of the
    braced IE rotation minus that of the reference (0 = as smooth as the healthy knee).
    ``force_step_n``: largest change of a PAM force between samples in that window.
    ``ilc_{ap,ie}_alternating_pct``: share of the gait cycle where the learned signal zig-zags
    from cycle to cycle (:func:`ilc_alternation`), with the phase windows where it does.
    """
    window = series[series["time_s"] >= start_s]
    braced = np.diff(window["braced_ie_deg"].to_numpy())
    reference = np.diff(window["intact_ie_deg"].to_numpy())
    steps = np.abs(np.diff(window[["medial_n", "lateral_n"]].to_numpy(), axis=0))
    out: dict[str, Any] = {
        "ie_excess_step_deg": float(np.sqrt(np.mean(braced**2)) - np.sqrt(np.mean(reference**2))),
        "force_step_n": float(steps.max()) if steps.size else 0.0,
    }
    for dof in ("ap", "ie"):
        mask = ilc_alternation(series[f"learned_{dof}_n"].to_numpy(), stride)
        out[f"ilc_{dof}_alternating_pct"] = float(100.0 * mask.mean())
        out[f"ilc_{dof}_alternating_phase_pct"] = _phase_windows(mask)
    return out


_WORKER_PLANT = None


def _worker_init() -> None:
    global _WORKER_PLANT
    _WORKER_PLANT = default_plant()


def _oracle_key(run: Run) -> tuple[object, ...]:
    """What the oracle of a run depends on: the conditions (flexion, loads) and r, f_max."""
    return (run.flexion, run.perturbation_seed, run.settings.priority_r, run.settings.f_max_n)


def _execute_group(runs: list[Run], duration_s: float) -> list[RunResult]:
    """Runs of one :func:`_oracle_key`: each closed loop, and their one oracle."""
    plant, geometry = _WORKER_PLANT or default_plant()
    first = runs[0]
    gait = normative_gait(duration_s=duration_s)
    if first.perturbation_seed is not None:
        noise = np.random.default_rng(first.perturbation_seed).standard_normal(gait.n_samples)
        gait = replace(gait, ap_force_n=gait.ap_force_n * (1.0 + PERTURBATION * noise))
    solution = None
    out = []
    for run in runs:
        start = time.perf_counter()
        settings = run.settings
        if run.slew_rate_nmax_per_s is not None:
            rate = run.slew_rate_nmax_per_s * PAM_MAX_FORCE_N
            settings = settings.replace(slew_rate_n_per_s=rate)
        result = simulate(
            plant=plant,
            geometry=geometry,
            gait=gait,
            flexion=run.flexion,  # type: ignore[arg-type]
            settings=settings,
            inverse_plant_relaxation=run.relaxation,
            with_oracle=False,
        )
        if solution is None:
            solution = oracle_solution(
                plant,
                result.series,
                priority_r=settings.priority_r,
                f_max_n=settings.f_max_n,
            )
        summary = with_oracle_bound(result.summary, plant, result.series, solution=solution)
        out.append(
            RunResult(
                key=run.key,
                summary=summary.to_dict(),
                seconds=time.perf_counter() - start,
                chatter=_chatter(result.series, duration_s - 2.0, summary.stride_samples),
                series=result.series if run.keep_series else None,
            )
        )
    return out


def _progress(done: int, total: int, started: float, stream=sys.stderr) -> None:
    width = 30
    filled = int(width * done / total)
    elapsed = time.perf_counter() - started
    stream.write(f"\r[{'#' * filled}{'.' * (width - filled)}] {done}/{total} runs, {elapsed:.0f} s")
    if done == total:
        stream.write("\n")
    stream.flush()


def run_plan(
    plan: list[Run],
    *,
    duration_s: float = 12.0,
    workers: int | None = None,
    progress: Callable[[int, int, float], None] | None = _progress,
    pool: Executor | None = None,
) -> dict[str, RunResult]:
    """Run every :class:`Run`, in ``pool`` or ``workers`` processes (default: all cores).

    Runs that share an oracle (:func:`_oracle_key`: same conditions, r and f_max) go to one
    worker together, so each oracle is computed once.
    """
    groups: dict[tuple[object, ...], list[Run]] = {}
    for run in plan:
        groups.setdefault(_oracle_key(run), []).append(run)
    tasks = sorted(groups.values(), key=len, reverse=True)
    workers = workers or min(len(tasks), os.cpu_count() or 1)
    started = time.perf_counter()
    results: dict[str, RunResult] = {}

    def collect(group: list[RunResult]) -> None:
        for result in group:
            results[result.key] = result
        if progress:
            progress(len(results), len(plan), started)

    if pool is None and workers <= 1:
        for runs in tasks:
            collect(_execute_group(runs, duration_s))
        return results
    with contextlib.ExitStack() as stack:
        if pool is None:
            pool = stack.enter_context(
                ProcessPoolExecutor(max_workers=workers, initializer=_worker_init)
            )
        futures = [pool.submit(_execute_group, runs, duration_s) for runs in tasks]
        for future in as_completed(futures):
            collect(future.result())
    return results


def _get(results: dict[str, RunResult], key: str) -> RunResult:
    return results[_aliases().get(key, key)]


def _rec(result: RunResult, dof: str, *, first: bool = False) -> float:
    source = result.summary["first_window" if first else "last_window"]
    return float(source[f"recovery_{dof}_pct"])  # type: ignore[index]


def _oracle(result: RunResult, dof: str, *, first: bool = False) -> float:
    oracle: dict[str, Any] = result.summary["oracle"]  # type: ignore[assignment]
    return float(oracle["first_window" if first else "last_window"][f"recovery_{dof}_pct"])


def check_claims(results: dict[str, RunResult]) -> dict[str, dict[str, object]]:
    """The thesis's qualitative findings, checked on our model (thesis Ch. 5-6)."""
    ilc1, ilc0 = _get(results, "ilc_only_r1"), _get(results, "ilc_only_r0")
    ip1 = _get(results, "inverse_plant_r1")
    slew = [_rec(_get(results, f"slew_{s:g}"), "ap") for s in SLEW_RATES_NMAX_PER_S]
    gamma_ie_chatter = {
        g: _get(results, f"gamma_ie_{g:g}").chatter["ie_excess_step_deg"] for g in GAMMAS
    }
    gamma_ie_recovery = {g: _rec(_get(results, f"gamma_ie_{g:g}"), "ie") for g in GAMMAS}
    learning = {
        key: (_rec(_get(results, key), "ap", first=True), _rec(_get(results, key), "ap"))
        for key in ("ilc_only_r1", "inverse_plant_r1", "gait_r1")
    }
    claims = {
        "learning_raises_recovery": {
            "holds": all(last > first for first, last in learning.values()),
            "evidence": {
                k: {"first_2s_ap": f, "last_2s_ap": la} for k, (f, la) in learning.items()
            },
        },
        "r1_more_ap_less_ie_than_r0": {
            "holds": _rec(ilc1, "ap") > _rec(ilc0, "ap") and _rec(ilc1, "ie") < _rec(ilc0, "ie"),
            "evidence": {
                "r1": {"ap": _rec(ilc1, "ap"), "ie": _rec(ilc1, "ie")},
                "r0": {"ap": _rec(ilc0, "ap"), "ie": _rec(ilc0, "ie")},
            },
        },
        "inverse_plant_raises_final_recovery_at_r1": {
            "holds": _rec(ip1, "ap") > _rec(ilc1, "ap"),
            "evidence": {"ilc_only_ap": _rec(ilc1, "ap"), "with_inverse_plant_ap": _rec(ip1, "ap")},
        },
        "slower_pams_lower_ap_recovery": {
            "holds": bool(slew[0] < slew[-1]),
            "evidence": dict(zip((f"{s:g}" for s in SLEW_RATES_NMAX_PER_S), slew, strict=True)),
        },
        "large_gamma_ie_oscillates": {
            "holds": bool(gamma_ie_chatter[8.0] > 2.0 * max(gamma_ie_chatter[1.0], 1e-3)),
            "evidence": {
                "ie_excess_step_deg": {f"{g:g}": v for g, v in gamma_ie_chatter.items()},
                "recovery_ie_pct": {f"{g:g}": v for g, v in gamma_ie_recovery.items()},
            },
        },
    }
    return claims


#: Below this oracle recovery (%), "% of oracle" is not meaningful and the table shows "-".
MEANINGFUL_ORACLE_PCT = 5.0


def pct_of_oracle(ours: float, oracle: float) -> float | None:
    """Ours as a percentage of the oracle's recovery, where the oracle recovers something."""
    return 100.0 * ours / oracle if oracle >= MEANINGFUL_ORACLE_PCT else None


def _row(name: str, ours: float, thesis: float | None, oracle: float, *, bound: bool) -> str:
    """One table row; "% of oracle" only where the oracle bounds this DOF (its priority)."""
    pct = pct_of_oracle(ours, oracle) if bound else None
    thesis_text = "-" if thesis is None else f"{thesis:.1f}"
    pct_text = "-" if pct is None else f"{pct:.0f}"
    gap = ours - oracle
    return f"| {name} | {ours:.1f} | {thesis_text} | {oracle:.1f} | {pct_text} | {gap:+.1f} |"


def _sensitivity_rows(results: dict[str, RunResult]) -> list[str]:
    rows = []
    for key in SENSITIVITY_RUNS:
        base = _get(results, key)
        reps = [results[f"{key}_rep{i}"] for i in range(1, REPLICATES + 1)]
        rows.append(
            f"| {key} | {_rec(base, 'ap'):.1f} | "
            + ", ".join(f"{_rec(r, 'ap'):.1f}" for r in reps)
            + f" | {_rec(base, 'ie'):.1f} | "
            + ", ".join(f"{_rec(r, 'ie'):.1f}" for r in reps)
            + " |"
        )
    return rows


def _prioritized(result: RunResult, dof: str) -> bool:
    r = float(result.summary["settings"]["priority_r"])  # type: ignore[index]
    return r >= 0.5 if dof == "ap" else r <= 0.5


def _save_series_figures(series: pd.DataFrame, title: str, motion: Path, forces: Path) -> None:
    save_figure(plot_motion(series, title=title), motion)
    save_figure(plot_forces(series, title=title), forces)


def write_report(
    results: dict[str, RunResult], out: Path, *, duration_s: float, pool: Executor | None = None
) -> Path:
    """``report.md`` with tables, figures and the claim checks (the time-series figures drawn
    in ``pool`` if given)."""
    out.mkdir(parents=True, exist_ok=True)
    figures: list[str] = []
    drawn = []
    for key, title in (
        ("ilc_only_r1", "ILC only, 30 deg, r = 1 (thesis Fig. 5.1/5.2)"),
        ("ilc_only_r0", "ILC only, 30 deg, r = 0 (thesis Fig. 5.4/5.5)"),
        ("inverse_plant_r1", "Inverse plant + ILC, 30 deg, r = 1 (thesis Fig. 5.7/5.8)"),
        ("inverse_plant_literal_r1", "Literal Eq. 4.1 (alpha = 1), 30 deg, r = 1"),
        ("gait_r1", "Gait, r = 1 (thesis Fig. 5.10)"),
        ("gait_r0", "Gait, r = 0 (thesis Fig. 5.11)"),
    ):
        series = _get(results, key).series
        if series is None:
            continue
        paths = (out / f"{key}_motion.png", out / f"{key}_forces.png")
        if pool is None:
            _save_series_figures(series, title, *paths)
        else:
            drawn.append(pool.submit(_save_series_figures, series, title, *paths))
        figures.append(f"![{title}]({key}_motion.png)\n![{title}: forces]({key}_forces.png)")
    sweeps = (
        ("gamma_ap", GAMMAS, "gamma_AP [N/mm] (r = 1, ILC only)", "fig_5_3_gamma_ap.png"),
        ("gamma_ie", GAMMAS, "gamma_IE [N/deg] (r = 0, ILC only)", "fig_5_3_gamma_ie.png"),
        ("priority", PRIORITIES, "AP-IE priority r (ILC only)", "fig_5_6_priority.png"),
        (
            "slew",
            SLEW_RATES_NMAX_PER_S,
            "slew rate [N_max/s] (inverse plant, r = 1)",
            "fig_5_9.png",
        ),
    )
    for prefix, values, xlabel, name in sweeps:
        runs = [_get(results, f"{prefix}_{v:g}") for v in values]
        figure = plot_sweep(
            list(values),
            {
                "AP": [_rec(r, "ap") for r in runs],
                "IE": [_rec(r, "ie") for r in runs],
                "AP oracle": [_oracle(r, "ap") for r in runs],
                "IE oracle": [_oracle(r, "ie") for r in runs],
            },
            xlabel=xlabel,
        )
        save_figure(figure, out / name)
        figures.append(f"![{xlabel}]({name})")
    for task in drawn:
        task.result()

    lines = [
        "# Thesis Chapter 5 reproduced",
        "",
        f"Generated by `kneebrace experiments` ({duration_s:g} s runs at 1 kHz, default normative "
        "gait for 87.5 kg, cadaver C926B_R laxity, calibrated brace). Recovery (Eq. 5.1) in %, "
        "over the last 2 s unless stated. *Oracle*: the best recovery any controller could reach "
        "on our plant at the same r and force limits (`kneebrace.oracle`); it bounds the "
        "prioritized DOF (AP at r = 1, IE at r = 0), so *% of oracle* (ours as a percentage of "
        "the oracle's) is given for that DOF only, and where the oracle recovers at least 5 %.",
        "",
        "Our plant is not the thesis's: the gait loads are a synthesized normative profile (the "
        "thesis used OrthoLoad patient K1L), the brace geometry is calibrated against App. J "
        "rather than copied (the thesis's placement is not recorded), the laxity fits are "
        "cleaner (the deficient knee equals the intact one under posterior load and external "
        "torque, so the injury only shows, and can only be recovered, during anterior load and "
        "internal torque), and the knees are static. Absolute percentages therefore differ; "
        "**recovery as a percentage of the oracle is the fair comparison** with the thesis.",
        "",
        "| experiment | ours | thesis | oracle | % of oracle | ours - oracle [pp] |",
        "|---|---|---|---|---|---|",
    ]
    table = (
        ("5.2 ILC only, r = 1", "ilc_only_r1"),
        ("5.3 ILC only, r = 0", "ilc_only_r0"),
        ("5.4 inverse plant, r = 1", "inverse_plant_r1"),
        ("5.4 inverse plant, r = 0", "inverse_plant_r0"),
        ("5.6 gait, r = 1", "gait_r1"),
        ("5.6 gait, r = 0", "gait_r0"),
    )
    for label, key in table:
        result = _get(results, key)
        for dof in ("ap", "ie"):
            lines.append(
                _row(
                    f"{label}: {dof.upper()}",
                    _rec(result, dof),
                    THESIS[key][dof],
                    _oracle(result, dof),
                    bound=_prioritized(result, dof),
                )
            )
    lines += [
        "",
        "### Table 5.1: gait, first and last 2 s",
        "",
        "| | ours [0, 2] s | thesis [0, 2] s | ours last 2 s | thesis [10, 12] s |",
        "|---|---|---|---|---|",
    ]
    for key, label in (("gait_r1", "AP-prioritization"), ("gait_r0", "IE-prioritization")):
        result = _get(results, key)
        for dof in ("ap", "ie"):
            lines.append(
                f"| {dof.upper()} {label} | {_rec(result, dof, first=True):.1f} | "
                f"{THESIS[key]['first_' + dof]:.1f} | {_rec(result, dof):.1f} | "
                f"{THESIS[key][dof]:.1f} |"
            )
    for prefix, values, title in (
        ("gamma_ap", GAMMAS, "gamma_AP sweep (r = 1, ILC only; Fig. 5.3 left)"),
        ("gamma_ie", GAMMAS, "gamma_IE sweep (r = 0, ILC only; Fig. 5.3 right)"),
        ("priority", PRIORITIES, "r sweep (ILC only; Fig. 5.6)"),
        (
            "slew",
            SLEW_RATES_NMAX_PER_S,
            "slew-rate sweep in N_max/s (inverse plant, r = 1; Fig. 5.9)",
        ),
    ):
        lines += [
            "",
            f"### {title}",
            "",
            "| value | AP | IE | AP oracle | IE oracle | IE excess step [deg] |",
            "|---|---|---|---|---|---|",
        ]
        for v in values:
            r = _get(results, f"{prefix}_{v:g}")
            lines.append(
                f"| {v:g} | {_rec(r, 'ap'):.1f} | {_rec(r, 'ie'):.1f} | {_oracle(r, 'ap'):.1f} | "
                f"{_oracle(r, 'ie'):.1f} | {r.chatter['ie_excess_step_deg']:.4f} |"
            )
    literal = _get(results, "inverse_plant_literal_r1")
    relaxed = _get(results, "inverse_plant_r1")
    lines += [
        "",
        "### Round-off sensitivity of the gait runs",
        "",
        f"Each gait run repeated with the AP load perturbed by a relative {PERTURBATION:g} "
        "(seeded noise): the Appendix E state machine switches discontinuously, and the ILC "
        "accumulates the switches, so round-off-level differences move the learned signal. "
        "Read the gait numbers with this spread.",
        "",
        "| run | AP base | AP replicates | IE base | IE replicates |",
        "|---|---|---|---|---|",
        *_sensitivity_rows(results),
        "",
        "### The literal one-sample Eq. 4.1",
        "",
        "With the measurement one sample old, Eq. 4.1 on a static plant has a loop gain of -1: "
        "the feedforward alternates between full correction and none. The relaxed form "
        "(alpha = 0.5, `kneebrace.control.inverse_plant`) has the same fixed point as the "
        "thesis's continuous-time loop.",
        "",
        "| inverse plant | AP | IE | largest force step between samples [N] |",
        "|---|---|---|---|",
        f"| relaxed (alpha = 0.5) | {_rec(relaxed, 'ap'):.1f} | {_rec(relaxed, 'ie'):.1f} | "
        f"{relaxed.chatter['force_step_n']:.2f} |",
        f"| literal (alpha = 1) | {_rec(literal, 'ap'):.1f} | {_rec(literal, 'ie'):.1f} | "
        f"{literal.chatter['force_step_n']:.2f} |",
        "",
        "The supervisor's slew ceiling (64 N_max/s) caps every force step at 5.12 N per sample, so "
        "the literal loop's chatter shows as a force oscillating at the slew limit rather than "
        "as 80 N jumps.",
    ]
    lines += ["", "### Where the fixed-gain ILC chatters", ""]
    for key in ("ilc_only_r1", "gamma_ap_8", "gamma_ie_8", "inverse_plant_r1", "gait_r1"):
        c = _get(results, key).chatter
        windows = {
            dof: ", ".join(f"{a:.1f}-{b:.1f} %" for a, b in c[f"ilc_{dof}_alternating_phase_pct"])
            or "nowhere"
            for dof in ("ap", "ie")
        }
        lines.append(
            f"- `{key}`: the learned signal zig-zags from cycle to cycle at these phases of the "
            f"gait cycle: AP {windows['ap']}; IE {windows['ie']}."
        )
    claims = check_claims(results)
    lines += ["", "## The thesis's findings, checked", ""]
    for name, claim in claims.items():
        verdict = "holds" if claim["holds"] else "**does not hold**"
        lines.append(
            f"- `{name}`: {verdict}. Evidence: `{json.dumps(claim['evidence'], default=float)}`"
        )
    lines += ["", _explanations(claims), "", "## Figures", "", *figures, ""]
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path


GENERAL_EXPLANATIONS = """## Why our numbers differ

- **Where the injury shows.** Our deficient knee coincides with the intact knee under posterior
  load and external torque (the ACL restrains anterior translation and internal rotation only;
  thesis Sec. 3.3.5.1, 3.3.6.1). Every sample where the gait load is posterior or the torque
  external has no deficit, and any brace pull there *adds* error. With AP priority and little IE
  authority, IE recovery at r = 1 is therefore near zero for the oracle too; with IE priority
  (r = 0) the lateral pull that produces the external torque also pulls the tibia posteriorly
  where the AP deficit is zero, which is why AP recovery at r = 0 is strongly negative for the
  oracle as well as for the controller. The thesis's fits left a deficient-intact difference on
  the posterior/external branches (an artefact) that inflates the denominator of Eq. 5.1.
- **Gait loads.** The normative gait is synthesized from published features (docs/gait.md);
  its anterior-load and internal-torque windows are shorter than K1L's, so fewer samples can be
  recovered at all.
"""

#: Why a thesis finding does not hold on our model (shown only for findings that fail).
WHY_NOT = {
    "inverse_plant_raises_final_recovery_at_r1": """The feedforward raises the first-window
  recovery (it acts from t = 0), but its state feedback also answers part of every change the
  ILC makes: at the relaxed fixed point F_ff = (f(x_ref) - u - d) / 2, so the ILC sees only half
  its plant gain and learns about half as fast. Our ILC alone is close to dead-beat at
  gamma_AP = 4 (gamma * b near 1 under anterior load), so over ten cycles it gets further
  without the feedforward; the thesis's ILC was still far from converged after 12 s (68 %),
  where the feedforward's head start dominates.""",
    "slower_pams_lower_ap_recovery": """Slower PAMs should lower AP recovery; on our model the
  slowest rate does not recover less than the fastest.""",
    "large_gamma_ie_oscillates": """On a static plant the Arimoto update converges while
  gamma * b < 2, where b is the plant's IE gain in deg/N (docs/controller.md). Where our braced
  knee stays stiffer than 2 / gamma_IE the learning is faster, not oscillatory; the thesis's
  dynamic Simscape model (masses, small damping, Sec. 3.1) adds phase lag that a static model
  does not have.""",
    "learning_raises_recovery": """Recovery should rise from the first to the last window.""",
    "r1_more_ap_less_ie_than_r0": """r = 1 should favour AP and r = 0 IE.""",
}

#: What we observe where a finding holds (shown for findings that hold).
WHY_SO = {
    "slower_pams_lower_ap_recovery": """Below 16 N_max/s the actuator lags the command by tens
  of ms, and the Arimoto update (no lead compensation) then learns a delayed, growing
  correction: AP recovery collapses rather than degrades gently, and not monotonically in the
  rate. The thesis saw a milder decline; a learning filter or a lead term tuned to the actuator
  would be the fix (thesis Ch. 7).""",
    "large_gamma_ie_oscillates": """On a static plant the Arimoto update oscillates where
  gamma * b > 2 (b: the local IE gain in deg/N, docs/controller.md). The braced knee is
  compliant in narrow phases of the cycle (listed under "Where the fixed-gain ILC chatters"),
  and there gamma_IE = 8 zig-zags from cycle to cycle: the IE motion gets restless and the final
  IE recovery drops below that of moderate gains.""",
}


def _explanations(claims: dict[str, dict[str, object]]) -> str:
    lines = [GENERAL_EXPLANATIONS]
    for name, claim in claims.items():
        text = (WHY_SO if claim["holds"] else WHY_NOT).get(name)
        if text:
            verdict = "holds" if claim["holds"] else "does not hold"
            lines.append(f"- **`{name}` ({verdict}).** {text}")
    return "\n".join(lines)


def run_experiments(
    out: Path, *, duration_s: float = 12.0, workers: int | None = None, progress: bool = True
) -> dict[str, object]:
    """Run the whole of Chapter 5 and write ``results.json`` and ``report.md`` into ``out``."""
    plan = experiment_plan()
    workers = workers or os.cpu_count() or 1
    with contextlib.ExitStack() as stack:
        pool = None
        if workers > 1:
            pool = stack.enter_context(
                ProcessPoolExecutor(max_workers=workers, initializer=_worker_init)
            )
        results = run_plan(
            plan, duration_s=duration_s, pool=pool, progress=_progress if progress else None
        )
        write_report(results, out, duration_s=duration_s, pool=pool)
    payload = {
        "duration_s": duration_s,
        "thesis": THESIS,
        "runs": {
            key: {
                "summary": r.summary,
                "chatter": r.chatter,
                "seconds": r.seconds,
                "settings": asdict(next(p for p in plan if p.key == key).settings),
            }
            for key, r in results.items()
        },
        "claims": check_claims(results),
    }
    (out / "results.json").write_text(json.dumps(payload, indent=2, default=float) + "\n")
    return payload
