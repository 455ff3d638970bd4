"""Closed-loop runs: knee plant + thesis controller + safety supervisor + PAMs (thesis Ch. 5).

One sample of :class:`ClosedLoop` is the same for a batch run (:func:`simulate`) and for the live
dashboard:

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
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import numpy.typing as npt
import pandas as pd

from kneebrace.actuators import PamActuators, PamLimits
from kneebrace.control.controller import ControllerOutput, ControllerSettings, ThesisController
from kneebrace.control.inverse_plant import InversePlantTables, identify_inverse_plant
from kneebrace.conventions import FLEXION_MAX_DEG, FLEXION_MIN_DEG
from kneebrace.gait import GaitProfile, estimate_stride_time_s
from kneebrace.geometry import BraceGeometry, pam_lengths_mm
from kneebrace.metrics import recovery_over_window, recovery_pct
from kneebrace.oracle import oracle_forces
from kneebrace.plant import KneeBracePlant, check_operating_range
from kneebrace.safety import (
    MAX_SLEW_RATE_N_PER_S,
    Measurement,
    SafetyLimits,
    SafetySupervisor,
    forces_from_supervised,
)

Array = npt.NDArray[np.float64]

#: Recovery windows of thesis Ch. 5: the first and the last two seconds.
WINDOW_S = 2.0


def simulation_safety_limits(f_max_n: float) -> SafetyLimits:
    """Supervisor settings for reproducing the thesis's ideal actuators.

    The supervisor's slew ceiling (64 N_max/s) is the only rate limit then; the watchdog does not
    treat bit-identical readings as frozen, since a noise-free static simulation can repeat them.
    """
    return SafetyLimits(
        f_max_n=f_max_n,
        rise_rate_n_per_s=MAX_SLEW_RATE_N_PER_S,
        fall_rate_n_per_s=MAX_SLEW_RATE_N_PER_S,
        fault_ramp_rate_n_per_s=MAX_SLEW_RATE_N_PER_S,
        watchdog_identical_values=False,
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


@dataclass(frozen=True)
class SimulationResult:
    """A closed-loop run: the time series and the Chapter-5 summary."""

    series: pd.DataFrame
    summary: dict[str, object]
    settings: ControllerSettings
    fault_log: list[dict[str, object]] = field(default_factory=list)


def _stride_samples(gait: GaitProfile) -> int:
    stride_s = gait.stride_time_s
    if stride_s is None:
        stride_s = estimate_stride_time_s(gait.flexion_deg, gait.rate_hz)
    return max(2, int(round(stride_s * gait.rate_hz)))


def _cycle_index(gait: GaitProfile, stride_samples: int) -> npt.NDArray[np.intp]:
    if gait.stride_time_s is not None:
        return gait.cycle_index()
    return (np.arange(gait.n_samples) // stride_samples).astype(np.intp)


def _recovery_summary(
    time_s: Array,
    braced_ap: Array,
    braced_ie: Array,
    intact_ap: Array,
    intact_ie: Array,
    deficient_ap: Array,
    deficient_ie: Array,
) -> dict[str, object]:
    """Eq. 5.1 over the last two seconds, and the first two under ``"first_window"``."""
    end = float(time_s[-1])
    start = float(time_s[0])
    return {
        "recovery_ap_pct": recovery_over_window(
            time_s, braced_ap, intact_ap, deficient_ap, end - WINDOW_S, end
        ),
        "recovery_ie_pct": recovery_over_window(
            time_s, braced_ie, intact_ie, deficient_ie, end - WINDOW_S, end
        ),
        "first_window": {
            "recovery_ap_pct": recovery_over_window(
                time_s, braced_ap, intact_ap, deficient_ap, start, start + WINDOW_S
            ),
            "recovery_ie_pct": recovery_over_window(
                time_s, braced_ie, intact_ie, deficient_ie, start, start + WINDOW_S
            ),
        },
    }


def simulate(
    *,
    plant: KneeBracePlant,
    geometry: BraceGeometry,
    gait: GaitProfile,
    flexion: float | Literal["gait"] = 30.0,
    settings: ControllerSettings | None = None,
    pam_limits: PamLimits | None = None,
    safety_limits: SafetyLimits | None = None,
    tables: InversePlantTables | None = None,
    with_oracle: bool = True,
) -> SimulationResult:
    """Run the braced knee through ``gait`` with the thesis controller.

    Parameters
    ----------
    plant, geometry:
        The knee plant and the brace geometry it was built with.
    gait:
        External loads (and flexion, for ``flexion="gait"``).
    flexion:
        A fixed flexion angle in deg (the thesis's "discrete" experiments, Sec. 5.2-5.5) or
        ``"gait"`` for the gait's own flexion (Sec. 5.6).
    settings:
        Controller settings (default: thesis defaults, r = 1).
    pam_limits:
        PAM force range and slew (default: ideal 80 N actuators, as in the thesis).
    safety_limits:
        Supervisor settings (default :func:`simulation_safety_limits`).
    tables:
        A precomputed inverse plant for this plant (identified if omitted).
    with_oracle:
        Also compute the oracle bound (:mod:`kneebrace.oracle`).
    """
    settings = settings or ControllerSettings()
    pam_limits = pam_limits or PamLimits(f_max_n=settings.f_max_n)
    safety_limits = safety_limits or simulation_safety_limits(settings.f_max_n)
    n = gait.n_samples
    dt_s = 1.0 / gait.rate_hz
    if flexion == "gait":
        flexion_deg = np.asarray(gait.flexion_deg, dtype=float)
        grid: tuple[float, ...] = tuple(float(a) for a in plant.deficient.fitted_flexion_deg)  # type: ignore[attr-defined]
    else:
        angle = float(flexion)
        if not (math.isfinite(angle) and FLEXION_MIN_DEG <= angle <= FLEXION_MAX_DEG):
            raise ValueError(f"flexion must be 'gait' or an angle in [0, 90] deg, got {flexion!r}")
        flexion_deg = np.full(n, angle)
        grid = (angle,)
    ap_force = np.asarray(gait.ap_force_n, dtype=float)
    ie_torque = np.asarray(gait.ie_torque_nmm, dtype=float)
    check_operating_range(flexion_deg, ap_force, ie_torque, what="gait")
    if tables is None:
        tables = identify_inverse_plant(plant, flexion_deg=grid, f_max_n=settings.f_max_n)
    stride = _stride_samples(gait)
    controller = ThesisController(tables, period_samples=stride, settings=settings)
    supervisor = SafetySupervisor(safety_limits, dt_s=dt_s)
    loop = ClosedLoop(
        plant=plant,
        geometry=geometry,
        controller=controller,
        supervisor=supervisor,
        actuators=PamActuators(pam_limits),
        dt_s=dt_s,
    )
    unbraced = plant.solve(flexion_deg, ap_force, ie_torque, 0.0, 0.0)
    reference_ap, reference_ie = unbraced.intact_ap_mm, unbraced.intact_ie_deg
    columns = {
        name: np.empty(n)
        for name in (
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
        )
    }
    saturation_state = np.empty(n, dtype=np.int8)
    unreachable = 0
    for k in range(n):
        result = loop.step(
            flexion_deg=float(flexion_deg[k]),
            ap_force_n=float(ap_force[k]),
            ie_torque_nmm=float(ie_torque[k]),
            reference_ap_mm=float(reference_ap[k]),
            reference_ie_deg=float(reference_ie[k]),
        )
        req = result.request
        columns["braced_ap_mm"][k] = result.braced_ap_mm
        columns["braced_ie_deg"][k] = result.braced_ie_deg
        columns["requested_medial_n"][k] = req.f_medial_n
        columns["requested_lateral_n"][k] = req.f_lateral_n
        columns["medial_n"][k] = result.delivered_medial_n
        columns["lateral_n"][k] = result.delivered_lateral_n
        columns["pressure_medial_kpa"][k] = result.pressure_medial_kpa
        columns["pressure_lateral_kpa"][k] = result.pressure_lateral_kpa
        columns["feedforward_ap_n"][k] = req.feedforward_ap_n
        columns["feedforward_ie_n"][k] = req.feedforward_ie_n
        columns["learned_ap_n"][k] = req.learned_ap_n
        columns["learned_ie_n"][k] = req.learned_ie_n
        saturation_state[k] = req.saturation_state
        unreachable += not result.reachable

    time_s = np.asarray(gait.time_s, dtype=float)
    cycles = _cycle_index(gait, stride)
    series = pd.DataFrame(
        {
            "time_s": time_s,
            "cycle": cycles,
            "flexion_deg": flexion_deg,
            "ap_force_n": ap_force,
            "ie_torque_nmm": ie_torque,
            "intact_ap_mm": reference_ap,
            "intact_ie_deg": reference_ie,
            "deficient_ap_mm": unbraced.deficient_ap_mm,
            "deficient_ie_deg": unbraced.deficient_ie_deg,
            **columns,
            "saturation_state": saturation_state,
        }
    )
    summary = summarize(series, controller_settings=settings)
    summary["stride_samples"] = stride
    summary["unreachable_samples"] = int(unreachable)
    if with_oracle:
        oracle = compute_oracle(
            plant, series, priority_r=settings.priority_r, f_max_n=settings.f_max_n
        )
        summary["oracle"] = oracle
        summary["pct_of_oracle"] = {
            dof: _ratio_pct(summary[f"recovery_{dof}_pct"], oracle[f"recovery_{dof}_pct"])
            for dof in ("ap", "ie")
        }
    return SimulationResult(
        series=series, summary=summary, settings=settings, fault_log=supervisor.fault_log()
    )


def _ratio_pct(value: object, bound: object) -> float | None:
    v, b = float(value), float(bound)  # type: ignore[arg-type]
    if not (math.isfinite(v) and math.isfinite(b)) or abs(b) < 1e-9:
        return None
    return 100.0 * v / b


def summarize(
    series: pd.DataFrame, *, controller_settings: ControllerSettings
) -> dict[str, object]:
    """The ``kneebrace simulate --json`` summary of a run's time series."""
    t = series["time_s"].to_numpy()
    rec = _recovery_summary(
        t,
        series["braced_ap_mm"].to_numpy(),
        series["braced_ie_deg"].to_numpy(),
        series["intact_ap_mm"].to_numpy(),
        series["intact_ie_deg"].to_numpy(),
        series["deficient_ap_mm"].to_numpy(),
        series["deficient_ie_deg"].to_numpy(),
    )
    cycles = series["cycle"].to_numpy()
    per_cycle = [
        {
            "cycle": int(cycle),
            "recovery_ap_pct": _cycle_recovery(series, cycles == cycle, "ap_mm"),
            "recovery_ie_pct": _cycle_recovery(series, cycles == cycle, "ie_deg"),
        }
        for cycle in np.unique(cycles)
    ]
    return {
        **rec,
        "per_cycle": per_cycle,
        "peak_force_n": {
            "medial": float(series["medial_n"].max()),
            "lateral": float(series["lateral_n"].max()),
        },
        "settings": {
            "priority_r": controller_settings.priority_r,
            "gamma_ap_n_per_mm": controller_settings.gamma_ap_n_per_mm,
            "gamma_ie_n_per_deg": controller_settings.gamma_ie_n_per_deg,
            "inverse_plant": controller_settings.inverse_plant,
            "f_max_n": controller_settings.f_max_n,
            "anti_windup": controller_settings.anti_windup,
        },
    }


def _cycle_recovery(series: pd.DataFrame, mask: npt.NDArray[np.bool_], suffix: str) -> float | None:
    """Eq. 5.1 over one cycle; None where the injury does not show (a partial last cycle)."""
    try:
        return recovery_pct(
            series[f"braced_{suffix}"].to_numpy(),
            series[f"intact_{suffix}"].to_numpy(),
            series[f"deficient_{suffix}"].to_numpy(),
            mask=mask,
        )
    except ValueError:
        return None


def compute_oracle(
    plant: KneeBracePlant, series: pd.DataFrame, *, priority_r: float, f_max_n: float
) -> dict[str, object]:
    """Oracle recovery (last and first window) for the conditions of ``series``."""
    t = series["time_s"].to_numpy()
    intact_ap = series["intact_ap_mm"].to_numpy()
    intact_ie = series["intact_ie_deg"].to_numpy()
    deficient_ap = series["deficient_ap_mm"].to_numpy()
    deficient_ie = series["deficient_ie_deg"].to_numpy()
    scale_ap = float(np.mean(np.abs(deficient_ap - intact_ap)))
    scale_ie = float(np.mean(np.abs(deficient_ie - intact_ie)))
    solution = oracle_forces(
        plant,
        flexion_deg=series["flexion_deg"].to_numpy(),
        ap_force_n=series["ap_force_n"].to_numpy(),
        ie_torque_nmm=series["ie_torque_nmm"].to_numpy(),
        reference_ap_mm=intact_ap,
        reference_ie_deg=intact_ie,
        ap_scale_mm=max(scale_ap, 1e-9),
        ie_scale_deg=max(scale_ie, 1e-9),
        priority_r=priority_r,
        f_max_n=f_max_n,
    )
    rec = _recovery_summary(
        t,
        solution.braced_ap_mm,
        solution.braced_ie_deg,
        intact_ap,
        intact_ie,
        deficient_ap,
        deficient_ie,
    )
    return {
        **rec,
        "peak_force_n": {
            "medial": float(solution.f_medial_n.max()),
            "lateral": float(solution.f_lateral_n.max()),
        },
    }
