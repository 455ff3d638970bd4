"""Running the plan: runs grouped by the oracle they share, in a process pool, with a progress
bar; :func:`run_experiments` writes ``results.json`` and the report."""

from __future__ import annotations

import contextlib
import json
import os
import time
from concurrent.futures import Executor, ProcessPoolExecutor, as_completed
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from kneebrace.experiments.chapter5 import PERTURBATION, experiment_plan
from kneebrace.experiments.chatter import chatter_metrics
from kneebrace.experiments.claims import check_claims
from kneebrace.experiments.registry import Run
from kneebrace.experiments.report import write_report
from kneebrace.experiments.results import RunResult
from kneebrace.gait import normative_gait
from kneebrace.model import default_plant
from kneebrace.reference import thesis_recoveries
from kneebrace.simulation import oracle_bounds, simulate, with_oracle_bound

__all__ = [
    "oracle_key",
    "run_experiments",
    "run_plan",
]

_WORKER_PLANT = None


def _worker_init() -> None:
    global _WORKER_PLANT
    _WORKER_PLANT = default_plant()


def oracle_key(run: Run) -> tuple[object, ...]:
    """What the bounds of a run depend on: the conditions (flexion, loads), r, f_max and the
    slew rate (the scoring windows follow from the conditions)."""
    settings = run.simulation_settings()
    return (
        run.flexion,
        run.perturbation_seed,
        settings.priority_r,
        settings.f_max_n,
        settings.slew_rate_n_per_s,
    )


def _execute_group(runs: list[Run], duration_s: float) -> list[RunResult]:
    """Runs of one :func:`oracle_key`: each closed loop, and their one set of bounds."""
    plant, geometry = _WORKER_PLANT or default_plant()
    first = runs[0]
    gait = normative_gait(duration_s=duration_s)
    if first.perturbation_seed is not None:
        noise = np.random.default_rng(first.perturbation_seed).standard_normal(gait.n_samples)
        gait = replace(gait, ap_force_n=gait.ap_force_n * (1.0 + PERTURBATION * noise))
    bounds = None
    out = []
    for run in runs:
        start = time.perf_counter()
        settings = run.simulation_settings()
        result = simulate(
            plant=plant,
            geometry=geometry,
            gait=gait,
            flexion=run.flexion,
            settings=settings,
            inverse_plant_relaxation=run.relaxation,
            inverse_plant_identification=run.inverse_plant_identification,
            with_oracle=False,
        )
        if bounds is None:
            bounds = oracle_bounds(plant, result.series, result.summary)
        summary = with_oracle_bound(result.summary, plant, result.series, bounds=bounds)
        out.append(
            RunResult(
                key=run.key,
                summary=summary.to_dict(),
                seconds=time.perf_counter() - start,
                chatter=chatter_metrics(result.series, duration_s - 2.0, summary.stride_samples),
                series=result.series if run.keep_series else None,
            )
        )
    return out


def run_plan(
    plan: list[Run],
    *,
    duration_s: float = 12.0,
    workers: int | None = None,
    progress: bool | None = None,
    pool: Executor | None = None,
) -> dict[str, RunResult]:
    """Run every :class:`Run`, in ``pool`` or ``workers`` processes (default: all cores).

    Runs that share their bounds (:func:`oracle_key`: same conditions, r, f_max and slew rate)
    go to one worker together, so each bound is computed once. ``progress``: a tqdm bar on
    stderr (None: only if stderr is a terminal).
    """
    groups: dict[tuple[object, ...], list[Run]] = {}
    for run in plan:
        groups.setdefault(oracle_key(run), []).append(run)
    tasks = sorted(groups.values(), key=len, reverse=True)
    workers = workers or min(len(tasks), os.cpu_count() or 1)
    results: dict[str, RunResult] = {}
    bar = tqdm(
        total=len(plan),
        unit="run",
        desc="Chapter 5",
        disable=None if progress is None else not progress,
    )

    def collect(group: list[RunResult]) -> None:
        for result in group:
            results[result.key] = result
        bar.update(len(group))

    with bar, contextlib.ExitStack() as stack:
        if pool is None and workers <= 1:
            for runs in tasks:
                collect(_execute_group(runs, duration_s))
            return results
        if pool is None:
            pool = stack.enter_context(
                ProcessPoolExecutor(max_workers=workers, initializer=_worker_init)
            )
        futures = [pool.submit(_execute_group, runs, duration_s) for runs in tasks]
        for future in as_completed(futures):
            collect(future.result())
    return results


def run_experiments(
    out: Path,
    *,
    duration_s: float = 12.0,
    workers: int | None = None,
    progress: bool | None = None,
) -> dict[str, object]:
    """Run the whole of Chapter 5 and write ``results.json`` and ``report.md`` into ``out``
    (``progress``: as in :func:`run_plan`)."""
    plan = experiment_plan()
    workers = workers or os.cpu_count() or 1
    with contextlib.ExitStack() as stack:
        pool = None
        if workers > 1:
            pool = stack.enter_context(
                ProcessPoolExecutor(max_workers=workers, initializer=_worker_init)
            )
        results = run_plan(plan, duration_s=duration_s, pool=pool, progress=progress)
        write_report(results, out, duration_s=duration_s, pool=pool)
    declared = {run.key: run.settings for run in plan}
    payload = {
        "duration_s": duration_s,
        "thesis": thesis_recoveries(),
        "runs": {
            key: {
                "summary": r.summary,
                "chatter": r.chatter,
                "seconds": r.seconds,
                "settings": asdict(declared[key]),
            }
            for key, r in results.items()
        },
        "claims": check_claims(results),
    }
    (out / "results.json").write_text(json.dumps(payload, indent=2, default=float) + "\n")
    return payload
