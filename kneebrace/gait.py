"""Gait profiles: the normative walking profile and the gait cycle a loop repeats (Sec. 3.3.2, 4.3).

One module of about 650 lines on purpose: the normative profile's synthesis and the types it
produces (:class:`GaitProfile`, :class:`GaitCycle`) share the body-weight scaling and the load
range checks; stride detection, the one separable topic, is :mod:`kneebrace.gait_strides`.

The thesis drives the knee model with the knee flexion of Bovi et al. (2011, adult, natural
speed; Sec. 3.3.2) and the AP force and IE torque of OrthoLoad patient K1L walking at 4 km/h
(file ``k1l_180908_1_15p``), given in %BW and scaled to the 87.5 kg body weight of cadaver
C926B_R (Sec. 4.3, Fig. 4.3). Neither data set ships with this project, so
:func:`normative_gait` *synthesizes* a profile with the same published features:

* flexion is a truncated Fourier series (10 harmonics) through the key points in
  :data:`FLEXION_KEY_POINTS` (heel strike about 5 deg, loading-response peak 17.5 deg at 13.5 %,
  mid-stance minimum 5 deg at 40 %, swing peak 60 deg at 71.5 %; Perry & Burnfield 2010,
  Winter 2009, Bovi et al. 2011);
* AP force and IE torque are sums of periodic smooth bumps (C-infinity, compact support) whose
  extremes reproduce the thesis's values for 87.5 kg (Sec. 3.7: AP -400 N posterior to +100 N
  anterior, IE -4 500 N*mm external to +10 200 N*mm internal), expressed in %BW and %BW*m like
  OrthoLoad, so that they scale linearly with body weight. The *timing* of the load peaks is our
  synthesis, not measured data (see ``docs/gait.md``).

Because the loads scale linearly with body weight, patients heavier than 87.5 kg leave the
thesis's +-400 N AP operating range (Sec. 3.7): the knee model extrapolates there and counts the
samples (:mod:`kneebrace.extrapolation`). Patients heavier than
:func:`normative_max_body_weight_kg` (175 kg) exceed the model's hard limit (+-800 N);
:meth:`GaitProfile.check_operating_range` reports this before the plant refuses.

The thesis sets the ILC iteration time by hand (Ch. 7 lists gait-cycle detection as missing);
:mod:`kneebrace.gait_strides` estimates it from flexion.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from functools import lru_cache
from typing import IO, Final

import numpy as np
import numpy.typing as npt
import pandas as pd
from scipy import optimize
from scipy.interpolate import PchipInterpolator

from kneebrace.conventions import (
    AP_LOAD_HARD_LIMIT_N,
    AP_LOAD_LIMIT_N,
    DEFAULT_BODY_WEIGHT_KG,
    FLEXION_MAX_DEG,
    FLEXION_MIN_DEG,
    GRAVITY_M_PER_S2,
    IE_TORQUE_HARD_LIMIT_NMM,
    IE_TORQUE_LIMIT_NMM,
)
from kneebrace.errors import OperatingRangeError
from kneebrace.settings import BODY_WEIGHT

FloatArray = npt.NDArray[np.float64]

#: CSV columns of a gait profile, in order.
GAIT_COLUMNS: Final = ("time_s", "gait_phase_pct", "flexion_deg", "ap_force_n", "ie_torque_nmm")

#: Knee flexion key points (gait phase %, flexion deg) of the normative profile. Heel strike at
#: 0 %, loading-response peak at 13.5 %, mid-stance minimum at 40 %, toe-off near 60 % with about
#: 38 deg, swing peak at 71.5 %, terminal-swing extension before the next heel strike (Perry &
#: Burnfield 2010; Winter 2009; Bovi et al. 2011 as used in thesis Sec. 3.3.2 / Fig. 3.5).
FLEXION_KEY_POINTS: Final = (
    (0.0, 5.0),
    (5.0, 10.0),
    (13.5, 17.5),
    (20.0, 14.5),
    (30.0, 7.5),
    (40.0, 5.0),
    (50.0, 9.0),
    (60.0, 38.0),
    (65.0, 51.0),
    (71.5, 60.0),
    (80.0, 49.0),
    (87.0, 28.0),
    (93.0, 11.0),
    (97.0, 4.5),
)

__all__ = [
    "AP_ANTERIOR_BUMPS",
    "AP_ANTERIOR_PEAK_PCT_BW",
    "AP_POSTERIOR_BUMPS",
    "AP_POSTERIOR_PEAK_PCT_BW",
    "CONTROL_RATE_HZ",
    "DEFAULT_LOAD_TIMING",
    "EARLY_STANCE_INTERNAL",
    "LATE_STANCE_INTERNAL",
    "LOAD_TIMINGS",
    "LoadTiming",
    "FLEXION_HARMONICS",
    "FLEXION_KEY_POINTS",
    "GAIT_COLUMNS",
    "IE_EXTERNAL_BUMPS",
    "IE_EXTERNAL_PEAK_PCT_BW_M",
    "IE_INTERNAL_BUMPS",
    "IE_INTERNAL_PEAK_PCT_BW_M",
    "NORMATIVE_GAIT_NAME",
    "STRIDE_RANGE_S",
    "FloatArray",
    "GaitCycle",
    "GaitProfile",
    "NormativeGaitSpec",
    "body_weight_n",
    "load_timing",
    "load_timing_suffix",
    "normative_ap_force_pct_bw",
    "normative_at_phase",
    "normative_cycle",
    "normative_flexion_deg",
    "normative_gait",
    "normative_ie_torque_pct_bw_m",
    "normative_max_body_weight_kg",
    "pct_bw_m_to_nmm",
    "pct_bw_to_n",
    "smooth_bump",
]

#: Harmonics kept in the flexion Fourier series (enough to hold every key point within 0.5 deg).
FLEXION_HARMONICS: Final = 10

#: AP force extremes in %BW (positive anterior): the thesis values for 87.5 kg (Sec. 3.7, -400 N
#: and +100 N) divided by 87.5 kg * 9.81 m/s^2, to 4 significant digits. The posterior peak is
#: rounded toward zero so that the default patient stays inside the +-400 N operating range.
AP_POSTERIOR_PEAK_PCT_BW: Final = -46.59
AP_ANTERIOR_PEAK_PCT_BW: Final = 11.65

#: IE torque extremes in %BW*m (OrthoLoad's unit: torque / body weight in N * 100, in N*m;
#: positive internal): thesis Sec. 3.7, -4 500 and +10 200 N*mm for 87.5 kg.
IE_EXTERNAL_PEAK_PCT_BW_M: Final = -0.5242
IE_INTERNAL_PEAK_PCT_BW_M: Final = 1.188

#: Load bumps (centre %, half-width %, relative amplitude), our synthesis of the stance pattern.
#: AP: a short anterior shear at loading response, then a posterior shear through mid and terminal
#: stance with its largest value in terminal stance; no load in swing.
AP_ANTERIOR_BUMPS: Final = ((6.0, 6.0, 1.0),)
AP_POSTERIOR_BUMPS: Final = ((25.0, 13.0, 0.55), (46.0, 14.0, 1.0))
#: IE: external torque in early stance, internal torque in terminal stance (the larger peak,
#: Bergmann et al. 2014 report about 10.5 N*m around the stem in walking), none in swing.
IE_EXTERNAL_BUMPS: Final = ((14.0, 12.0, 1.0),)
IE_INTERNAL_BUMPS: Final = ((45.0, 15.0, 1.0),)

Bumps = tuple[tuple[float, float, float], ...]


@dataclass(frozen=True)
class LoadTiming:
    """When in the stride the normative loads act: the bumps of each load (centre %, half-width
    %, relative amplitude). The extremes (%BW, %BW*m) are the same for every timing."""

    name: str
    """Identifier (``kneebrace simulate --load-timing``)."""
    description: str
    """What the timing is and where it comes from, for people (docs/gait.md has the sources)."""
    ap_anterior: Bumps
    ap_posterior: Bumps
    ie_external: Bumps
    ie_internal: Bumps


#: The default timing: internal torque in terminal stance, anterior shear at loading response
#: (they never overlap). Our synthesis of the thesis's extremes (docs/gait.md).
LATE_STANCE_INTERNAL: Final = LoadTiming(
    name="late_stance_internal",
    description="internal torque in terminal stance (31-59 % of the stride), anterior shear at "
    "loading response (0.6-11.5 %): the default synthesis (docs/gait.md)",
    ap_anterior=AP_ANTERIOR_BUMPS,
    ap_posterior=AP_POSTERIOR_BUMPS,
    ie_external=IE_EXTERNAL_BUMPS,
    ie_internal=IE_INTERNAL_BUMPS,
)
#: The early-stance scenario: the internal-torque peak in early stance (0-25 %), overlapping the
#: anterior shear, the external torque in terminal stance. A scenario for the stance phase where
#: the thesis sees the ACL-deficient knee's IE deviation (Sec. 5.6: 0 to about 30 % of the
#: cycle), not measured data (docs/gait.md).
EARLY_STANCE_INTERNAL: Final = LoadTiming(
    name="early_stance_internal",
    description="internal torque in early stance (0-25 % of the stride), overlapping the "
    "anterior shear; external torque in terminal stance: a scenario after the thesis's "
    "Sec. 5.6 observation (docs/gait.md)",
    ap_anterior=AP_ANTERIOR_BUMPS,
    ap_posterior=AP_POSTERIOR_BUMPS,
    ie_external=((45.0, 15.0, 1.0),),
    ie_internal=((12.5, 12.5, 1.0),),
)
#: Every load timing by name; the first is the default.
LOAD_TIMINGS: Final = {t.name: t for t in (LATE_STANCE_INTERNAL, EARLY_STANCE_INTERNAL)}
DEFAULT_LOAD_TIMING: Final = LATE_STANCE_INTERNAL.name


def load_timing(name: str) -> LoadTiming:
    """The :class:`LoadTiming` called ``name`` (ValueError naming the choices otherwise)."""
    try:
        return LOAD_TIMINGS[name]
    except KeyError:
        raise ValueError(
            f"load timing must be one of {', '.join(LOAD_TIMINGS)}, got {name!r}"
        ) from None


def body_weight_n(body_weight_kg: float) -> float:
    """Body weight in N (``kg * 9.81``), the reference of OrthoLoad's %BW."""
    return float(body_weight_kg) * GRAVITY_M_PER_S2


def _wrapped_phase_fraction(phase_pct: npt.ArrayLike) -> FloatArray:
    return np.mod(np.asarray(phase_pct, dtype=float) / 100.0, 1.0)


def smooth_bump(x: npt.ArrayLike) -> FloatArray:
    """The C-infinity bump ``exp(1 - 1 / (1 - x^2))`` for ``|x| < 1``, else 0; peak 1 at 0.

    Examples
    --------
    >>> [float(v) for v in smooth_bump([0.0, 1.0, -2.0])]
    [1.0, 0.0, 0.0]
    """
    x = np.asarray(x, dtype=float)
    out = np.zeros_like(x)
    inside = np.abs(x) < 1.0
    out[inside] = np.exp(1.0 - 1.0 / (1.0 - x[inside] ** 2))
    return out


def _bump_sum(
    phase_pct: npt.ArrayLike, bumps: tuple[tuple[float, float, float], ...]
) -> FloatArray:
    """Sum of periodic bumps over the stride (distance wrapped to [-50, 50) %)."""
    phase = np.asarray(phase_pct, dtype=float)
    total = np.zeros_like(phase)
    for centre_pct, half_width_pct, amplitude in bumps:
        distance = np.mod(phase - centre_pct + 50.0, 100.0) - 50.0
        total = total + amplitude * smooth_bump(distance / half_width_pct)
    return total


@lru_cache(maxsize=1)
def _flexion_fourier_coefficients() -> tuple[FloatArray, FloatArray]:
    """Cosine and sine coefficients of the flexion series: least-squares projection of a
    periodic shape-preserving (PCHIP) curve through :data:`FLEXION_KEY_POINTS`."""
    points = np.asarray(FLEXION_KEY_POINTS, dtype=float)
    phases = np.concatenate([points[:, 0] - 100.0, points[:, 0], points[:, 0] + 100.0])
    curve = PchipInterpolator(phases, np.tile(points[:, 1], 3))
    n_samples = 4096
    spectrum = np.fft.rfft(curve(np.arange(n_samples) * 100.0 / n_samples)) / n_samples
    k = FLEXION_HARMONICS + 1
    cosine = 2.0 * spectrum[:k].real
    cosine[0] /= 2.0
    sine = -2.0 * spectrum[:k].imag
    return cosine, sine


def _normalized_extreme(bumps: tuple[tuple[float, float, float], ...]) -> float:
    """Largest value of a bump sum over the stride (grid search refined by Brent's method)."""
    grid = np.linspace(0.0, 100.0, 20001)
    values = _bump_sum(grid, bumps)
    i = int(np.argmax(values))
    result = optimize.minimize_scalar(
        lambda p: -float(_bump_sum(np.array([p]), bumps)[0]),
        bounds=(grid[max(i - 1, 0)], grid[min(i + 1, grid.size - 1)]),
        method="bounded",
        options={"xatol": 1e-10},
    )
    return max(float(values[i]), -float(result.fun))


@lru_cache(maxsize=8)
def _load_peak_normalizers(timing: LoadTiming) -> tuple[float, float, float, float]:
    return (
        _normalized_extreme(timing.ap_anterior),
        _normalized_extreme(timing.ap_posterior),
        _normalized_extreme(timing.ie_external),
        _normalized_extreme(timing.ie_internal),
    )


def normative_flexion_deg(gait_phase_pct: npt.ArrayLike) -> FloatArray:
    """Normative knee flexion (deg) at a gait phase (%, heel strike at 0; periodic).

    Examples
    --------
    >>> round(float(normative_flexion_deg(40.0)))
    5
    """
    cosine, sine = _flexion_fourier_coefficients()
    angle = 2.0 * np.pi * _wrapped_phase_fraction(gait_phase_pct)
    k = np.arange(cosine.size)
    angles = np.multiply.outer(angle, k)
    return np.asarray(np.cos(angles) @ cosine + np.sin(angles) @ sine, dtype=float)


def normative_ap_force_pct_bw(
    gait_phase_pct: npt.ArrayLike, *, timing: str = DEFAULT_LOAD_TIMING
) -> FloatArray:
    """Normative AP force in %BW (positive anterior) at a gait phase (%), with the load
    ``timing`` (:data:`LOAD_TIMINGS`)."""
    bumps = load_timing(timing)
    anterior, posterior, _, _ = _load_peak_normalizers(bumps)
    anterior_shape = _bump_sum(gait_phase_pct, bumps.ap_anterior) / anterior
    posterior_shape = _bump_sum(gait_phase_pct, bumps.ap_posterior) / posterior
    # each shape peaks at exactly 1 and the two never overlap, so the extremes are the constants
    return AP_ANTERIOR_PEAK_PCT_BW * anterior_shape + AP_POSTERIOR_PEAK_PCT_BW * posterior_shape


def normative_ie_torque_pct_bw_m(
    gait_phase_pct: npt.ArrayLike, *, timing: str = DEFAULT_LOAD_TIMING
) -> FloatArray:
    """Normative IE torque in %BW*m (positive internal) at a gait phase (%), with the load
    ``timing`` (:data:`LOAD_TIMINGS`)."""
    bumps = load_timing(timing)
    _, _, external, internal = _load_peak_normalizers(bumps)
    external_shape = _bump_sum(gait_phase_pct, bumps.ie_external) / external
    internal_shape = _bump_sum(gait_phase_pct, bumps.ie_internal) / internal
    return IE_EXTERNAL_PEAK_PCT_BW_M * external_shape + IE_INTERNAL_PEAK_PCT_BW_M * internal_shape


def pct_bw_to_n(pct_bw: npt.ArrayLike, body_weight_kg: float) -> FloatArray:
    """Force in %BW to N."""
    return np.asarray(pct_bw, dtype=float) / 100.0 * body_weight_n(body_weight_kg)


def pct_bw_m_to_nmm(pct_bw_m: npt.ArrayLike, body_weight_kg: float) -> FloatArray:
    """Torque in %BW*m (OrthoLoad: N*m per N of body weight, times 100) to N*mm."""
    return np.asarray(pct_bw_m, dtype=float) / 100.0 * body_weight_n(body_weight_kg) * 1000.0


def normative_at_phase(
    gait_phase_pct: npt.ArrayLike,
    *,
    body_weight_kg: float = DEFAULT_BODY_WEIGHT_KG,
    load_timing: str = DEFAULT_LOAD_TIMING,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Normative ``(flexion_deg, ap_force_n, ie_torque_nmm)`` at gait phases (%), the loads with
    ``load_timing`` (:data:`LOAD_TIMINGS`).

    Examples
    --------
    >>> flexion, ap, ie = normative_at_phase([0.0, 90.0])
    >>> [round(float(v)) for v in ap]      # no AP load at heel strike and in swing
    [0, 0]
    """
    phase = np.asarray(gait_phase_pct, dtype=float)
    return (
        normative_flexion_deg(phase),
        pct_bw_to_n(normative_ap_force_pct_bw(phase, timing=load_timing), body_weight_kg),
        pct_bw_m_to_nmm(normative_ie_torque_pct_bw_m(phase, timing=load_timing), body_weight_kg),
    )


def normative_max_body_weight_kg(*, thesis_range: bool = False) -> float:
    """Heaviest body weight (kg) whose normative loads stay within the knee model's hard limit
    (AP +-800 N, IE +-25 000 N*mm: 175 kg), or with ``thesis_range`` within the thesis's
    operating range (+-400 N, +-12 500 N*mm: 87.5 kg, Sec. 3.7)."""
    ap_limit, ie_limit = (
        (AP_LOAD_LIMIT_N, IE_TORQUE_LIMIT_NMM)
        if thesis_range
        else (AP_LOAD_HARD_LIMIT_N, IE_TORQUE_HARD_LIMIT_NMM)
    )
    ap_per_kg = abs(AP_POSTERIOR_PEAK_PCT_BW) / 100.0 * GRAVITY_M_PER_S2
    ie_per_kg = IE_INTERNAL_PEAK_PCT_BW_M / 100.0 * GRAVITY_M_PER_S2 * 1000.0
    return min(ap_limit / ap_per_kg, ie_limit / ie_per_kg)


def _read_only(values: npt.ArrayLike, name: str) -> FloatArray:
    array = np.array(values, dtype=float)
    if array.ndim != 1:
        raise ValueError(f"{name} must be one-dimensional, got shape {array.shape}")
    array.setflags(write=False)
    return array


@dataclass(frozen=True)
class GaitProfile:
    """Time series that drive the knee model during gait (thesis Sec. 3.3.2, 3.5, 4.3).

    All arrays are one-dimensional, float64, read-only and of the same length.
    """

    time_s: FloatArray
    """Sample times in s, uniform and strictly increasing."""
    gait_phase_pct: FloatArray
    """Gait phase in % of the stride, 0 at heel strike, in [0, 100); NaN only where the stride
    is unknown (``stride_time_s is None``)."""
    flexion_deg: FloatArray
    """Knee flexion in deg, 0 = full extension."""
    ap_force_n: FloatArray
    """External AP force on the tibia in N, positive anterior."""
    ie_torque_nmm: FloatArray
    """External IE torque on the tibia in N*mm, positive internal."""
    rate_hz: float
    """Sample rate in Hz (> 0); ``time_s`` steps by ``1 / rate_hz``."""
    stride_time_s: float | None
    """Stride (gait cycle) duration in s (> 0), or None if unknown."""
    body_weight_kg: float | None
    """Body weight in kg (> 0) the loads were scaled with, or None if unknown."""
    source: str = field(default="")
    """Where the profile comes from, e.g. ``"normative"`` or a file name."""

    def __post_init__(self) -> None:
        for name in GAIT_COLUMNS:
            object.__setattr__(self, name, _read_only(getattr(self, name), name))
        n = self.time_s.size
        if n < 2:
            raise ValueError(f"a gait profile needs at least 2 samples, got {n}")
        for name in GAIT_COLUMNS:
            if getattr(self, name).size != n:
                raise ValueError(f"{name} has {getattr(self, name).size} samples, time_s has {n}")
        for name in ("time_s", "flexion_deg", "ap_force_n", "ie_torque_nmm"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise ValueError(f"{name} contains non-finite values")
        if not np.all(np.diff(self.time_s) > 0):
            raise ValueError("time_s must be strictly increasing")
        if not (np.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ValueError(f"rate_hz must be positive, got {self.rate_hz}")
        step = np.diff(self.time_s)
        if not np.allclose(step, 1.0 / self.rate_hz, rtol=1e-6, atol=1e-9):
            raise ValueError("time_s must be a uniform grid with step 1 / rate_hz")
        if self.stride_time_s is not None and not (
            np.isfinite(self.stride_time_s) and self.stride_time_s > 0
        ):
            raise ValueError(f"stride_time_s must be positive or None, got {self.stride_time_s}")
        if self.body_weight_kg is not None and not (
            np.isfinite(self.body_weight_kg) and self.body_weight_kg > 0
        ):
            raise ValueError(f"body_weight_kg must be positive or None, got {self.body_weight_kg}")
        phase = self.gait_phase_pct
        if self.stride_time_s is None:
            if not (np.all(np.isnan(phase)) or np.all(np.isfinite(phase))):
                raise ValueError("gait_phase_pct must be all NaN or all finite")
        elif not np.all(np.isfinite(phase)):
            raise ValueError("gait_phase_pct must be finite when stride_time_s is known")
        finite = phase[np.isfinite(phase)]
        if np.any((finite < 0) | (finite >= 100)):
            raise ValueError("gait_phase_pct must lie in [0, 100)")

    @property
    def n_samples(self) -> int:
        """Number of samples."""
        return int(self.time_s.size)

    def to_dataframe(self) -> pd.DataFrame:
        """The profile as a DataFrame with the columns of :data:`GAIT_COLUMNS`."""
        return pd.DataFrame({name: np.array(getattr(self, name)) for name in GAIT_COLUMNS})

    def write_csv(self, path_or_buffer: str | os.PathLike[str] | IO[str]) -> None:
        """Write the profile as CSV (columns :data:`GAIT_COLUMNS`; unknown phase left empty)."""
        self.to_dataframe().to_csv(path_or_buffer, index=False, float_format="%.10g")

    def stride_indices(self) -> npt.NDArray[np.intp]:
        """Sample indices where a stride starts (heel strike): where the phase wraps to 0, and
        sample 0 if the profile starts exactly at heel strike.

        Examples
        --------
        >>> normative_gait(duration_s=3.0, rate_hz=100.0, stride_time_s=1.0).stride_indices()
        array([  0, 100, 200, 300])
        """
        phase = self.gait_phase_pct
        if not np.all(np.isfinite(phase)):
            raise ValueError("the gait phase is unknown (no stride time); strides cannot be found")
        starts = np.flatnonzero(np.diff(phase) < 0) + 1
        if phase[0] == 0.0:
            starts = np.concatenate([[0], starts])
        return starts.astype(np.intp)

    def cycle_index(self) -> npt.NDArray[np.intp]:
        """Stride number of every sample (0 for the first, possibly partial, stride)."""
        phase = self.gait_phase_pct
        if not np.all(np.isfinite(phase)):
            raise ValueError("the gait phase is unknown (no stride time); strides cannot be found")
        wraps = np.concatenate([[0], (np.diff(phase) < 0).astype(np.intp)])
        return np.cumsum(wraps).astype(np.intp)

    def check_operating_range(self) -> None:
        """Raise :class:`OperatingRangeError` if any sample is outside what the knee model runs:
        flexion 0-90 deg, loads within the hard limit (AP +-800 N, IE +-25 000 N*mm;
        :func:`kneebrace.plant.check_operating_range`). Loads beyond the measured range inside
        it are extrapolated and counted, not refused.

        The normative loads scale linearly with body weight; the message names the heaviest body
        weight at which this profile's loads would fit.
        """
        checks = (
            ("flexion_deg", self.flexion_deg, FLEXION_MIN_DEG, FLEXION_MAX_DEG, "deg"),
            ("ap_force_n", self.ap_force_n, -AP_LOAD_HARD_LIMIT_N, AP_LOAD_HARD_LIMIT_N, "N"),
            (
                "ie_torque_nmm",
                self.ie_torque_nmm,
                -IE_TORQUE_HARD_LIMIT_NMM,
                IE_TORQUE_HARD_LIMIT_NMM,
                "N*mm",
            ),
        )
        messages = []
        for name, values, low, high, unit in checks:
            bad = (values < low) | (values > high)
            if not np.any(bad):
                continue
            i = int(np.argmax(np.abs(values) * bad))
            message = (
                f"{name} = {values[i]:.6g} {unit} at t = {self.time_s[i]:.6g} s is outside "
                f"[{low:g}, {high:g}] {unit}"
            )
            if name != "flexion_deg" and self.body_weight_kg is not None:
                limit = high if values[i] > 0 else -low
                fit_kg = self.body_weight_kg * limit / abs(float(values[i]))
                message += f" (loads scale with body weight: they fit up to {fit_kg:.1f} kg)"
            messages.append(message)
        if messages:
            raise OperatingRangeError(
                f"gait profile {self.source!r} leaves the knee model's hard limit (twice the "
                "thesis's operating range; beyond it the extrapolated knee stops being "
                "meaningful): " + "; ".join(messages)
            )


@dataclass(frozen=True)
class NormativeGaitSpec:
    """Options of :func:`normative_gait`, validated on construction."""

    body_weight_kg: float = DEFAULT_BODY_WEIGHT_KG
    """Body weight in kg, in the range of :data:`kneebrace.settings.BODY_WEIGHT`; loads scale
    linearly with it."""
    duration_s: float = 12.0
    """Duration in s, (0, 3600]; the last sample is at ``duration_s`` (Sec. 4.3 uses 12 s)."""
    rate_hz: float = 1000.0
    """Sample rate in Hz, [10, 100 000]."""
    stride_time_s: float = 1.1
    """Stride duration in s, [0.5, 3.0] (about 1.1 s at natural speed)."""

    def __post_init__(self) -> None:
        BODY_WEIGHT.check("body_weight_kg", self.body_weight_kg)
        ranges = {
            "duration_s": (0.0, 3600.0, False),
            "rate_hz": (10.0, 100_000.0, True),
            "stride_time_s": (0.5, 3.0, True),
        }
        for name, (low, high, low_inclusive) in ranges.items():
            value = getattr(self, name)
            ok = (
                np.isfinite(value)
                and value <= high
                and (value >= low if low_inclusive else value > low)
            )
            if not ok:
                bracket = "[" if low_inclusive else "("
                raise ValueError(f"{name} = {value!r} is outside {bracket}{low:g}, {high:g}]")
        if int(np.floor(self.duration_s * self.rate_hz + 1e-9)) < 1:
            raise ValueError("duration_s * rate_hz must give at least 2 samples")


def normative_gait(
    *,
    body_weight_kg: float = DEFAULT_BODY_WEIGHT_KG,
    duration_s: float = 12.0,
    rate_hz: float = 1000.0,
    stride_time_s: float = 1.1,
) -> GaitProfile:
    """The default normative gait profile (synthesized; see module docstring and docs/gait.md).

    Parameters
    ----------
    body_weight_kg:
        Body weight in kg; AP force and IE torque are scaled linearly with it (thesis Sec. 4.3
        scales OrthoLoad's %BW to 87.5 kg).
    duration_s:
        Duration in s; samples at ``0, 1/rate_hz, ..., duration_s``.
    rate_hz:
        Sample rate in Hz.
    stride_time_s:
        Stride duration in s; heel strike at ``t = 0, stride_time_s, ...``.

    Returns
    -------
    GaitProfile
        Periodic, C-infinity signals; ``source == "normative"``.

    Examples
    --------
    >>> gait = normative_gait()
    >>> round(float(gait.ap_force_n.min())), round(float(gait.ie_torque_nmm.max()))
    (-400, 10197)
    """
    spec = NormativeGaitSpec(
        body_weight_kg=body_weight_kg,
        duration_s=duration_s,
        rate_hz=rate_hz,
        stride_time_s=stride_time_s,
    )
    n = int(np.floor(spec.duration_s * spec.rate_hz + 1e-9)) + 1
    k = np.arange(n, dtype=float)
    cycles = k / (spec.stride_time_s * spec.rate_hz)
    fraction = np.clip(cycles - np.floor(cycles + 1e-9), 0.0, None)
    phase_pct = fraction * 100.0
    flexion, ap, ie = normative_at_phase(phase_pct, body_weight_kg=spec.body_weight_kg)
    return GaitProfile(
        time_s=k / spec.rate_hz,
        gait_phase_pct=phase_pct,
        flexion_deg=flexion,
        ap_force_n=ap,
        ie_torque_nmm=ie,
        rate_hz=float(spec.rate_hz),
        stride_time_s=float(spec.stride_time_s),
        body_weight_kg=float(spec.body_weight_kg),
        source="normative",
    )


# --- the walking pattern a closed loop repeats ----------------------------------------------

#: Name of the normative walking pattern, as shown to users.
NORMATIVE_GAIT_NAME: Final = "normative level walking"
#: Control rate of the simulated brace, Hz (thesis Sec. 4.2: the loop runs at 1 kHz).
CONTROL_RATE_HZ: Final = 1000.0
#: Duration one stride of a gait file may have, s.
STRIDE_RANGE_S: Final = (0.5, 3.0)


@dataclass(frozen=True)
class GaitCycle:
    """Whole strides at the control rate that a closed loop plays again and again.

    Every interface runs the same sample stream: sample ``k`` of a run is sample
    ``k % n_samples`` of the cycle (:meth:`profile` for a batch run, :meth:`sample_index` for the
    live dashboard). The normative gait is one stride; a measured file keeps its complete
    strides, heel strike to heel strike (``kneebrace.gait_import.read_gait_file``).

    Attributes
    ----------
    name:
        Shown to people: :data:`NORMATIVE_GAIT_NAME` or the file name.
    rate_hz:
        Sample rate, Hz (> 0).
    flexion_deg, ap_force_n, ie_torque_nmm:
        One value per sample (deg, N positive anterior, N*mm positive internal), read-only.
    stride_starts:
        Sample indices where strides start, first 0, increasing (heel strikes).
    body_weight_kg:
        Body weight the loads were scaled with, kg, or None if the loads were given in N.
    details:
        How the cycle was made (file type, knee side, where the loads come from), for people.
    """

    name: str
    rate_hz: float
    flexion_deg: FloatArray
    ap_force_n: FloatArray
    ie_torque_nmm: FloatArray
    stride_starts: tuple[int, ...] = (0,)
    body_weight_kg: float | None = None
    details: str = ""

    def __post_init__(self) -> None:
        for name in ("flexion_deg", "ap_force_n", "ie_torque_nmm"):
            object.__setattr__(self, name, _read_only(getattr(self, name), name))
        n = self.flexion_deg.size
        if not (self.ap_force_n.size == self.ie_torque_nmm.size == n >= 2):
            raise ValueError("flexion_deg, ap_force_n and ie_torque_nmm need one length >= 2")
        for name in ("flexion_deg", "ap_force_n", "ie_torque_nmm"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise ValueError(f"{name} contains non-finite values")
        if not (np.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ValueError(f"rate_hz must be positive, got {self.rate_hz}")
        starts = tuple(int(i) for i in self.stride_starts)
        if (
            not starts
            or starts[0] != 0
            or any(b <= a for a, b in zip(starts, starts[1:], strict=False))
        ):
            raise ValueError(f"stride_starts must start at 0 and increase, got {starts}")
        if starts[-1] >= n:
            raise ValueError(f"stride_starts {starts} run past the {n} samples")
        object.__setattr__(self, "stride_starts", starts)

    @property
    def n_samples(self) -> int:
        """Samples before the pattern repeats."""
        return int(self.flexion_deg.size)

    @property
    def n_strides(self) -> int:
        return len(self.stride_starts)

    @property
    def stride_samples(self) -> int:
        """Mean stride in samples: the ILC iteration length (thesis Sec. 4.4.2)."""
        return max(2, int(round(self.n_samples / self.n_strides)))

    @property
    def stride_time_s(self) -> float:
        """Mean stride duration, s."""
        return self.n_samples / self.n_strides / self.rate_hz

    def stride_of_sample(self) -> npt.NDArray[np.intp]:
        """Stride number (0 .. n_strides - 1) of every sample of the cycle."""
        marks = np.zeros(self.n_samples, dtype=np.intp)
        marks[list(self.stride_starts[1:])] = 1
        return np.cumsum(marks).astype(np.intp)

    def sample_index(self, start: int, count: int) -> npt.NDArray[np.intp]:
        """Cycle indices of run samples ``start .. start + count - 1``."""
        return (np.arange(start, start + count, dtype=np.int64) % self.n_samples).astype(np.intp)

    def stride_index(self, start: int, count: int) -> npt.NDArray[np.int64]:
        """Stride number since the start of the run of samples ``start .. start + count - 1``."""
        k = np.arange(start, start + count, dtype=np.int64)
        within = self.stride_of_sample()[k % self.n_samples]
        return (k // self.n_samples) * self.n_strides + within

    def profile(self, duration_s: float) -> GaitProfile:
        """A batch run's gait: the cycle repeated over ``duration_s`` (samples at ``0, dt, ...,
        duration_s``), bit for bit the samples the live dashboard plays."""
        if not (np.isfinite(duration_s) and duration_s > 0):
            raise ValueError(f"duration_s must be positive, got {duration_s!r}")
        n = int(np.floor(duration_s * self.rate_hz + 1e-9)) + 1
        at = self.sample_index(0, n)
        starts = np.asarray(self.stride_starts + (self.n_samples,), dtype=float)
        stride = self.stride_of_sample()[at]
        within = at - starts[stride]
        length = np.diff(starts)[stride]
        phase = 100.0 * within / length
        return GaitProfile(
            time_s=np.arange(n) / self.rate_hz,
            gait_phase_pct=phase,
            flexion_deg=self.flexion_deg[at],
            ap_force_n=self.ap_force_n[at],
            ie_torque_nmm=self.ie_torque_nmm[at],
            rate_hz=self.rate_hz,
            stride_time_s=self.stride_time_s,
            body_weight_kg=self.body_weight_kg,
            source=self.name,
        )


@lru_cache(maxsize=32)
def normative_cycle(
    body_weight_kg: float = DEFAULT_BODY_WEIGHT_KG,
    *,
    rate_hz: float = CONTROL_RATE_HZ,
    stride_time_s: float = 1.1,
    load_timing: str = DEFAULT_LOAD_TIMING,
) -> GaitCycle:
    """One stride of the normative gait (:func:`normative_gait`) at ``body_weight_kg`` (kg), the
    loads with ``load_timing`` (:data:`LOAD_TIMINGS`).

    >>> cycle = normative_cycle()
    >>> cycle.n_samples, cycle.stride_samples
    (1100, 1100)
    """
    spec = NormativeGaitSpec(
        body_weight_kg=body_weight_kg, rate_hz=rate_hz, stride_time_s=stride_time_s
    )
    n = int(round(spec.stride_time_s * spec.rate_hz))
    phase_pct = 100.0 * np.arange(n) / n
    flexion, ap, ie = normative_at_phase(
        phase_pct, body_weight_kg=spec.body_weight_kg, load_timing=load_timing
    )
    timing = load_timing_suffix(load_timing)
    return GaitCycle(
        name=NORMATIVE_GAIT_NAME + timing,
        rate_hz=float(spec.rate_hz),
        flexion_deg=flexion,
        ap_force_n=ap,
        ie_torque_nmm=ie,
        body_weight_kg=float(spec.body_weight_kg),
        details="synthesized from published gait data (docs/gait.md), loads scale with body "
        "weight" + ("" if not timing else f"; {LOAD_TIMINGS[load_timing].description}"),
    )


def load_timing_suffix(name: str) -> str:
    """What a gait's name says about a load timing other than the default (``""`` for it)."""
    load_timing(name)
    return "" if name == DEFAULT_LOAD_TIMING else f" ({name.replace('_', ' ')} loads)"
