"""Many closed-loop runs on the kernel where one failing run must not lose the others.

:func:`kneebrace.kernel.run_batch` raises for the whole batch when one run's plant solve does not
converge; :func:`run_isolated` then steps the runs one at a time, so each gets its own outcome
(the cohort study's table rows, the tuner's candidates).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from kneebrace.kernel import BatchResult, LoopModel, RunConfig, loop_inputs, run_batch

__all__ = ["RunOutcome", "run_isolated"]


@dataclass(frozen=True)
class RunOutcome:
    """One run's recorded columns, final-window errors, latched fault and error."""

    columns: Mapping[str, np.ndarray] | None
    """Recorded column -> values (None if the run failed)."""
    mean_abs_error: tuple[float, float]
    """Mean ``|braced - reference|`` over the final window, AP mm and IE deg (NaN if failed)."""
    fault: str
    """The supervisor fault latched at the end, or ''."""
    error: str
    """Why the run has no result, or ''."""


def run_isolated(
    models: Sequence[LoopModel],
    runs: Sequence[RunConfig],
    inputs: Mapping[str, np.ndarray],
    *,
    n_samples: int,
    dt_s: float,
    window_samples: int,
    record: Sequence[str] = (),
    threads: int | None = None,
) -> list[RunOutcome]:
    """Step all runs at once (:func:`~kneebrace.kernel.run_batch`); if a plant solve fails,
    again one by one to find which. ``inputs`` are :func:`~kneebrace.kernel.loop_inputs`'
    keyword arrays, ``[1, L]`` (shared) or ``[len(runs), L]``."""

    def batch(
        chosen: Sequence[RunConfig], chosen_inputs: Mapping[str, np.ndarray], n_threads: int | None
    ) -> BatchResult:
        return run_batch(
            models,
            chosen,
            loop_inputs(len(chosen), **chosen_inputs),
            n_samples=n_samples,
            dt_s=dt_s,
            record=tuple(record),
            error_window_samples=window_samples,
            log_size=64,
            threads=n_threads,
        )

    batches: list[tuple[list[int], BatchResult | RuntimeError]]
    try:
        batches = [(list(range(len(runs))), batch(runs, inputs, threads))]
    except RuntimeError:
        batches = []
        for r in range(len(runs)):
            one = {k: v[r : r + 1] if len(v) > 1 else v for k, v in inputs.items()}
            try:
                batches.append(([r], batch([runs[r]], one, 1)))
            except RuntimeError as error:
                batches.append(([r], error))
    outcomes: list[RunOutcome | None] = [None] * len(runs)
    for indices, result in batches:
        if isinstance(result, RuntimeError):
            outcomes[indices[0]] = RunOutcome(None, (math.nan, math.nan), "", str(result))
            continue
        for j, r in enumerate(indices):
            outcomes[r] = RunOutcome(
                columns={name: values[j] for name, values in result.columns.items()},
                mean_abs_error=(
                    float(result.mean_abs_error[j, 0]),
                    float(result.mean_abs_error[j, 1]),
                ),
                fault=result.fault_kind(j) or "",
                error="",
            )
    return [o for o in outcomes if o is not None]
