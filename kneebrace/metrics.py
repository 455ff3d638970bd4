"""Motion recovery of the braced knee (thesis Sec. 5.1, Eq. 5.1).

``Recovery(%) = 100 - 100 * MAE(x_brace, x_intact) / MAE(x_deficient, x_intact)``, per degree of
freedom (AP displacement in mm or IE rotation in deg; the ratio is unit-free):

* 100 %: the braced knee moves exactly like the intact knee;
* 0 %: the brace does nothing (braced == deficient, in MAE);
* < 0 %: the brace makes the motion worse than no brace at all;
* 50 %: the mean distance to intact motion is halved.

When the deficient knee moves like the intact knee over the window (``MAE`` below
:data:`MIN_DEFICIENT_MAE`) there is nothing to recover and Eq. 5.1 divides by (nearly) zero: the
functions here raise ``ValueError`` and the streaming :class:`RecoveryAccumulator` reports
``None``, rather than a NaN or a made-up number, so a caller never plots or stores a
meaningless percentage. Non-finite samples raise ``ValueError`` too.

:class:`RecoveryAccumulator` is the one streaming implementation (running sums per gait cycle),
used by batch summaries and by the live dashboard alike.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal, get_args

import numpy as np
import numpy.typing as npt

__all__ = [
    "ALTERNATION_THRESHOLD_N",
    "MIN_DEFICIENT_MAE",
    "SCORING_KINDS",
    "CycleRecovery",
    "RecoveryAccumulator",
    "ScoringKind",
    "ScoringWindow",
    "complete_stride_flags",
    "complete_strides",
    "first_stride_staying_above",
    "max_sign_alternating_steps",
    "sign_alternating_steps",
    "mean_absolute_error",
    "recovery_over_window",
    "recovery_pct",
    "recovery_per_cycle",
    "scoring_windows",
    "weighted_recovery",
]

FloatArray = npt.NDArray[np.float64]

#: Smallest mean distance between the deficient and the intact knee (mm for AP, deg for IE) for
#: which Eq. 5.1 is evaluated; below it the injury does not show and recovery is undefined.
MIN_DEFICIENT_MAE = 1e-9


def _recovery_from_means(mae_braced: float, mae_deficient: float) -> float | None:
    """Eq. 5.1 from the two mean absolute errors; None where the injury does not show."""
    if not mae_deficient >= MIN_DEFICIENT_MAE:
        return None
    return 100.0 - 100.0 * mae_braced / mae_deficient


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
    value = _recovery_from_means(mean_absolute_error(braced, intact), mae_deficient)
    if value is None:
        raise ValueError(
            f"recovery undefined {where}: the deficient knee moves like the intact knee "
            f"(MAE {mae_deficient:.3g} < {MIN_DEFICIENT_MAE:g}), so there is no laxity to "
            "recover (Eq. 5.1 would divide by zero)"
        )
    return value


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


@dataclass(frozen=True)
class CycleRecovery:
    """Recovery (Eq. 5.1) of one gait cycle.

    Attributes
    ----------
    cycle:
        Gait cycle (stride) number since the start of the run.
    n_samples:
        Samples of the cycle seen so far.
    recovery_ap_pct, recovery_ie_pct:
        Recovery in percent, or None where the deficient knee moves like the intact one over
        the cycle (:data:`MIN_DEFICIENT_MAE`).
    """

    cycle: int
    n_samples: int
    recovery_ap_pct: float | None
    recovery_ie_pct: float | None


class RecoveryAccumulator:
    """Streaming Eq. 5.1 per gait cycle for AP and IE: running sums, bounded memory.

    Feed it samples in order (:meth:`add`, any batch size); cycle numbers never decrease.

    Parameters
    ----------
    keep_cycles:
        How many completed cycles to keep (oldest dropped); None keeps all (a batch run).

    Examples
    --------
    >>> acc = RecoveryAccumulator()
    >>> acc.add([0, 0, 1], braced_ap=[1, 1, 0], intact_ap=[0, 0, 0], deficient_ap=[2, 2, 2],
    ...         braced_ie=[0, 0, 0], intact_ie=[0, 0, 0], deficient_ie=[0, 0, 0])
    >>> [(c.cycle, c.recovery_ap_pct, c.recovery_ie_pct) for c in acc.cycles()]
    [(0, 50.0, None), (1, 100.0, None)]
    """

    def __init__(self, *, keep_cycles: int | None = None) -> None:
        self._done: deque[CycleRecovery] = deque(maxlen=keep_cycles)
        self._cycle: int | None = None
        self._sums = np.zeros(4)  # |braced - intact| AP, |deficient - intact| AP, same IE
        self._n = 0

    def add(
        self,
        cycle: npt.ArrayLike,
        *,
        braced_ap: npt.ArrayLike,
        intact_ap: npt.ArrayLike,
        deficient_ap: npt.ArrayLike,
        braced_ie: npt.ArrayLike,
        intact_ie: npt.ArrayLike,
        deficient_ie: npt.ArrayLike,
    ) -> None:
        """Add consecutive samples (mm for AP, deg for IE) with their gait cycle numbers."""
        cycles = np.asarray(cycle, dtype=np.int64)
        b_ap, i_ap, d_ap = _as_signals(braced_ap, intact_ap, deficient_ap)
        b_ie, i_ie, d_ie = _as_signals(braced_ie, intact_ie, deficient_ie)
        if cycles.shape != b_ap.shape or b_ie.shape != b_ap.shape:
            raise ValueError("cycle and the six signals need one length")
        if cycles.size == 0:
            return
        if np.any(np.diff(cycles) < 0) or (self._cycle is not None and cycles[0] < self._cycle):
            raise ValueError("cycle numbers must not decrease")
        errors = np.stack(
            [np.abs(b_ap - i_ap), np.abs(d_ap - i_ap), np.abs(b_ie - i_ie), np.abs(d_ie - i_ie)]
        )
        starts = np.flatnonzero(np.concatenate([[True], cycles[1:] != cycles[:-1]]))
        sums = np.add.reduceat(errors, starts, axis=1)
        counts = np.diff(np.append(starts, cycles.size))
        for j, start in enumerate(starts):
            number = int(cycles[start])
            if self._cycle is not None and number != self._cycle:
                self._done.append(self._current())
                self._sums[:] = 0.0
                self._n = 0
            self._cycle = number
            self._sums += sums[:, j]
            self._n += int(counts[j])

    def _current(self) -> CycleRecovery:
        assert self._cycle is not None
        n = max(self._n, 1)
        sums = [float(v) for v in self._sums]
        ap = _recovery_from_means(sums[0] / n, sums[1] / n)
        ie = _recovery_from_means(sums[2] / n, sums[3] / n)
        return CycleRecovery(self._cycle, self._n, ap, ie)

    def completed(self) -> list[CycleRecovery]:
        """Completed cycles (a cycle completes when the next one starts), oldest first."""
        return list(self._done)

    def in_progress(self) -> CycleRecovery | None:
        """The cycle being accumulated now (its recovery so far), or None before any sample."""
        return None if self._cycle is None else self._current()

    def cycles(self) -> list[CycleRecovery]:
        """Completed cycles and the one in progress."""
        current = self.in_progress()
        return self.completed() + ([] if current is None else [current])


#: How a run is scored: over the last (and first) 2 complete strides (the default, whole gait
#: cycles, so every phase counts once), or over the last (and first) 2 s as thesis Ch. 5 does
#: (for reproduction: 2 s is 1.82 strides of 1.1 s and counts part of the cycle twice).
ScoringKind = Literal["last_2_strides", "thesis_2s"]
SCORING_KINDS: tuple[str, ...] = get_args(ScoringKind)
#: Strides per scoring window, and the thesis's window length (s).
WINDOW_STRIDES = 2
THESIS_WINDOW_S = 2.0
#: A force step counts towards a sign-alternating run (:func:`sign_alternating_steps`) when it
#: is larger than this, N (1/800 of the PAM's 80 N range; the chatter of an unstable loop steps
#: at the slew ceiling, 1.28-5.12 N per sample at 1280-5120 N/s).
ALTERNATION_THRESHOLD_N = 0.1


@dataclass(frozen=True)
class ScoringWindow:
    """The samples a recovery is scored over: ``start_s <= t <= end_s`` (both ends included).

    Attributes
    ----------
    kind:
        One of :data:`SCORING_KINDS`.
    start_s, end_s:
        The window, s since the start of the run.
    strides:
        The stride (gait cycle) numbers in the window: the complete strides scored for
        ``"last_2_strides"`` (empty if the run has no complete stride: then the window is the
        whole run), every stride the window touches for ``"thesis_2s"``.
    """

    kind: str
    start_s: float
    end_s: float
    strides: tuple[int, ...]

    def mask(self, time_s: npt.ArrayLike) -> npt.NDArray[np.bool_]:
        """Which samples lie in the window."""
        t = np.asarray(time_s, dtype=np.float64)
        return (t >= self.start_s) & (t <= self.end_s)


def complete_stride_flags(
    cycle_index: npt.ArrayLike, phase_pct: npt.ArrayLike | None, stride_samples: int
) -> list[bool]:
    """Per stride number (in increasing order): does it run from one heel strike to the next
    inside the data?

    With a gait phase (% of the stride, wrapping to 0 at heel strike; strides may differ in
    length) a stride is complete if it starts at a heel strike (the first one only if the data
    start at phase 0) and the next stride starts inside the data or, for the last stride, its
    phase would wrap at the next sample. Without a phase (``phase_pct`` None, strides of
    ``stride_samples``), a stride is complete if it has all its samples.

    Examples
    --------
    >>> complete_stride_flags([0, 0, 1, 1, 1, 2], [50.0, 75.0, 0.0, 33.3, 66.7, 0.0], 3)
    [False, True, False]
    """
    cycle = np.asarray(cycle_index)
    numbers, counts = np.unique(cycle, return_counts=True)
    if phase_pct is None:
        return [bool(c == stride_samples) for c in counts]
    phase = np.asarray(phase_pct, dtype=np.float64)
    if phase.shape != cycle.shape:
        raise ValueError("phase_pct and cycle_index need one shape")
    tail = phase[cycle == numbers[-1]]
    ends_at_wrap = bool(tail.size >= 2 and tail[-1] + (tail[-1] - tail[-2]) >= 100.0 - 1e-9)
    flags = [True] * numbers.size
    flags[0] = bool(phase[0] == 0.0)
    flags[-1] = flags[-1] and ends_at_wrap
    return flags


def complete_strides(cycle_index: npt.ArrayLike, complete: Sequence[bool]) -> list[int]:
    """Stride numbers of the complete strides: ``complete[k]`` says whether stride number
    ``k`` (as in ``cycle_index``) runs from one heel strike to the next within the data.

    Examples
    --------
    >>> complete_strides([0, 0, 1, 1, 2], [True, True, False])
    [0, 1]
    """
    cycles = np.unique(np.asarray(cycle_index))
    if len(complete) != cycles.size:
        raise ValueError(f"need one flag per stride ({cycles.size}), got {len(complete)}")
    return [int(c) for c, ok in zip(cycles, complete, strict=True) if ok]


def scoring_windows(
    time_s: npt.ArrayLike,
    cycle_index: npt.ArrayLike,
    complete: Sequence[int],
    kind: ScoringKind = "last_2_strides",
) -> tuple[ScoringWindow, ScoringWindow]:
    """The last and the first scoring window of a run.

    Parameters
    ----------
    time_s, cycle_index:
        Sample times (s, increasing) and the stride number of every sample.
    complete:
        Stride numbers of the complete strides (:func:`complete_strides`).
    kind:
        ``"last_2_strides"``: the last and the first 2 complete strides (fewer if the run has
        fewer; the whole run if it has none). ``"thesis_2s"``: the last and the first
        :data:`THESIS_WINDOW_S` seconds (thesis Sec. 5.2-5.6, "[10 12] seconds").

    Examples
    --------
    >>> t = np.arange(10) * 0.5
    >>> last, first = scoring_windows(t, [0, 0, 1, 1, 2, 2, 3, 3, 4, 4], [0, 1, 2, 3])
    >>> (last.start_s, last.end_s, last.strides), (first.start_s, first.end_s, first.strides)
    ((2.0, 3.5, (2, 3)), (0.0, 1.5, (0, 1)))
    """
    t = np.asarray(time_s, dtype=np.float64)
    cycles = np.asarray(cycle_index)
    if t.shape != cycles.shape or t.size == 0:
        raise ValueError("time_s and cycle_index need one non-empty length")
    if kind == "thesis_2s":
        start, end = float(t[0]), float(t[-1])
        windows = ((end - THESIS_WINDOW_S, end), (start, start + THESIS_WINDOW_S))
        out = []
        for lo, hi in windows:
            inside = (t >= lo) & (t <= hi)
            out.append(
                ScoringWindow(kind, lo, hi, tuple(int(c) for c in np.unique(cycles[inside])))
            )
        return out[0], out[1]
    if kind != "last_2_strides":
        raise ValueError(f"scoring must be one of {SCORING_KINDS}, got {kind!r}")
    strides = sorted(int(c) for c in complete)
    if not strides:
        whole = ScoringWindow(kind, float(t[0]), float(t[-1]), ())
        return whole, whole

    def over(chosen: list[int]) -> ScoringWindow:
        inside = np.isin(cycles, chosen)
        return ScoringWindow(kind, float(t[inside][0]), float(t[inside][-1]), tuple(chosen))

    return over(strides[-WINDOW_STRIDES:]), over(strides[:WINDOW_STRIDES])


def weighted_recovery(r: float, recovery_ap_pct: float, recovery_ie_pct: float) -> float:
    """The Eq.-5.1-consistent objective at priority r: ``J = r Rec_AP + (1 - r) Rec_IE`` (%),
    with both recoveries over one window (``100 - 100 * mean(r |e_AP| / D_AP + (1 - r) |e_IE| /
    D_IE)``, which :mod:`kneebrace.oracle` bounds).

    Examples
    --------
    >>> weighted_recovery(0.25, 100.0, 20.0)
    40.0
    """
    if not 0.0 <= r <= 1.0:
        raise ValueError(f"priority r must be in [0, 1], got {r}")
    return r * recovery_ap_pct + (1.0 - r) * recovery_ie_pct


def sign_alternating_steps(forces: np.ndarray, threshold_n: float) -> np.ndarray:
    """Per sample: does the force oscillate from sample to sample without decaying?

    ``forces`` has shape ``(n,)`` or ``(n, k)`` (one column per PAM). With the steps
    ``d_j = F(j) - F(j - 1)``, sample ``t`` is flagged, in any column, when the four steps
    ``d_{t-1} .. d_{t+2}`` alternate in sign (+ - + - or - + - +), each is larger than
    ``threshold_n`` in magnitude, and none is smaller than the one two samples before
    (``|d_{t+1}| >= |d_{t-1}|``, ``|d_{t+2}| >= |d_t|``): a sample-rate oscillation that has not
    shrunk over two periods, the signature of a one-sample loop at or beyond its stability limit
    (a command flipping at the slew ceiling every sample is flagged at every sample but the
    first two and the last three). A stable loop's ring after a sharp input decays (two samples
    shrink it by ``rho^2`` with the loop's spectral radius ``rho < 1``); a smooth signal
    reverses its step only at extrema, once; a slew-limited ramp meeting its request reverses
    once or twice. None of these is flagged. Returns a boolean array of ``n`` samples.

    Examples
    --------
    >>> sign_alternating_steps(np.array([0.0, 5.0, 0.0, 5.0, 0.0, 5.0, 5.0]), 1.0).tolist()
    [False, False, True, True, False, False, False]
    >>> ring = 2.0 + (-0.5) ** np.arange(8)  # a stable loop's decaying ring
    >>> bool(sign_alternating_steps(ring, 0.01).any())
    False
    """
    f = np.asarray(forces, dtype=float)
    if f.ndim == 1:
        f = f[:, None]
    d = np.diff(f, axis=0)  # d[i] = F(i + 1) - F(i)
    size = np.abs(d)
    big = size > threshold_n
    reversal = (d[1:] * d[:-1] < 0) & big[1:] & big[:-1]  # reversal[i]: d[i] -> d[i + 1]
    growing = size[2:] >= size[:-2]  # growing[i]: |d[i + 2]| >= |d[i]|
    # sustained[i]: the steps d[i] .. d[i + 3], i.e. d_{t-1} .. d_{t+2} of sample t = i + 2.
    sustained = reversal[:-2] & reversal[1:-1] & reversal[2:] & growing[:-1] & growing[1:]
    out = np.zeros(f.shape[0], dtype=bool)
    out[2 : 2 + sustained.shape[0]] = np.any(sustained, axis=1)
    return out


def max_sign_alternating_steps(
    force_n: npt.ArrayLike, *, threshold_n: float = ALTERNATION_THRESHOLD_N
) -> int:
    """Longest run of consecutive force steps in sustained sign alternation
    (:func:`sign_alternating_steps`): 0 when no four steps larger than ``threshold_n`` (N)
    alternate without shrinking; a PAM flipping between rising and falling every sample (at its
    slew ceiling, say) over ``n`` samples gives ``n - 1``. A single reversal, a slew-limited ramp
    meeting its request or a decaying ring count 0.

    Examples
    --------
    >>> max_sign_alternating_steps([0.0, 2.0, 0.0, 2.0, 0.0, 0.1, 5.0, 9.0])
    4
    >>> max_sign_alternating_steps([0.0, 1.0, 2.0, 3.0, 2.0, 1.0])
    0
    """
    f = np.asarray(force_n, dtype=np.float64)
    if f.ndim != 1:
        raise ValueError("force_n must be one-dimensional")
    flagged = sign_alternating_steps(f, threshold_n)
    if not np.any(flagged):
        return 0
    edges = np.flatnonzero(np.diff(np.concatenate([[0], flagged.astype(np.int8), [0]])))
    # a flagged sample t vouches for the four steps d_{t-1} .. d_{t+2}: m in a row for m + 3
    return int(np.max(edges[1::2] - edges[::2])) + 3


def first_stride_staying_above(
    strides: Sequence[int],
    values: Sequence[float | None],
    bounds: Sequence[float | None],
    fraction: float,
) -> int | None:
    """The first stride from which ``value >= fraction * bound`` holds in every later stride
    (None if the last stride misses it, or a value or bound is undefined from there on).

    Examples
    --------
    >>> first_stride_staying_above([0, 1, 2, 3], [10.0, 95.0, 85.0, 92.0], [100.0] * 4, 0.9)
    3
    """
    if not len(strides) == len(values) == len(bounds):
        raise ValueError("strides, values and bounds need one length")
    first: int | None = None
    for stride, value, bound in zip(strides, values, bounds, strict=True):
        ok = value is not None and bound is not None and value >= fraction * bound
        if not ok:
            first = None
        elif first is None:
            first = int(stride)
    return first
