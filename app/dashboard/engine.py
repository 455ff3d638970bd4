"""The one adapter between the dashboard and the science package.

The dashboard talks to a :class:`LiveStepper` (a Protocol): advance the closed loop by ``n``
samples at the control rate, change the clinician's settings between samples, forget the learned
ILC signal, draw the PAMs. :func:`build_stepper` builds one from :mod:`kneebrace` parts.

Which :mod:`kneebrace` parts exist is decided here and nowhere else. The plant is always
:class:`kneebrace.plant.KneeBracePlant` (thesis Ch. 3). Laxity (``kneebrace.laxity``), data
checks (``kneebrace.datasets``) and brace geometry (``kneebrace.geometry``) are the real
modules; the gait cycle and the batch controller (Eq. 4.1-4.5, Appendix E) still come from
:mod:`app.dashboard.reduced`. Swapping in a real module is a change to
:func:`_knee_models`, :func:`_gait` or :class:`ClosedLoopStepper` only.
"""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import numpy.typing as npt
import pandas as pd

from app.dashboard import reduced
from kneebrace.conventions import DEFAULT_BODY_WEIGHT_KG, PAM_MAX_FORCE_N
from kneebrace.datasets import LaxityData, load_default_laxity
from kneebrace.geometry import BraceGeometry, as_brace_model, pam_endpoints_mm, tibia_pose
from kneebrace.laxity import KneeLaxityModel, default_knee_models
from kneebrace.plant import KneeBracePlant, LaxityModel

Array = npt.NDArray[np.float64]

#: Control rate of the simulated brace, Hz (one plant + controller step per sample).
CONTROL_RATE_HZ = 1000.0


@dataclass(frozen=True)
class ControlSettings:
    """What the clinician can change while the loop runs (each takes effect at the next sample).

    Attributes
    ----------
    priority_r:
        AP-IE prioritization weight r of the saturation handler (Sec. 4.5.1), 0 (IE) to 1 (AP).
    gamma_ap:
        AP learning gain of the Arimoto ILC (Eq. 4.3), N/mm, 0 to 10 (thesis default 4.0).
    gamma_ie:
        IE learning gain, N/deg, 0 to 10 (thesis default 1.0, oscillatory above 2; Sec. 5.2).
    slew_rate_n_per_s:
        PAM slew-rate limit (Sec. 3.4.1, 5.5), N/s, 80 to 5120 (1-64 N_max/s).
    f_max_n:
        Maximum PAM force, N, 1 to 80 (the PAM's rating, Sec. 2.6.1).
    inverse_plant:
        Use the inverse-plant feedforward (Sec. 4.4.1) under the ILC.
    body_weight_kg:
        Patient body weight scaling the gait loads (Sec. 4.3), kg, 30 to 200.
    """

    priority_r: float = 1.0
    gamma_ap: float = 4.0
    gamma_ie: float = 1.0
    slew_rate_n_per_s: float = 16.0 * PAM_MAX_FORCE_N
    f_max_n: float = PAM_MAX_FORCE_N
    inverse_plant: bool = True
    body_weight_kg: float = DEFAULT_BODY_WEIGHT_KG

    def __post_init__(self) -> None:
        for name, (low, high) in SETTING_RANGES.items():
            value = getattr(self, name)
            if not (np.isfinite(value) and low <= value <= high):
                raise ValueError(f"{name} = {value!r} outside [{low}, {high}]")
        if not isinstance(self.inverse_plant, bool):
            raise ValueError("inverse_plant must be a bool")


#: Valid range of every numeric :class:`ControlSettings` field (unit as in its docstring).
SETTING_RANGES: dict[str, tuple[float, float]] = {
    "priority_r": (0.0, 1.0),
    "gamma_ap": (0.0, 10.0),
    "gamma_ie": (0.0, 10.0),
    "slew_rate_n_per_s": (80.0, 5120.0),
    "f_max_n": (1.0, PAM_MAX_FORCE_N),
    "body_weight_kg": (30.0, 200.0),
}


@dataclass(frozen=True)
class StepBatch:
    """Consecutive samples of the closed loop (arrays of one length; units in the names)."""

    time_s: Array
    cycle: npt.NDArray[np.int64]
    flexion_deg: Array
    ap_force_n: Array
    ie_torque_nmm: Array
    intact_ap_mm: Array
    intact_ie_deg: Array
    deficient_ap_mm: Array
    deficient_ie_deg: Array
    braced_ap_mm: Array
    braced_ie_deg: Array
    f_medial_n: Array
    f_lateral_n: Array

    def __len__(self) -> int:
        return int(self.time_s.shape[0])


class LiveStepper(Protocol):
    """A closed loop (plant + controller) that advances sample by sample."""

    sample_rate_hz: float
    cycle_samples: int

    def step(self, n_samples: int) -> StepBatch: ...

    def configure(self, settings: ControlSettings) -> None: ...

    def reset_learning(self) -> None: ...

    def reset(self) -> None: ...

    def pam_endpoints_mm(
        self, flexion_deg: float, ap_displacement_mm: float, ie_rotation_deg: float
    ) -> tuple[Array, Array]: ...

    def tibia_pose(
        self, flexion_deg: float, ap_displacement_mm: float, ie_rotation_deg: float
    ) -> tuple[Array, Array]: ...


def _knee_models(
    deficient_ap: pd.DataFrame | None, deficient_ie: pd.DataFrame | None
) -> tuple[LaxityModel, LaxityModel]:
    """Cadaver C926B_R knees (``kneebrace.laxity``); an uploaded deficient AP or IE table is
    refitted against the intact knee (Sec. 3.3.5-3.3.6)."""
    models = default_knee_models()
    if deficient_ap is None and deficient_ie is None:
        return models["intact"], models["deficient"]
    default = load_default_laxity("deficient")
    data = LaxityData(
        name="uploaded",
        ap=deficient_ap if deficient_ap is not None else default.ap,
        ie=deficient_ie if deficient_ie is not None else default.ie,
    )
    return models["intact"], KneeLaxityModel.fit(data, reference=models["intact"])


def _gait(body_weight_kg: float, gait: reduced.GaitCycle | None) -> reduced.GaitCycle:
    return gait if gait is not None else reduced.normative_gait_cycle(body_weight_kg=body_weight_kg)


class ClosedLoopStepper:
    """Plant (thesis Ch. 3) + thesis controller (Ch. 4) stepped in batches at 1 kHz.

    Each call to :meth:`step` solves the batch's samples in one vectorized plant call. The
    inverse-plant feedback term (Eq. 4.1-4.2) uses the braced state at the end of the previous
    batch (a delay of at most one batch, ~33 ms at 1x), because the static plant would otherwise
    be an algebraic loop; the ILC memory is updated per sample (Eq. 4.3).
    """

    sample_rate_hz = CONTROL_RATE_HZ

    def __init__(
        self,
        settings: ControlSettings,
        *,
        deficient_ap: pd.DataFrame | None = None,
        deficient_ie: pd.DataFrame | None = None,
        gait: reduced.GaitCycle | None = None,
    ) -> None:
        intact, deficient = _knee_models(deficient_ap, deficient_ie)
        self.geometry = BraceGeometry(knee_side="left")  # the thesis models a left knee
        self.plant = KneeBracePlant(
            intact=intact,
            deficient=deficient,
            # GeometricBrace's frozen derivative fields vs the plant Protocol's plain attributes
            brace=as_brace_model(self.geometry),  # type: ignore[arg-type]
        )
        self._custom_gait = gait
        self.settings = settings
        self.gait = _gait(settings.body_weight_kg, gait)
        self.cycle_samples = int(round(self.gait.duration_s * self.sample_rate_hz))
        self.controller = reduced.ThesisControllerLite(cycle_samples=self.cycle_samples)
        self.reset()

    def configure(self, settings: ControlSettings) -> None:
        if settings.body_weight_kg != self.settings.body_weight_kg and self._custom_gait is None:
            self.gait = _gait(settings.body_weight_kg, None)
        self.settings = settings

    def reset_learning(self) -> None:
        self.controller.reset_learning()

    def reset(self) -> None:
        self.sample_index = 0
        self.controller.reset()
        self._last_braced = (0.0, 0.0)

    def _loads(self, index: npt.NDArray[np.int64]) -> tuple[Array, Array, Array]:
        t = (index % self.cycle_samples) / self.sample_rate_hz
        return self.gait.sample(t)

    def step(self, n_samples: int) -> StepBatch:
        if n_samples < 1:
            raise ValueError("n_samples must be >= 1")
        index = self.sample_index + np.arange(n_samples, dtype=np.int64)
        flexion, ap_force, ie_torque = self._loads(index)
        intact_ap = self.plant.intact.ap_displacement_mm(ap_force, flexion)
        intact_ie = self.plant.intact.ie_rotation_deg(ie_torque, flexion)
        phase = index % self.cycle_samples
        f_medial, f_lateral = self.controller.command(
            phase,
            flexion,
            intact_ap,
            intact_ie,
            self._last_braced,
            self.settings,
            dt_s=1.0 / self.sample_rate_hz,
        )
        state = self.plant.solve(flexion, ap_force, ie_torque, f_medial, f_lateral)
        self.controller.learn(
            phase,
            state.intact_ap_mm,
            state.braced_ap_mm,
            state.intact_ie_deg,
            state.braced_ie_deg,
            self.settings,
        )
        self._last_braced = (float(state.braced_ap_mm[-1]), float(state.braced_ie_deg[-1]))
        self.sample_index += n_samples
        return StepBatch(
            time_s=index / self.sample_rate_hz,
            cycle=index // self.cycle_samples,
            flexion_deg=flexion,
            ap_force_n=ap_force,
            ie_torque_nmm=ie_torque,
            intact_ap_mm=state.intact_ap_mm,
            intact_ie_deg=state.intact_ie_deg,
            deficient_ap_mm=state.deficient_ap_mm,
            deficient_ie_deg=state.deficient_ie_deg,
            braced_ap_mm=state.braced_ap_mm,
            braced_ie_deg=state.braced_ie_deg,
            f_medial_n=f_medial,
            f_lateral_n=f_lateral,
        )

    def pam_endpoints_mm(
        self, flexion_deg: float, ap_displacement_mm: float, ie_rotation_deg: float
    ) -> tuple[Array, Array]:
        """[femur end, tibia end] (2, 3) of the medial and lateral PAM, body frame, mm, from the
        same :class:`BraceGeometry` the plant uses."""
        ends = pam_endpoints_mm(
            self.geometry, flexion_deg, ap_displacement_mm, ie_rotation_deg, frame="body"
        )
        return (
            np.stack([ends.medial_femur_mm, ends.medial_tibia_mm]),
            np.stack([ends.lateral_femur_mm, ends.lateral_tibia_mm]),
        )

    def tibia_pose(
        self, flexion_deg: float, ap_displacement_mm: float, ie_rotation_deg: float
    ) -> tuple[Array, Array]:
        """(3x3 rotation, origin in mm) of the tibia in the body frame (``kneebrace.geometry``)."""
        pose = tibia_pose(
            self.geometry, flexion_deg, ap_displacement_mm, ie_rotation_deg, frame="body"
        )
        return pose.rotation, pose.origin_mm


def build_stepper(
    settings: ControlSettings,
    *,
    deficient_ap: pd.DataFrame | None = None,
    deficient_ie: pd.DataFrame | None = None,
    gait: reduced.GaitCycle | None = None,
) -> LiveStepper:
    """The live closed loop for one dashboard session."""
    return ClosedLoopStepper(
        settings, deficient_ap=deficient_ap, deficient_ie=deficient_ie, gait=gait
    )


def science_modules_available() -> dict[str, bool]:
    """Which :mod:`kneebrace` modules exist in this checkout (shown in the dashboard's About)."""
    names = ("laxity", "geometry", "gait", "control.controller", "safety", "simulation")
    return {name: importlib.util.find_spec(f"kneebrace.{name}") is not None for name in names}
