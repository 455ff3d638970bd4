"""Stride detection: the stride time and the heel strikes of a gait, found from knee flexion.

The thesis sets the ILC's iteration time (one stride) by hand and lists gait-cycle detection as
missing (Ch. 7). :func:`estimate_stride_time_s` finds the stride time as the flexion signal's
period (its highest autocorrelation peak, refined to a fraction of a sample),
:func:`detect_heel_strikes` places each heel strike where the normative profile
(:mod:`kneebrace.gait`) has it relative to the swing peak of flexion. Used by every gait import
(:mod:`kneebrace.gait_import`) and by :func:`kneebrace.simulation.simulate` for gaits without a
stated stride time.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Final

import numpy as np
import numpy.typing as npt
from scipy import optimize, signal

from kneebrace.errors import DataProblem, KneebraceDataError
from kneebrace.gait import FloatArray, normative_flexion_deg

__all__ = ["FLEXION_LOWPASS_HZ", "detect_heel_strikes", "estimate_stride_time_s"]


#: Low-pass cut-off (Hz) applied to flexion before peak detection (Winter 2009 uses about 6 Hz
#: for gait kinematics).
FLEXION_LOWPASS_HZ: Final = 6.0


def _checked_flexion(flexion_deg: npt.ArrayLike, rate_hz: float) -> FloatArray:
    x = np.asarray(flexion_deg, dtype=float)
    if x.ndim != 1 or x.size < 3:
        raise KneebraceDataError(DataProblem("flexion must be a 1-D signal of at least 3 samples"))
    if not np.all(np.isfinite(x)):
        raise KneebraceDataError(DataProblem("flexion contains non-finite values"))
    if not (np.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f"rate_hz must be positive, got {rate_hz}")
    return x


def _lowpass(x: FloatArray, rate_hz: float) -> FloatArray:
    if rate_hz <= 4.0 * FLEXION_LOWPASS_HZ or x.size < 40:
        return x
    sos = signal.butter(4, FLEXION_LOWPASS_HZ, fs=rate_hz, output="sos")
    return np.asarray(signal.sosfiltfilt(sos, x), dtype=float)


def _parabolic_offset(left: float, centre: float, right: float) -> float:
    """Vertex offset (in samples, within +-0.5) of the parabola through three samples."""
    denominator = left - 2.0 * centre + right
    if denominator == 0.0:
        return 0.0
    return float(np.clip(0.5 * (left - right) / denominator, -0.5, 0.5))


def estimate_stride_time_s(
    flexion_deg: npt.ArrayLike,
    rate_hz: float,
    *,
    min_stride_s: float = 0.5,
    max_stride_s: float = 3.0,
) -> float:
    """Stride duration (s) of a knee flexion signal, by autocorrelation.

    The lag of the highest autocorrelation peak in ``[min_stride_s, max_stride_s]`` (biased
    estimate, which favours the fundamental over its multiples) is refined to a fraction of a
    sample by minimizing the mean squared difference between the signal and its copy shifted by
    the lag. Needs at least two strides of signal.

    Parameters
    ----------
    flexion_deg:
        Knee flexion in deg, uniformly sampled.
    rate_hz:
        Sample rate in Hz.
    min_stride_s, max_stride_s:
        Search range of the stride duration in s.

    Raises
    ------
    KneebraceDataError
        If the signal is too short or not periodic in the search range.

    Examples
    --------
    >>> from kneebrace.gait import normative_gait
    >>> gait = normative_gait(duration_s=6.0, rate_hz=200.0, stride_time_s=1.25)
    >>> round(estimate_stride_time_s(gait.flexion_deg, 200.0), 3)
    1.25
    """
    x = _checked_flexion(flexion_deg, rate_hz)
    x = x - x.mean()
    n = x.size
    energy = float(x @ x)
    min_lag = max(int(np.floor(min_stride_s * rate_hz)), 2)
    max_lag = min(int(np.ceil(max_stride_s * rate_hz)), n // 2)
    if energy == 0.0 or max_lag <= min_lag + 1:
        raise KneebraceDataError(
            DataProblem(
                f"flexion signal of {n / rate_hz:.3g} s is too short or constant to estimate a "
                f"stride between {min_stride_s:g} and {max_stride_s:g} s (needs two strides)"
            )
        )
    size = int(2 ** np.ceil(np.log2(2 * n)))
    spectrum = np.fft.rfft(x, size)
    biased = np.fft.irfft(spectrum * np.conj(spectrum), size)[:n] / energy
    lags = np.arange(min_lag, max_lag + 1)
    window = biased[min_lag - 1 : max_lag + 2]
    is_peak = (window[1:-1] >= window[:-2]) & (window[1:-1] > window[2:])
    if not np.any(is_peak):
        raise KneebraceDataError(
            DataProblem("no periodic gait found in the flexion signal (no autocorrelation peak)")
        )
    candidates = lags[is_peak]
    best = int(candidates[np.argmax(biased[candidates])])
    if biased[best] < 0.3:
        raise KneebraceDataError(
            DataProblem(
                f"no periodic gait found in the flexion signal (autocorrelation {biased[best]:.2f})"
            )
        )
    # sub-sample refinement: the lag that minimizes the mean squared difference between the
    # signal and its shifted copy (linear interpolation); exact for a periodic signal, and
    # unaffected by the mean or by white noise (which only adds a constant)
    samples = np.arange(n, dtype=float)

    def mean_squared_difference(lag: float) -> float:
        overlap = samples[: n - int(np.ceil(lag))]
        shifted = np.interp(overlap + lag, samples, x)
        return float(np.mean((shifted - x[: overlap.size]) ** 2))

    result = optimize.minimize_scalar(
        mean_squared_difference,
        # the biased peak sits a little short of the true lag (its 1 - lag/n taper)
        bounds=(best - max(2.0, 0.02 * best), best + max(2.0, 0.02 * best)),
        method="bounded",
        options={"xatol": 1e-4},
    )
    return float(result.x) / rate_hz


def _swing_peak_times_s(x: FloatArray, rate_hz: float, stride_s: float) -> FloatArray:
    """Times (s) of the swing peaks: maxima of the low-passed flexion, one per stride,
    refined to a fraction of a sample by a parabola through the three highest samples."""
    smooth = _lowpass(x, rate_hz)
    span = float(np.percentile(smooth, 95) - np.percentile(smooth, 5))
    peaks, _ = signal.find_peaks(
        smooth, distance=max(int(0.6 * stride_s * rate_hz), 1), prominence=0.4 * span
    )
    peaks = peaks[(peaks > 0) & (peaks < x.size - 1)]
    offsets = [_parabolic_offset(smooth[p - 1], smooth[p], smooth[p + 1]) for p in peaks]
    return (peaks + np.asarray(offsets, dtype=float)) / rate_hz


@lru_cache(maxsize=32)
def _swing_peak_phase_fraction(rate_hz: float, stride_s: float) -> float:
    """Phase (fraction of the stride) at which :func:`_swing_peak_times_s` finds the swing peak
    of the normative profile at this rate and stride. Calibrating on the template removes the
    small shift that low-pass filtering gives an asymmetric peak."""
    n = int(np.ceil(4 * stride_s * rate_hz))
    template = normative_flexion_deg(100.0 * np.arange(n) / (stride_s * rate_hz))
    peak_times = _swing_peak_times_s(template, rate_hz, stride_s)
    fractions = np.mod(peak_times / stride_s, 1.0)
    return float(np.median(fractions))


def detect_heel_strikes(
    flexion_deg: npt.ArrayLike,
    rate_hz: float,
    *,
    stride_time_s: float | None = None,
) -> npt.NDArray[np.intp]:
    """Sample indices of heel strikes in a knee flexion signal.

    Swing peaks (the largest flexion of each stride) are found in the 6 Hz low-passed signal and
    refined to sub-sample time by a parabola; each heel strike is placed where the normative
    profile has it relative to the swing peak, ``(100 - 71.5) %`` of the local stride later
    (and one before the first peak). This is our kinematic event rule (the thesis sets the cycle
    by hand, Ch. 7); on measured data it is accurate to a few % of the stride.

    Parameters
    ----------
    flexion_deg:
        Knee flexion in deg, uniformly sampled.
    rate_hz:
        Sample rate in Hz.
    stride_time_s:
        Stride duration in s if known; otherwise :func:`estimate_stride_time_s` is used.

    Returns
    -------
    numpy.ndarray
        Increasing sample indices (nearest sample) inside the signal.

    Examples
    --------
    >>> from kneebrace.gait import normative_gait
    >>> gait = normative_gait(duration_s=4.0, rate_hz=100.0, stride_time_s=1.0)
    >>> detect_heel_strikes(gait.flexion_deg, 100.0)
    array([  0, 100, 200, 300, 400])
    """
    x = _checked_flexion(flexion_deg, rate_hz)
    stride = estimate_stride_time_s(x, rate_hz) if stride_time_s is None else float(stride_time_s)
    if not (np.isfinite(stride) and stride > 0):
        raise ValueError(f"stride_time_s must be positive, got {stride_time_s}")
    peak_times = _swing_peak_times_s(x, rate_hz, stride)
    if peak_times.size == 0:
        return np.zeros(0, dtype=np.intp)
    # stride k holds swing peak k at the template phase; its duration is best estimated by the
    # peak-to-peak gap before the peak (or after it, for the first peak), if plausible
    gaps = np.diff(peak_times)
    plausible_gaps = np.where(np.abs(gaps / stride - 1.0) < 0.3, gaps, stride)
    local_strides = np.full(peak_times.size, stride)
    if peak_times.size > 1:
        local_strides[1:] = plausible_gaps
        local_strides[0] = plausible_gaps[0]
    peak_fraction = _swing_peak_phase_fraction(float(rate_hz), round(stride, 4))
    strikes_s = np.concatenate(
        [
            [peak_times[0] - peak_fraction * local_strides[0]],
            peak_times + (1.0 - peak_fraction) * local_strides,
        ]
    )
    indices = np.rint(strikes_s * rate_hz).astype(np.intp)
    return np.unique(indices[(indices >= 0) & (indices < x.size)])
