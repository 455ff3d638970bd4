""":func:`run_batch`: many complete closed-loop runs at once on the kernel (a cohort).

Every run has its own settings (:class:`~kneebrace.kernel.pack.RunConfig`, built from
:class:`~kneebrace.settings.BraceSettings` by :func:`kneebrace.loop.run_config`) and model
(patient); inputs are ``[R, L]`` arrays or ``[L]`` / ``[1, L]`` ones shared by every run (one gait
cycle for a cohort, read cyclically for as many samples as asked). Runs are independent, so
Python threads spread them over the CPU cores (the compiled code releases the GIL). Recording is
optional: a cohort can keep only the mean absolute errors over a final window (Eq. 5.1's
numerators), a few bytes per run instead of the time series.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from kneebrace.kernel._jit import DirectCall
from kneebrace.kernel.events import KIND_NAMES, NO_FAULT, render_log
from kneebrace.kernel.io import PERFECT_SENSOR, column_slots, typed_columns
from kneebrace.kernel.loop import COLUMNS, LoopInputs, SensorArrays
from kneebrace.kernel.loop import run_span as _run_span
from kneebrace.kernel.pack import LoopModel, RunConfig, pack_models, pack_settings
from kneebrace.kernel.state import (
    RUNNING,
    StateArrays,
    bytes_per_run,
    new_state,
    raise_for_status,
)

__all__ = [
    "BatchResult",
    "batch_bytes_per_run",
    "run_batch",
    "step_runs",
]

#: The loop's one compiled entry point, called without numba's per-call typing (live and batch).
step_runs = DirectCall(_run_span)


@dataclass(frozen=True)
class BatchResult:
    """The recorded columns of ``R`` runs, their window errors and their supervisors' logs."""

    columns: dict[str, npt.NDArray[np.generic]]
    """Column name -> ``[R, n]`` array (:data:`kneebrace.kernel.loop.COLUMNS`)."""
    mean_abs_error: npt.NDArray[np.float64]
    """[R, 2] mean ``|braced - reference|`` (AP mm, IE deg) over the error window."""
    state: StateArrays
    """The runs' final state."""
    dt_s: float

    @property
    def n_runs(self) -> int:
        return self.state.n_runs

    def fault_log(self, run: int) -> list[dict[str, object]]:
        """Run ``run``'s supervisor events, oldest first, JSON-safe (as ``fault_log()``)."""
        s = self.state.supervisor
        return render_log(s.log[run], s.log_written[run])

    def fault_kind(self, run: int) -> str | None:
        """The fault latched at the end of run ``run``, or None."""
        kind = int(self.state.supervisor.fault_kind[run])
        return None if kind == NO_FAULT else KIND_NAMES[kind]


def run_batch(
    models: Sequence[LoopModel],
    runs: Sequence[RunConfig],
    inputs: LoopInputs,
    *,
    n_samples: int,
    dt_s: float,
    sensor: SensorArrays = PERFECT_SENSOR,
    record: Sequence[str] = COLUMNS,
    error_window_samples: int = 0,
    log_size: int = 1000,
    threads: int | None = None,
) -> BatchResult:
    """Run ``len(runs)`` complete closed loops from an unactuated knee over ``n_samples``.

    Parameters
    ----------
    models:
        The patient models the runs refer to (:attr:`RunConfig.model` indexes them).
    runs:
        One settings set per run.
    inputs:
        External conditions and reference (:func:`kneebrace.kernel.io.loop_inputs`), read
        cyclically from column 0.
    n_samples:
        Samples per run, >= 1.
    dt_s:
        Sample period, s.
    sensor:
        Sensor model (:func:`kneebrace.kernel.io.sensor_arrays`; default perfect).
    record:
        Columns to keep (each costs ``8 R n`` bytes).
    error_window_samples:
        Length of the final window whose mean ``|braced - reference|`` is returned (0: none).
    log_size:
        Supervisor events kept per log and run.
    threads:
        Threads the runs are spread over (default: one per CPU core, at most one per run).

    Raises
    ------
    RuntimeError
        If a run's plant equilibrium does not converge (naming the first such run's sample).
    """
    n_runs = len(runs)
    if n_samples < 1 or not 0 <= error_window_samples <= n_samples:
        raise ValueError("need n_samples >= 1 and 0 <= error_window_samples <= n_samples")
    model_arrays = pack_models(models)
    settings = pack_settings(runs, dt_s=dt_s, n_models=model_arrays.n_models)
    state = new_state([run.period_samples for run in runs], log_size=log_size)
    record = tuple(record)
    slot = column_slots(record)
    recorded = np.zeros((n_runs, len(record), n_samples))
    error_sums = np.zeros((n_runs, 2))
    window = n_samples - error_window_samples
    n_threads = min(n_runs, threads or os.cpu_count() or 1)
    if n_threads < 1:
        raise ValueError(f"threads must be >= 1, got {threads}")

    def task(first: int, last: int) -> None:
        step_runs(
            model_arrays, settings, state, first, last, inputs, 0, n_samples, sensor, recorded,
            slot, error_sums, window,
        )  # fmt: skip

    if n_threads == 1:
        task(0, n_runs)
    else:
        # A few tasks per thread, so a slow run does not leave the other cores idle.
        edges = np.linspace(0, n_runs, min(n_runs, 4 * n_threads) + 1).astype(int)
        with ThreadPoolExecutor(max_workers=n_threads) as pool:
            for future in [
                pool.submit(task, int(a), int(b))
                for a, b in zip(edges[:-1], edges[1:], strict=True)
            ]:
                future.result()
    for r in np.flatnonzero(state.plant.status != RUNNING)[:1]:
        raise_for_status(
            int(state.plant.status[r]),
            int(state.plant.status_sample[r]),
            max_iterations=int(model_arrays.newton.max_iterations[settings.model_index[r]]),
        )
    mean = error_sums / max(error_window_samples, 1)
    return BatchResult(
        columns=typed_columns(record, recorded),
        mean_abs_error=mean,
        state=state,
        dt_s=float(dt_s),
    )


def batch_bytes_per_run(period_samples: int, *, log_size: int) -> int:
    """State memory of one batch run, bytes (without its recorded columns)."""
    return bytes_per_run(new_state([period_samples], log_size=log_size))
