"""Motion recovery of the braced knee (thesis Sec. 5.1, Eq. 5.1).

``Recovery(%) = 100 - 100 * MAE(x_brace, x_intact) / MAE(x_deficient, x_intact)``, per degree of
freedom (AP displacement in mm or IE rotation in deg; the ratio is unit-free):

* 100 %: the braced knee moves exactly like the intact knee;
* 0 %: the brace does nothing (braced == deficient, in MAE);
* < 0 %: the brace makes the motion worse than no brace at all;
* 50 %: the mean distance to intact motion is halved.

When the deficient knee moves exactly like the intact knee over the window (``MAE = 0``) there
is nothing to recover and Eq. 5.1 divides by zero: every function here raises ``ValueError``
rather than returning NaN or a made-up number, so a caller never plots or stores a meaningless
percentage. Non-finite samples raise ``ValueError`` too.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

__all__ = [
    "mean_absolute_error",
    "recovery_over_window",
    "recovery_pct",
    "recovery_per_cycle",
]

FloatArray = npt.NDArray[np.float64]


def _as_signals(
    braced: npt.ArrayLike, intact: npt.ArrayLike, deficient: npt.ArrayLike
) -> tuple[FloatArray, FloatArray, FloatArray]:
    arrays = [np.asarray(a, dtype=np.float64) for a in (braced, intact, deficient)]
    shapes = {a.shape for a in arrays}
    if len(shapes) != 1 or arrays[0].ndim != 1:
        raise ValueError(
            "braced, intact and deficient must be 1-D signals of one length, got shapes "
            + ", ".join(str(a.shape) for a in arrays)
        )
    for name, a in zip(("braced", "intact", "deficient"), arrays, strict=True):
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{name} signal contains NaN or inf")
    return arrays[0], arrays[1], arrays[2]


def mean_absolute_error(a: npt.ArrayLike, b: npt.ArrayLike) -> float:
    """Mean absolute difference of two equally long signals, in their unit.

    Examples
    --------
    >>> mean_absolute_error([1.0, 2.0, 3.0], [1.0, 0.0, 4.0])
    1.0
    """
    a_arr = np.asarray(a, dtype=np.float64)
    b_arr = np.asarray(b, dtype=np.float64)
    if a_arr.shape != b_arr.shape or a_arr.size == 0:
        raise ValueError(
            f"need two non-empty signals of one shape, got {a_arr.shape}, {b_arr.shape}"
        )
    return float(np.mean(np.abs(a_arr - b_arr)))


def _recovery(braced: FloatArray, intact: FloatArray, deficient: FloatArray, where: str) -> float:
    mae_deficient = mean_absolute_error(deficient, intact)
    if mae_deficient == 0.0:
        raise ValueError(
            f"recovery undefined {where}: the deficient knee moves exactly like the intact knee "
            "(MAE 0), so there is no laxity to recover (Eq. 5.1 would divide by zero)"
        )
    return 100.0 - 100.0 * mean_absolute_error(braced, intact) / mae_deficient


def recovery_pct(
    braced: npt.ArrayLike,
    intact: npt.ArrayLike,
    deficient: npt.ArrayLike,
    *,
    mask: npt.ArrayLike | None = None,
) -> float:
    """Motion recovery in percent, thesis Eq. 5.1, over all samples or a masked subset.

    Parameters
    ----------
    braced, intact, deficient:
        One DOF of the braced, ACL-intact and ACL-deficient knee motion, 1-D of one length, in
        one unit (mm for AP, deg for IE), finite.
    mask:
        Optional boolean array of the same length selecting the samples to use.

    Returns
    -------
    float
        ``100 - 100 * MAE(braced, intact) / MAE(deficient, intact)``, in percent; at most 100,
        unbounded below.

    Raises
    ------
    ValueError
        Mismatched shapes, non-finite samples, an empty selection, or ``MAE(deficient,
        intact) == 0`` over the selection (recovery undefined).

    Examples
    --------
    >>> recovery_pct([1.0, 2.0], [0.0, 0.0], [2.0, 4.0])  # error halved
    50.0
    """
    b, i, d = _as_signals(braced, intact, deficient)
    if mask is not None:
        m = np.asarray(mask)
        if m.dtype != np.bool_ or m.shape != b.shape:
            raise ValueError(f"mask must be a boolean array of shape {b.shape}")
        b, i, d = b[m], i[m], d[m]
    if b.size == 0:
        raise ValueError("no samples selected for the recovery")
    return _recovery(b, i, d, "over the selected samples")


def recovery_over_window(
    time_s: npt.ArrayLike,
    braced: npt.ArrayLike,
    intact: npt.ArrayLike,
    deficient: npt.ArrayLike,
    start_s: float,
    end_s: float,
) -> float:
    """Recovery (Eq. 5.1) over the closed time window ``start_s <= t <= end_s``.

    The thesis reports recovery over "[10 12] seconds" (Sec. 5.2-5.6); both ends are included.

    Parameters
    ----------
    time_s:
        Sample times in s, 1-D, same length as the signals, finite.
    braced, intact, deficient:
        See :func:`recovery_pct`.
    start_s, end_s:
        Window in s, ``start_s <= end_s``.

    Returns
    -------
    float
        Recovery in percent over the window.

    Raises
    ------
    ValueError
        As :func:`recovery_pct`, or a reversed or empty window.

    Examples
    --------
    >>> t = [0.0, 1.0, 2.0, 3.0]
    >>> recovery_over_window(t, [4.0, 4.0, 0.0, 0.0], [0.0] * 4, [4.0] * 4, 2.0, 3.0)
    100.0
    """
    t = np.asarray(time_s, dtype=np.float64)
    b, i, d = _as_signals(braced, intact, deficient)
    if t.shape != b.shape or not np.all(np.isfinite(t)):
        raise ValueError(f"time_s must be finite with shape {b.shape}, got {t.shape}")
    if not start_s <= end_s:
        raise ValueError(f"window start {start_s} s is after its end {end_s} s")
    in_window = (t >= start_s) & (t <= end_s)
    if not np.any(in_window):
        raise ValueError(f"no samples in the window [{start_s}, {end_s}] s")
    return _recovery(b[in_window], i[in_window], d[in_window], f"in [{start_s}, {end_s}] s")


def recovery_per_cycle(
    cycle_index: npt.ArrayLike,
    braced: npt.ArrayLike,
    intact: npt.ArrayLike,
    deficient: npt.ArrayLike,
) -> list[dict[str, float | int]]:
    """Recovery (Eq. 5.1) of one DOF per gait cycle (ILC iteration).

    Parameters
    ----------
    cycle_index:
        Integer gait-cycle number of every sample, 1-D, same length as the signals (samples of
        one cycle need not be contiguous).
    braced, intact, deficient:
        See :func:`recovery_pct`.

    Returns
    -------
    list of dict
        One row per cycle, in increasing cycle number, with keys ``cycle`` (int),
        ``n_samples`` (int), ``mae_braced`` and ``mae_deficient`` (MAE to the intact knee, in
        the signals' unit) and ``recovery_pct`` (percent).

    Raises
    ------
    ValueError
        As :func:`recovery_pct`; a cycle whose deficient motion equals the intact one names
        that cycle in the message.

    Examples
    --------
    >>> rows = recovery_per_cycle([0, 0, 1, 1], [2.0, 2.0, 1.0, 1.0], [0.0] * 4, [2.0] * 4)
    >>> [row["recovery_pct"] for row in rows]
    [0.0, 50.0]
    """
    b, i, d = _as_signals(braced, intact, deficient)
    cycles = np.asarray(cycle_index)
    if cycles.shape != b.shape or not np.issubdtype(cycles.dtype, np.integer):
        raise ValueError(f"cycle_index must be an integer array of shape {b.shape}")
    rows: list[dict[str, float | int]] = []
    for cycle in np.unique(cycles):
        sel = cycles == cycle
        rows.append(
            {
                "cycle": int(cycle),
                "n_samples": int(np.count_nonzero(sel)),
                "mae_braced": mean_absolute_error(b[sel], i[sel]),
                "mae_deficient": mean_absolute_error(d[sel], i[sel]),
                "recovery_pct": _recovery(b[sel], i[sel], d[sel], f"in gait cycle {int(cycle)}"),
            }
        )
    return rows
