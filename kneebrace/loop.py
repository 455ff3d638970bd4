"""The one closed loop of the brace, and the one place it is built from a patient and settings.

One sample of :class:`ClosedLoop` is the same for a batch run (:func:`kneebrace.simulation.
simulate`), a REST job and the live dashboard (:class:`kneebrace.live.LiveRun`):

1. the sensors report the braced knee as it was at the end of the previous sample (a real sensor
   is one sample old) and the flexion now;
2. the controller (:class:`~kneebrace.control.controller.ThesisController`) turns the reference
   (the ACL-intact knee under the same loads, thesis Sec. 4.3) and that measurement into a
   request for both PAMs;
3. the :class:`~kneebrace.safety.SafetySupervisor` turns the request into a sealed command
   (limits, slew, faults, watchdog, soft limits); nothing else can drive a PAM
   (:func:`~kneebrace.safety.forces_from_supervised`);
4. the PAM model (:class:`~kneebrace.actuators.PamActuators`) applies the actuator's own force
   range, slew rates (thesis Sec. 5.5) and the pressure it needs (Eq. 2.2);
5. the static plant solves the braced knee's equilibrium under the delivered forces.

:func:`build_closed_loop` makes that loop from :class:`~kneebrace.settings.BraceSettings`;
:func:`patient_plant` makes the plant from a :class:`~kneebrace.patient.Patient`. What the
settings mean for each part is decided here once:

* the controller and the supervisor use the clinician's ``f_max_n``; the PAM model keeps the
  PAM's rating (80 N) as its hardware range, so a lowered ``f_max_n`` is ramped into by the
  supervisor at the fall rate;
* the clinician's ``slew_rate_n_per_s`` is both the PAM model's rise/fall rate and the
  supervisor's slew limit; after a fault the supervisor ramps down at 16 N_max/s, or at the
  slew rate if that is slower;
* the inverse plant is identified on the patient's braced knee over the PAM's full range (so a
  live change of ``f_max_n`` needs no new identification) at every fitted flexion angle of the
  knee (or only at the fixed angle of a discrete-flexion run);
* the simulated sensor is noise-free, so bit-identical readings are not taken as frozen (a
  stuck sequence number still is).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from kneebrace.actuators import PamActuators, PamLimits
from kneebrace.control.controller import ControllerOutput, ThesisController
from kneebrace.control.inverse_plant import InversePlantTables, identify_inverse_plant
from kneebrace.conventions import PAM_MAX_FORCE_N
from kneebrace.geometry import BraceGeometry, pam_lengths_mm
from kneebrace.model import build_plant, default_plant
from kneebrace.patient import Patient
from kneebrace.plant import KneeBracePlant
from kneebrace.safety import (
    Measurement,
    SafetyLimits,
    SafetySupervisor,
    forces_from_supervised,
)
from kneebrace.settings import BraceSettings

__all__ = [
    "FAULT_RAMP_N_PER_S",
    "ClosedLoop",
    "StepResult",
    "build_closed_loop",
    "identify_patient_inverse_plant",
    "pam_limits_for",
    "patient_plant",
    "safety_limits_for",
]

#: Ramp to zero after a supervisor fault, N/s (16 N_max/s, the supervisor's default); never
#: faster than the clinician's slew rate (the supervisor requires ramp <= fall rate).
FAULT_RAMP_N_PER_S = 16.0 * PAM_MAX_FORCE_N


def safety_limits_for(settings: BraceSettings) -> SafetyLimits:
    """The supervisor's limits for these settings (see the module docstring)."""
    return SafetyLimits(
        f_max_n=settings.f_max_n,
        rise_rate_n_per_s=settings.slew_rate_n_per_s,
        fall_rate_n_per_s=settings.slew_rate_n_per_s,
        fault_ramp_rate_n_per_s=min(FAULT_RAMP_N_PER_S, settings.slew_rate_n_per_s),
        watchdog_identical_values=False,
        soft_limits=settings.soft_limits,
    )


def pam_limits_for(settings: BraceSettings) -> PamLimits:
    """The PAM model's limits: the 80 N rating, rise and fall at the clinician's slew rate."""
    return PamLimits(
        f_max_n=PAM_MAX_FORCE_N,
        rise_rate_n_per_s=settings.slew_rate_n_per_s,
        fall_rate_n_per_s=settings.slew_rate_n_per_s,
    )


def patient_plant(patient: Patient) -> tuple[KneeBracePlant, BraceGeometry]:
    """The plant of a patient's fitted knees with the default brace on the patient's side.

    Raises
    ------
    KneebraceDataError
        An uploaded laxity table that cannot be read or fitted.
    """
    _, base_geometry = default_plant()
    geometry = dataclasses.replace(base_geometry, knee_side=patient.knee_side)
    knees = patient.knee_models
    return build_plant(intact=knees["intact"], deficient=knees["deficient"], geometry=geometry), (
        geometry
    )


def identify_patient_inverse_plant(
    plant: KneeBracePlant, *, flexion_deg: Sequence[float] | None = None
) -> InversePlantTables:
    """The inverse plant of this braced knee (thesis Sec. 4.4.1) over the PAM's 0-80 N range,
    at ``flexion_deg`` (default: every fitted flexion angle of the injured knee)."""
    grid = plant.deficient.fitted_flexion_deg if flexion_deg is None else flexion_deg  # type: ignore[attr-defined]
    return identify_inverse_plant(
        plant, flexion_deg=tuple(float(a) for a in grid), f_max_n=PAM_MAX_FORCE_N
    )


def build_closed_loop(
    *,
    plant: KneeBracePlant,
    geometry: BraceGeometry,
    settings: BraceSettings,
    period_samples: int,
    dt_s: float,
    tables: InversePlantTables | None = None,
    inverse_plant_relaxation: float = 0.5,
) -> ClosedLoop:
    """The closed loop for these settings: controller -> supervisor -> PAMs -> plant.

    Parameters
    ----------
    plant, geometry:
        The knee plant and the brace geometry it was built with (:func:`patient_plant`).
    settings:
        The clinician's settings.
    period_samples:
        The gait cycle in samples (the ILC iteration, thesis Sec. 4.4.2).
    dt_s:
        Sample period, s.
    tables:
        The identified inverse plant (default :func:`identify_patient_inverse_plant`).
    inverse_plant_relaxation:
        Research option of the thesis controller (0.5 default, 1 = literal Eq. 4.1).
    """
    if tables is None:
        tables = identify_patient_inverse_plant(plant)
    if settings.controller != "thesis":
        raise ValueError(f"unknown controller {settings.controller!r}")
    controller = ThesisController(
        tables,
        period_samples=period_samples,
        settings=settings,
        relaxation=inverse_plant_relaxation,
    )
    return ClosedLoop(
        plant=plant,
        geometry=geometry,
        controller=controller,
        supervisor=SafetySupervisor(safety_limits_for(settings), dt_s=dt_s),
        actuators=PamActuators(pam_limits_for(settings)),
        dt_s=dt_s,
    )


Sensor = Callable[[int, float, float], tuple[float | None, float | None]]


def _perfect_sensor(sequence: int, ap_mm: float, ie_deg: float) -> tuple[float, float]:
    return ap_mm, ie_deg


_NAN = float("nan")
_FAILED_REQUEST = ControllerOutput(
    f_medial_n=_NAN,
    f_lateral_n=_NAN,
    saturation_state=-1,
    feedforward_ap_n=_NAN,
    feedforward_ie_n=_NAN,
    learned_ap_n=_NAN,
    learned_ie_n=_NAN,
)


@dataclass(frozen=True)
class StepResult:
    """One closed-loop sample (forces in N, motion in mm and deg)."""

    request: ControllerOutput
    commanded_medial_n: float
    commanded_lateral_n: float
    delivered_medial_n: float
    delivered_lateral_n: float
    pressure_medial_kpa: float
    pressure_lateral_kpa: float
    reachable: bool
    braced_ap_mm: float
    braced_ie_deg: float
    fault: str | None


class ClosedLoop:
    """Per-sample closed loop (see module docstring); the dashboard drives one per session.

    Parameters
    ----------
    plant:
        The knee plant.
    geometry:
        The brace geometry the plant's brace model was built from (for PAM lengths).
    controller:
        The controller; any object with the :meth:`ThesisController.step` signature.
    supervisor:
        The safety supervisor every request passes.
    actuators:
        The PAM model.
    dt_s:
        Sample period, s.
    """

    def __init__(
        self,
        *,
        plant: KneeBracePlant,
        geometry: BraceGeometry,
        controller: ThesisController,
        supervisor: SafetySupervisor,
        actuators: PamActuators,
        dt_s: float,
    ) -> None:
        self.plant = plant
        self.geometry = geometry
        self.controller = controller
        self.supervisor = supervisor
        self.actuators = actuators
        self.dt_s = dt_s
        self._sequence = 0
        self._pose: tuple[float, float] | None = None
        #: What the sensors report, given the sample number and the true pose (mm, deg); replace
        #: it to inject noise, dropouts (None) or NaN. The default reports the pose exactly.
        self.sensor: Sensor = _perfect_sensor
        self.last_controller_error: str | None = None

    def reset(self) -> None:
        """Back to an unactuated knee: forget the measurement and the actuator state."""
        self._sequence = 0
        self._pose = None
        self.actuators = PamActuators(self.actuators.limits, self.actuators.model)

    @property
    def settings(self) -> BraceSettings:
        return self.controller.settings

    def apply_settings(self, settings: BraceSettings) -> None:
        """New settings from the next sample on (the dashboard's sliders); the learned signal,
        the delivered forces and the supervisor's state are kept. A change of controller kind
        needs a new loop (:func:`build_closed_loop`).

        Raises
        ------
        ValueError
            If the supervisor refuses the limits (nothing changes then).
        """
        if settings.controller != self.settings.controller:
            raise ValueError("a different controller needs a new loop")
        self.supervisor.update_limits(safety_limits_for(settings))
        self.actuators.set_limits(pam_limits_for(settings))
        self.controller.update(settings)

    def set_plant(
        self, plant: KneeBracePlant, geometry: BraceGeometry, tables: InversePlantTables
    ) -> None:
        """Swap the knee (a new laxity upload): learning, time and the supervisor go on."""
        self.plant, self.geometry = plant, geometry
        self.controller.set_tables(tables)

    def step(
        self,
        *,
        flexion_deg: float,
        ap_force_n: float,
        ie_torque_nmm: float,
        reference_ap_mm: float,
        reference_ie_deg: float,
    ) -> StepResult:
        """Advance one sample under these external conditions and reference.

        Bad sensor data never reaches an actuator as a NaN: a non-finite or missing reading is
        withheld from the controller (which then holds and does not learn) and handed to the
        supervisor, which latches a fault and ramps both PAMs to zero. A controller that fails
        outright is treated as a non-finite request, with the same outcome.
        """
        if self._pose is None:
            # Before the first sample the knee sits with the brace still off.
            self._pose = self.plant.step_braced(flexion_deg, ap_force_n, ie_torque_nmm, 0.0, 0.0)
        reading = self.sensor(self._sequence, *self._pose)
        measured_ap, measured_ie = reading
        valid = (
            measured_ap is not None
            and measured_ie is not None
            and math.isfinite(measured_ap)
            and math.isfinite(measured_ie)
        )
        try:
            request = self.controller.step(
                flexion_deg=flexion_deg,
                reference_ap_mm=reference_ap_mm,
                reference_ie_deg=reference_ie_deg,
                measured_ap_mm=measured_ap if valid else None,
                measured_ie_deg=measured_ie if valid else None,
            )
        except (ValueError, ArithmeticError) as error:
            self.last_controller_error = str(error)
            request = _FAILED_REQUEST
        measurement = Measurement(
            sequence=self._sequence,
            time_s=self._sequence * self.dt_s,
            flexion_deg=flexion_deg,
            ap_displacement_mm=measured_ap,
            ie_rotation_deg=measured_ie,
        )
        self._sequence += 1
        command = self.supervisor.step(request.f_medial_n, request.f_lateral_n, measurement)
        commanded = forces_from_supervised(command)
        length_m, length_l = pam_lengths_mm(self.geometry, flexion_deg, *self._pose)
        delivered_m, delivered_l, pressure_m, pressure_l, reachable = self.actuators.step_pair(
            commanded[0], commanded[1], float(length_m), float(length_l), self.dt_s
        )
        ap, ie = self.plant.step_braced(
            flexion_deg, ap_force_n, ie_torque_nmm, delivered_m, delivered_l, start=self._pose
        )
        self._pose = (ap, ie)
        return StepResult(
            request=request,
            commanded_medial_n=commanded[0],
            commanded_lateral_n=commanded[1],
            delivered_medial_n=delivered_m,
            delivered_lateral_n=delivered_l,
            pressure_medial_kpa=pressure_m,
            pressure_lateral_kpa=pressure_l,
            reachable=reachable,
            braced_ap_mm=float(ap),
            braced_ie_deg=float(ie),
            fault=None if command.fault is None else command.fault.kind,
        )
