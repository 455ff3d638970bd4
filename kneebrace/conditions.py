"""Run conditions beyond the nominal run: stride variability, sensor noise, load timing and a
controller whose model differs from the knee (issue 11; not in the thesis, which ran one gait,
perfect sensors and a controller built on the very model it controlled).

A :class:`RunConditions` says how one batch run departs from the nominal one; every field
defaults to "no departure", and ``RunConditions()`` is the nominal run bit for bit. What each
condition does:

* **stride variability** ``v``: stride ``k`` lasts ``T (1 + u_k)``, ``u_k`` uniform in
  ``[-v, v]`` (drawn from the seed); each stride is the patient's stride resampled to that length
  (the loads and flexion keep their shape over the stride). The controller is not told: the
  thesis controller keeps its ILC period at the mean stride.
* **sensor noise**: independent Gaussian noise with the given standard deviations on the
  measured AP (mm), IE (deg) and flexion (deg). The controller and the safety supervisor read the
  measured values; the knee bends at the true flexion (:class:`kneebrace.loop.SensorReadings`).
  The noise of sample ``k`` depends only on the seed and ``k``, so a run is the same however it
  is stepped.
* **load timing**: which normative load pattern the patient walks with
  (:data:`kneebrace.gait.LOAD_TIMINGS`; only for the normative gait, a measured gait file has its
  own timing).
* **model mismatch**: the controller's own model of the knee and brace differs from the knee it
  controls: the built-in cadaver knees fitted the other way (the ``"ratio"`` fit closest to the
  thesis instead of the calibrated one, ``kneebrace.laxity.default_knee_models``) and the brace
  geometry before calibration (:class:`kneebrace.geometry.BraceGeometry`'s defaults). The
  thesis controller's inverse plant is identified on that model.

>>> RunConditions(stride_variability=0.1, noise_ap_mm=0.2).describe()
'stride time +-10 %, noise 0.2 mm AP'
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any, Final

import numpy as np
import numpy.typing as npt

from kneebrace.gait import (
    DEFAULT_LOAD_TIMING,
    LOAD_TIMINGS,
    GaitCycle,
    GaitProfile,
    load_timing,
    normative_cycle,
)
from kneebrace.geometry import BraceGeometry
from kneebrace.laxity import default_knee_models
from kneebrace.loop import Sensor, SensorReadings
from kneebrace.model import build_plant
from kneebrace.patient import LAXITY_SLOTS, Patient
from kneebrace.plant import KneeBracePlant

__all__ = [
    "MAX_NOISE",
    "MAX_STRIDE_VARIABILITY",
    "RunConditions",
    "mismatched_controller_model",
    "noise_sensor",
    "varied_profile",
]

#: Largest stride variability (fraction of the stride time) a run accepts.
MAX_STRIDE_VARIABILITY: Final = 0.3
#: Largest noise standard deviation per channel (mm for AP, deg for IE and flexion).
MAX_NOISE: Final = {"noise_ap_mm": 5.0, "noise_ie_deg": 5.0, "noise_flexion_deg": 5.0}
#: Samples per block of pre-drawn noise (the noise of sample k comes from block k // size).
_NOISE_BLOCK: Final = 4096


def _condition(default: Any, flag: str, doc: str) -> Any:
    return field(default=default, metadata={"cli_flag": flag, "doc": doc})


@dataclass(frozen=True)
class RunConditions:
    """How a run departs from the nominal one (see the module docstring); validated."""

    stride_variability: float = _condition(
        0.0,
        "--stride-variability",
        "each stride's duration varies uniformly within +- this fraction of the stride, "
        f"0-{MAX_STRIDE_VARIABILITY:g} (0.1 = +-10 %)",
    )
    noise_ap_mm: float = _condition(
        0.0, "--noise-ap-mm", "standard deviation of the AP sensor noise, mm (Gaussian)"
    )
    noise_ie_deg: float = _condition(
        0.0, "--noise-ie-deg", "standard deviation of the IE sensor noise, deg (Gaussian)"
    )
    noise_flexion_deg: float = _condition(
        0.0,
        "--noise-flexion-deg",
        "standard deviation of the flexion sensor noise, deg (Gaussian; the controller and the "
        "supervisor read it, the knee bends at the true flexion)",
    )
    seed: int = _condition(0, "--seed", "seed of the stride times and the sensor noise")
    model_mismatch: bool = _condition(
        False,
        "--model-mismatch",
        "the controller's model is the cadaver knees' other fit ('ratio') with the uncalibrated "
        "brace geometry (built-in knees only)",
    )
    load_timing: str = _condition(
        DEFAULT_LOAD_TIMING,
        "--load-timing",
        "normative load timing: "
        + "; ".join(f"{t.name}: {t.description}" for t in LOAD_TIMINGS.values()),
    )

    def __post_init__(self) -> None:
        v = self.stride_variability
        if not (isinstance(v, int | float) and 0.0 <= v <= MAX_STRIDE_VARIABILITY):
            raise ValueError(
                f"stride_variability = {v!r} is outside [0, {MAX_STRIDE_VARIABILITY:g}]"
            )
        for name, high in MAX_NOISE.items():
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and 0 <= value <= high):
                raise ValueError(f"{name} = {value!r} is outside [0, {high:g}]")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {self.seed!r}")
        if not isinstance(self.model_mismatch, bool):
            raise ValueError(f"model_mismatch must be true or false, got {self.model_mismatch!r}")
        load_timing(self.load_timing)

    @property
    def noisy(self) -> bool:
        return any(getattr(self, name) > 0 for name in MAX_NOISE)

    @staticmethod
    def options() -> list[tuple[str, str, Any, str]]:
        """``(field, cli_flag, default, doc)`` of every condition (the CLI's flags)."""
        return [
            (f.name, f.metadata["cli_flag"], f.default, f.metadata["doc"])
            for f in dataclasses.fields(RunConditions)
        ]

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> RunConditions:
        unknown = sorted(set(values) - {f.name for f in dataclasses.fields(cls)})
        if unknown:
            raise ValueError(f"unknown condition(s): {', '.join(unknown)}")
        return cls(**values)

    def describe(self) -> str:
        """The departures in words (``"nominal"`` for none)."""
        parts = []
        if self.stride_variability:
            parts.append(f"stride time +-{100 * self.stride_variability:g} %")
        noise = [
            f"{value:g} {unit} {what}"
            for value, unit, what in (
                (self.noise_ap_mm, "mm", "AP"),
                (self.noise_ie_deg, "deg", "IE"),
                (self.noise_flexion_deg, "deg", "flexion"),
            )
            if value
        ]
        if noise:
            parts.append("noise " + ", ".join(noise))
        if self.model_mismatch:
            parts.append("model mismatch")
        if self.load_timing != DEFAULT_LOAD_TIMING:
            parts.append(self.load_timing.replace("_", " ") + " loads")
        return ", ".join(parts) or "nominal"

    # -- what a run is made of ----------------------------------------------------------------
    def gait_cycle(self, patient: Patient, rate_hz: float) -> GaitCycle:
        """The patient's gait cycle with this load timing.

        Raises
        ------
        ValueError
            A load timing other than the default for a patient with a measured gait file.
        """
        if self.load_timing == DEFAULT_LOAD_TIMING:
            return patient.gait_cycle(rate_hz)
        if patient.gait is not None:
            raise ValueError(
                "--load-timing applies to the normative gait only; this patient walks with the "
                f"measured gait {patient.gait.file_name!r}"
            )
        return normative_cycle(
            patient.body_weight_kg, rate_hz=rate_hz, load_timing=self.load_timing
        )

    def profile(self, cycle: GaitCycle, duration_s: float) -> GaitProfile:
        """The run's gait over ``duration_s``: ``cycle.profile`` without stride variability,
        else :func:`varied_profile`."""
        if not self.stride_variability:
            return cycle.profile(duration_s)
        return varied_profile(cycle, duration_s, self.stride_variability, seed=self.seed)

    def sensor(self) -> Sensor | None:
        """The sensor model of these conditions (None: the true pose, exactly)."""
        if not self.noisy:
            return None
        return noise_sensor(
            ap_mm=self.noise_ap_mm,
            ie_deg=self.noise_ie_deg,
            flexion_deg=self.noise_flexion_deg,
            seed=self.seed,
        )


def varied_profile(
    cycle: GaitCycle, duration_s: float, variability: float, *, seed: int = 0
) -> GaitProfile:
    """``duration_s`` of the cycle's strides, each resampled to a duration drawn uniformly
    within +- ``variability`` of its own (see the module docstring).

    Stride ``k`` of the run is stride ``k % n_strides`` of the cycle; sample ``i`` of a stride of
    ``m`` samples takes the source stride at phase ``i / m`` (linear interpolation, periodic into
    the next stride's first sample).
    """
    if not (np.isfinite(duration_s) and duration_s > 0):
        raise ValueError(f"duration_s must be positive, got {duration_s!r}")
    n = int(np.floor(duration_s * cycle.rate_hz + 1e-9)) + 1
    rng = np.random.default_rng([seed, 1])
    starts = (*cycle.stride_starts, cycle.n_samples)
    signals = (cycle.flexion_deg, cycle.ap_force_n, cycle.ie_torque_nmm)
    pieces: list[list[npt.NDArray[np.float64]]] = [[], [], [], []]
    total = 0
    k = 0
    while total < n:
        s = k % cycle.n_strides
        first, end = starts[s], starts[s + 1]
        length = end - first
        m = max(2, int(round(length * (1.0 + rng.uniform(-variability, variability)))))
        source = np.arange(length + 1)
        at = np.arange(m) * length / m
        for i, signal in enumerate(signals):
            values = signal[(first + source) % cycle.n_samples]
            pieces[i].append(np.interp(at, source, values))
        pieces[3].append(100.0 * np.arange(m) / m)
        total += m
        k += 1
    flexion, ap, ie, phase = (np.concatenate(p)[:n] for p in pieces)
    return GaitProfile(
        time_s=np.arange(n) / cycle.rate_hz,
        gait_phase_pct=phase,
        flexion_deg=flexion,
        ap_force_n=ap,
        ie_torque_nmm=ie,
        rate_hz=cycle.rate_hz,
        stride_time_s=cycle.stride_time_s,
        body_weight_kg=cycle.body_weight_kg,
        source=f"{cycle.name}, stride time +-{100 * variability:g} % (seed {seed})",
    )


@lru_cache(maxsize=64)
def _noise_block(seed: int, block: int, sd: tuple[float, float, float]) -> npt.NDArray[np.float64]:
    rng = np.random.default_rng([seed, 2, block])
    values = rng.standard_normal((3, _NOISE_BLOCK)) * np.asarray(sd)[:, None]
    values.setflags(write=False)
    return values


def noise_sensor(
    *, ap_mm: float = 0.0, ie_deg: float = 0.0, flexion_deg: float = 0.0, seed: int = 0
) -> Sensor:
    """A :data:`kneebrace.loop.Sensor` adding independent Gaussian noise of these standard
    deviations to the measured AP (mm), IE (deg) and flexion (deg); sample ``k``'s noise depends
    only on ``seed`` and ``k``."""
    sd = (float(ap_mm), float(ie_deg), float(flexion_deg))

    def sensor(first: int, n: int) -> SensorReadings:
        k = np.arange(first, first + n)
        out = np.empty((3, n))
        for block in np.unique(k // _NOISE_BLOCK):
            inside = k // _NOISE_BLOCK == block
            out[:, inside] = _noise_block(seed, int(block), sd)[:, k[inside] % _NOISE_BLOCK]
        return SensorReadings(ap_offset_mm=out[0], ie_offset_deg=out[1], flexion_offset_deg=out[2])

    return sensor


def mismatched_controller_model(patient: Patient) -> tuple[KneeBracePlant, BraceGeometry]:
    """The controller's model under model mismatch: the cadaver knees' ``"ratio"`` fit and the
    uncalibrated brace on the patient's side (see the module docstring).

    Raises
    ------
    ValueError
        For a patient with uploaded laxity data: the other fit is defined for the built-in
        cadaver knees only.
    """
    if any(getattr(patient, slot) is not None for slot, *_ in LAXITY_SLOTS):
        raise ValueError(
            "model mismatch is defined for the built-in cadaver knees; this patient has "
            "uploaded laxity data"
        )
    knees = default_knee_models(deficient_fit="ratio")
    geometry = dataclasses.replace(BraceGeometry(), knee_side=patient.knee_side)
    return build_plant(intact=knees["intact"], deficient=knees["deficient"], geometry=geometry), (
        geometry
    )
