"""The kernel's inputs and recorded columns on the Python side: building, checking, typing."""

from __future__ import annotations

from collections.abc import Sequence
from functools import lru_cache

import numpy as np
import numpy.typing as npt

from kneebrace.kernel.loop import COLUMNS, LoopInputs, SensorArrays
from kneebrace.plant import check_operating_range

__all__ = [
    "PERFECT_SENSOR",
    "column_slots",
    "loop_inputs",
    "sensor_arrays",
    "typed_columns",
]

#: Columns kept as integers or booleans (the kernel records float64).
_TYPED_COLUMNS = {
    "saturation_state": np.int8,
    "fault_kind": np.int8,
    "reachable": np.bool_,
    "extrapolated": np.bool_,
}


def _rows(name: str, values: npt.ArrayLike, n_runs: int, n: int | None, dtype: type) -> np.ndarray:
    """``values`` as a C-contiguous ``[1 or n_runs, n]`` array (one compiled type per dtype)."""
    array: np.ndarray = np.asarray(values, dtype=dtype)
    if array.ndim == 0:
        array = array.reshape(1, 1)
    elif array.ndim == 1:
        array = array[None, :]
    width = array.shape[-1]
    if array.ndim != 2 or array.shape[0] not in (1, n_runs) or (n is not None and width != n):
        raise ValueError(f"{name} must be [L], [1, L] or [{n_runs}, L], got {array.shape}")
    return np.require(array, requirements=["C_CONTIGUOUS", "WRITEABLE"])


def loop_inputs(
    n_runs: int,
    *,
    flexion_deg: npt.ArrayLike,
    ap_force_n: npt.ArrayLike,
    ie_torque_nmm: npt.ArrayLike,
    reference_ap_mm: npt.ArrayLike,
    reference_ie_deg: npt.ArrayLike,
) -> LoopInputs:
    """Checked :class:`LoopInputs`: each ``[L]``/``[1, L]`` (shared) or ``[n_runs, L]``, one
    ``L`` for all (the kernel reads them cyclically).

    Raises
    ------
    OperatingRangeError
        If flexion is outside 0-90 deg or a load beyond the hard limit
        (:func:`kneebrace.plant.check_operating_range`).
    ValueError
        On mismatched shapes or non-finite references.
    """
    length = np.asarray(flexion_deg).shape[-1]
    given = {
        "flexion_deg": flexion_deg,
        "ap_force_n": ap_force_n,
        "ie_torque_nmm": ie_torque_nmm,
        "reference_ap_mm": reference_ap_mm,
        "reference_ie_deg": reference_ie_deg,
    }
    inputs = LoopInputs(**{k: _rows(k, v, n_runs, length, np.float64) for k, v in given.items()})
    if length < 1:
        raise ValueError("the inputs need at least one sample")
    check_operating_range(
        inputs.flexion_deg, inputs.ap_force_n, inputs.ie_torque_nmm, what="loop inputs"
    )
    for name in ("reference_ap_mm", "reference_ie_deg"):
        if not np.all(np.isfinite(getattr(inputs, name))):
            raise ValueError(f"{name} must be finite")
    return inputs


#: The perfect sensor: no offset, nothing missing, for every run and sample.
PERFECT_SENSOR = SensorArrays(
    ap_offset_mm=np.zeros((1, 1)),
    ie_offset_deg=np.zeros((1, 1)),
    missing=np.zeros((1, 1), dtype=np.bool_),
    flexion_offset_deg=np.zeros((1, 1)),
)


def sensor_arrays(
    n_runs: int,
    n: int,
    *,
    ap_offset_mm: npt.ArrayLike = 0.0,
    ie_offset_deg: npt.ArrayLike = 0.0,
    missing: npt.ArrayLike = False,
    flexion_offset_deg: npt.ArrayLike = 0.0,
) -> SensorArrays:
    """:class:`SensorArrays` for ``n_runs`` runs over ``n`` samples: each a scalar (every run and
    sample), ``[n]``/``[1, n]`` (every run) or ``[n_runs, n]``, or ``[n_runs, 1]``."""

    def checked(name: str, values: npt.ArrayLike, dtype: type) -> np.ndarray:
        array = _rows(name, values, n_runs, None, dtype)
        if array.shape[1] not in (1, n):
            raise ValueError(f"{name} must have 1 or {n} samples, got {array.shape[1]}")
        return array

    return SensorArrays(
        ap_offset_mm=checked("ap_offset_mm", ap_offset_mm, np.float64),
        ie_offset_deg=checked("ie_offset_deg", ie_offset_deg, np.float64),
        missing=checked("missing", missing, np.bool_),
        flexion_offset_deg=checked("flexion_offset_deg", flexion_offset_deg, np.float64),
    )


@lru_cache(maxsize=64)
def column_slots(record: tuple[str, ...]) -> npt.NDArray[np.int64]:
    """Where each of :data:`COLUMNS` is recorded (-1: not), for the kernel (read-only)."""
    unknown = sorted(set(record) - set(COLUMNS))
    if unknown or len(set(record)) != len(record):
        raise ValueError(f"record must name distinct columns of {COLUMNS}, got {list(record)}")
    slot = np.full(len(COLUMNS), -1, dtype=np.int64)
    for i, name in enumerate(record):
        slot[COLUMNS.index(name)] = i
    return slot


def typed_columns(
    record: Sequence[str], recorded: npt.NDArray[np.float64]
) -> dict[str, npt.NDArray[np.generic]]:
    """Recorded ``[R, C, n]`` (or ``[C, n]``) as column name -> array in its own dtype
    (states and faults int8, reachability bool)."""
    out: dict[str, npt.NDArray[np.generic]] = {}
    for i, name in enumerate(record):
        values = recorded[..., i, :]
        dtype = _TYPED_COLUMNS.get(name)
        out[name] = values if dtype is None else values.astype(dtype)
    return out
