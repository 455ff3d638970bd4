""":func:`run_batch`: many complete closed-loop runs at once on the kernel.

Every run has its own settings (:class:`~kneebrace.kernel.pack.RunConfig`) and model (patient);
inputs are ``[R, N]`` arrays or ``[N]`` / ``[1, N]`` ones shared by every run (one gait for a
cohort). Runs are independent, so Python threads spread them over the CPU cores (the compiled code
releases the GIL).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pandas as pd

from kneebrace.kernel.events import KIND_NAMES, NO_FAULT, render_log
from kneebrace.kernel.io import column_slots, loop_inputs, typed_column
from kneebrace.kernel.loop import COLUMNS, LoopInputs, run_range
from kneebrace.kernel.pack import LoopModel, RunConfig, pack_models, pack_settings
from kneebrace.kernel.state import RUNNING, StateArrays, bytes_per_run, new_state

Array = npt.NDArray[np.float64]

#: ``simulate()``'s time-series columns in its order (those the kernel records, and the inputs).
SIMULATE_COLUMNS = (
    "time_s",
    "cycle",
    "flexion_deg",
    "ap_force_n",
    "ie_torque_nmm",
    "intact_ap_mm",
    "intact_ie_deg",
    "deficient_ap_mm",
    "deficient_ie_deg",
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
)


@dataclass(frozen=True)
class BatchResult:
    """The recorded columns of ``R`` runs and their supervisors' logs."""

    columns: dict[str, npt.NDArray[np.generic]]
    """Column name -> ``[R, N]`` array (:data:`kneebrace.kernel.loop.COLUMNS`)."""
    inputs: LoopInputs
    """What the runs were given."""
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

    def series(self, run: int, *, time_s: npt.ArrayLike, cycle: npt.ArrayLike) -> pd.DataFrame:
        """Run ``run`` as ``simulate()``'s time series (needs every column recorded)."""
        missing = [c for c in SIMULATE_COLUMNS[7:] if c not in self.columns]
        if missing:
            raise ValueError(f"columns {missing} were not recorded")

        def given(values: np.ndarray) -> Array:
            return np.asarray(values[run if values.shape[0] > 1 else 0])

        data = {
            "time_s": np.asarray(time_s, dtype=float),
            "cycle": np.asarray(cycle),
            "flexion_deg": given(self.inputs.flexion_deg),
            "ap_force_n": given(self.inputs.ap_force_n),
            "ie_torque_nmm": given(self.inputs.ie_torque_nmm),
            "intact_ap_mm": given(self.inputs.reference_ap_mm),
            "intact_ie_deg": given(self.inputs.reference_ie_deg),
        }
        data.update({name: self.columns[name][run] for name in SIMULATE_COLUMNS[7:]})
        return pd.DataFrame(data)


def run_batch(
    models: Sequence[LoopModel],
    runs: Sequence[RunConfig],
    *,
    flexion_deg: npt.ArrayLike,
    ap_force_n: npt.ArrayLike,
    ie_torque_nmm: npt.ArrayLike,
    reference_ap_mm: npt.ArrayLike,
    reference_ie_deg: npt.ArrayLike,
    dt_s: float,
    sensor_ap_offset_mm: npt.ArrayLike | None = None,
    sensor_ie_offset_deg: npt.ArrayLike | None = None,
    sensor_missing: npt.ArrayLike | None = None,
    record: Sequence[str] = COLUMNS,
    log_size: int = 1000,
    threads: int | None = None,
) -> BatchResult:
    """Run ``len(runs)`` complete closed loops from an unactuated knee.

    Parameters
    ----------
    models:
        The patient models the runs refer to (:attr:`RunConfig.model` indexes them).
    runs:
        One settings set per run.
    flexion_deg, ap_force_n, ie_torque_nmm:
        External conditions (deg, N, N*mm): ``[N]``/``[1, N]`` shared or ``[R, N]`` per run.
    reference_ap_mm, reference_ie_deg:
        Reference (ACL-intact) motion, mm and deg, same shapes.
    dt_s:
        Sample period, s.
    sensor_ap_offset_mm, sensor_ie_offset_deg, sensor_missing:
        Sensor model per sample (see :meth:`kneebrace.kernel.live.KernelLoop.step`).
    record:
        Columns to keep (each costs ``8 R N`` bytes).
    log_size:
        Supervisor events kept per log and run.
    threads:
        Threads the runs are spread over (default: one per CPU core, at most one per run).

    Raises
    ------
    OperatingRangeError
        If an input is outside the operating range.
    RuntimeError
        If a run's plant equilibrium does not converge (naming the runs and samples).
    """
    n_runs = len(runs)
    inputs = loop_inputs(
        n_runs,
        flexion_deg=flexion_deg,
        ap_force_n=ap_force_n,
        ie_torque_nmm=ie_torque_nmm,
        reference_ap_mm=reference_ap_mm,
        reference_ie_deg=reference_ie_deg,
        sensor_ap_offset_mm=sensor_ap_offset_mm,
        sensor_ie_offset_deg=sensor_ie_offset_deg,
        sensor_missing=sensor_missing,
    )
    n = inputs.flexion_deg.shape[1]
    model_arrays = pack_models(models)
    settings = pack_settings(runs, dt_s=dt_s, n_models=model_arrays.n_models)
    state = new_state([run.period_samples for run in runs], log_size=log_size)
    record = tuple(record)
    slot = column_slots(record)
    recorded = np.zeros((n_runs, len(record), n))
    n_threads = min(n_runs, threads or os.cpu_count() or 1)
    if n_threads < 1:
        raise ValueError(f"threads must be >= 1, got {threads}")
    args = (inputs, n, recorded, slot)
    if n_threads == 1:
        run_range(model_arrays, settings, state, 0, n_runs, *args)
    else:
        # A few tasks per thread, so a slow run does not leave the other cores idle.
        edges = np.linspace(0, n_runs, min(n_runs, 4 * n_threads) + 1).astype(int)
        with ThreadPoolExecutor(max_workers=n_threads) as pool:
            tasks = [
                pool.submit(run_range, model_arrays, settings, state, int(a), int(b), *args)
                for a, b in zip(edges[:-1], edges[1:], strict=True)
            ]
            for task in tasks:
                task.result()
    failed = np.flatnonzero(state.plant.status != RUNNING)
    if failed.size:
        where = ", ".join(f"run {r} sample {state.plant.status_sample[r]}" for r in failed[:5])
        raise RuntimeError(f"braced-knee equilibrium did not converge ({where})")
    columns = {name: typed_column(name, recorded[:, i]) for i, name in enumerate(record)}
    return BatchResult(columns=columns, inputs=inputs, state=state, dt_s=float(dt_s))


def batch_bytes_per_run(period_samples: int, *, log_size: int) -> int:
    """State memory of one batch run, bytes (without its recorded columns)."""
    return bytes_per_run(new_state([period_samples], log_size=log_size))
