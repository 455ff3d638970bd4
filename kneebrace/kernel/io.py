"""The kernel's inputs and recorded columns on the Python side: building, checking, typing."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from kneebrace.kernel.loop import COLUMNS, LoopInputs
from kneebrace.plant import check_operating_range

#: Columns kept as integers or booleans (the kernel records float64).
_TYPED_COLUMNS = {"saturation_state": np.int8, "fault_kind": np.int8, "reachable": np.bool_}


def _rows(name: str, values: npt.ArrayLike, n_runs: int, n: int, dtype: type) -> np.ndarray:
    array: np.ndarray = np.asarray(values, dtype=dtype)
    if array.ndim == 1:
        array = array[None, :]
    if array.ndim != 2 or array.shape[0] not in (1, n_runs) or array.shape[1] != n:
        raise ValueError(f"{name} must be [{n}], [1, {n}] or [{n_runs}, {n}], got {array.shape}")
    return np.require(array, requirements=["C_CONTIGUOUS", "WRITEABLE"])  # one kernel type


def loop_inputs(
    n_runs: int,
    *,
    flexion_deg: npt.ArrayLike,
    ap_force_n: npt.ArrayLike,
    ie_torque_nmm: npt.ArrayLike,
    reference_ap_mm: npt.ArrayLike,
    reference_ie_deg: npt.ArrayLike,
    sensor_ap_offset_mm: npt.ArrayLike | None = None,
    sensor_ie_offset_deg: npt.ArrayLike | None = None,
    sensor_missing: npt.ArrayLike | None = None,
) -> LoopInputs:
    """Checked :class:`LoopInputs`: each ``[N]``/``[1, N]`` (shared) or ``[n_runs, N]``.

    Raises
    ------
    OperatingRangeError
        If flexion or a load is outside the operating range.
    ValueError
        On mismatched shapes or non-finite references.
    """
    n = np.asarray(flexion_deg).shape[-1]
    given = {
        "flexion_deg": flexion_deg,
        "ap_force_n": ap_force_n,
        "ie_torque_nmm": ie_torque_nmm,
        "reference_ap_mm": reference_ap_mm,
        "reference_ie_deg": reference_ie_deg,
        "sensor_ap_offset_mm": np.zeros(n) if sensor_ap_offset_mm is None else sensor_ap_offset_mm,
        "sensor_ie_offset_deg": np.zeros(n)
        if sensor_ie_offset_deg is None
        else sensor_ie_offset_deg,
    }
    rows = {name: _rows(name, v, n_runs, n, np.float64) for name, v in given.items()}
    missing = np.zeros(n, dtype=bool) if sensor_missing is None else sensor_missing
    inputs = LoopInputs(
        **rows, sensor_missing=_rows("sensor_missing", missing, n_runs, n, np.bool_)
    )
    check_operating_range(
        inputs.flexion_deg, inputs.ap_force_n, inputs.ie_torque_nmm, what="loop inputs"
    )
    for name in ("reference_ap_mm", "reference_ie_deg"):
        if not np.all(np.isfinite(getattr(inputs, name))):
            raise ValueError(f"{name} must be finite")
    return inputs


def column_slots(record: Sequence[str]) -> npt.NDArray[np.int64]:
    """Where each of :data:`COLUMNS` is recorded (-1: not), for the kernel."""
    unknown = sorted(set(record) - set(COLUMNS))
    if unknown or len(set(record)) != len(record):
        raise ValueError(f"record must name distinct columns of {COLUMNS}, got {list(record)}")
    slot = np.full(len(COLUMNS), -1, dtype=np.int64)
    for i, name in enumerate(record):
        slot[COLUMNS.index(name)] = i
    return slot


def typed_column(name: str, values: npt.NDArray[np.float64]) -> npt.NDArray[np.generic]:
    """A recorded column in its own dtype (states and faults int8, reachability bool)."""
    dtype = _TYPED_COLUMNS.get(name)
    return values if dtype is None else values.astype(dtype)
