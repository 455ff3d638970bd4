"""The closed loop in plain Python, one sample at a time: the reference the kernel is held to.

No run uses this module. Batch runs, REST jobs, the CLI, the experiments and the dashboard step
the compiled kernel (:mod:`kneebrace.kernel`, through :class:`kneebrace.loop.ClosedLoop`); the
tests check the kernel against this loop sample for sample (to the last bit), and
``kneebrace bench`` times the kernel against it (``closed_loop_python_us_per_sample``).

It is the loop written the plainest way, from the reference objects: the controller
(:class:`~kneebrace.control.controller.ThesisController`), the supervisor
(:class:`~kneebrace.reference_supervisor.SafetySupervisor`, whose sealed :class:`~kneebrace.safety.
SupervisedCommand` is the only thing :class:`~kneebrace.actuators.PamActuators` is driven by)
and, for the braced knee, a scalar Newton solve (:class:`ReferencePlant`) on the fitted knee's
displacement-mode tables and the brace geometry's PAM lines, in the same expressions, in the same
order, as the kernel (thesis Ch. 3, Sec. 3.4.2).
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np
import pandas as pd

from kneebrace.actuators import PamActuators
from kneebrace.control.controller import ControllerOutput, ThesisController
from kneebrace.control.inverse_plant import InversePlantTables
from kneebrace.conventions import DOFS, LOAD_LIMIT
from kneebrace.extrapolation import outside_load_range
from kneebrace.geometry import BraceGeometry
from kneebrace.loop import COLUMNS, Sensor, pam_limits_for, safety_limits_for
from kneebrace.plant import _QUADRATIC_STEP, KneeBracePlant
from kneebrace.reference_supervisor import SafetySupervisor
from kneebrace.safety import Measurement, forces_from_supervised
from kneebrace.settings import BraceSettings

__all__ = ["ReferenceLoop", "ReferencePlant", "StepResult", "run_reference"]

_DEG = math.pi / 180.0
_DOFS = ("ap", "ie")


class ReferencePlant:
    """The braced deficient knee of a :class:`~kneebrace.plant.KneeBracePlant`, one sample at
    a time in plain Python (what :mod:`kneebrace.kernel.laxity`, ``brace`` and ``plant`` compute).

    The deficient knee must be a :class:`~kneebrace.laxity.KneeLaxityModel` in
    ``"displacement"`` interpolation and the brace the plant's ``GeometricBrace``.
    """

    def __init__(self, plant: KneeBracePlant, geometry: BraceGeometry) -> None:
        self.plant = plant
        self.geometry = geometry
        knee = plant.deficient
        self._tables = {
            dof: tuple(a.tolist() for a in knee.displacement_tables(dof))  # type: ignore[attr-defined]
            for dof in _DOFS
        }
        #: The knee's total load (N, N*mm) at the last Newton evaluation of :meth:`step_braced`.
        self.last_load = (0.0, 0.0)
        #: Loads at which both knees were measured, per DOF (read once: the models are frozen).
        self.measured_load_range = [plant.measured_load_range(dof) for dof in DOFS]

    def curve(self, dof: str, load: float, flexion_deg: float) -> tuple[float, float, bool]:
        """Displacement, compliance and outside-range flag of the knee's ``dof`` at ``load``:
        the displacement-mode blend between fitted angles, continued linearly (C1) beyond the
        knot tables (``kneebrace.plant``, "Loads beyond the measured range")."""
        limit = LOAD_LIMIT[dof]
        clipped = min(max(load, -limit), limit)
        angles, knots, disp, comp = self._tables[dof]
        a = min(max(bisect.bisect_right(angles, flexion_deg) - 1, 0), len(angles) - 2)
        w = min(max((flexion_deg - angles[a]) / (angles[a + 1] - angles[a]), 0.0), 1.0)
        k = min(max(bisect.bisect_right(knots, clipped) - 1, 0), len(knots) - 2)
        h = knots[k + 1] - knots[k]
        t = clipped - knots[k]
        v = 1.0 - w
        x0 = v * disp[a][k] + w * disp[a + 1][k]
        c0 = v * comp[a][k] + w * comp[a + 1][k]
        c1 = v * comp[a][k + 1] + w * comp[a + 1][k + 1]
        slope = (c1 - c0) / h
        x, c = x0 + t * (c0 + 0.5 * slope * t), c0 + slope * t
        if clipped != load:
            return x + c * (load - clipped), c, True
        return x, c, False

    def lines(
        self, flexion_deg: float, ap_mm: float, ie_deg: float
    ) -> list[tuple[float, float, float, float, float]]:
        """Medial and lateral PAM line ``(u_x, u_y, length_mm, w_x, w_y)`` in the flexed,
        untranslated tibia frame (:mod:`kneebrace.geometry`)."""
        g = self.geometry
        c, s = math.cos(flexion_deg * _DEG), math.sin(flexion_deg * _DEG)
        cp, sp = math.cos(ie_deg * _DEG), math.sin(ie_deg * _DEG)
        xf, zf = g.femur_anterior_mm, g.femur_proximal_mm
        xt, zt = g.tibia_anterior_mm, -g.tibia_distal_mm
        femur_bx = c * xf - s * zf - ap_mm
        dz = s * xf + c * zf - zt
        out = []
        for sign in (1.0, -1.0):
            yf, yt = sign * g.femur_half_width_mm, sign * g.tibia_half_width_mm
            rx = cp * xt - sp * yt
            ry = sp * xt + cp * yt
            dx, dy = femur_bx - rx, yf - ry
            length = math.sqrt(dx * dx + dy * dy + dz * dz)
            out.append((dx / length, dy / length, length, -ry, rx))
        return out

    def loads_with_derivatives(
        self, flexion_deg: float, ap_mm: float, ie_deg: float, medial_n: float, lateral_n: float
    ) -> list[float]:
        """Brace AP force (N), IE torque (N*mm) and their pose derivatives
        (:func:`kneebrace.geometry.brace_loads_with_derivatives`)."""
        total = [0.0] * 6
        lines = self.lines(flexion_deg, ap_mm, ie_deg)
        for (ux, uy, length, wx, wy), force in zip(lines, (medial_n, lateral_n), strict=True):
            uw = ux * wx + uy * wy
            f_over_l = force / length
            cross = f_over_l * (wx - ux * uw)
            total[0] += force * ux
            total[1] += force * uw
            total[2] -= f_over_l * (1.0 - ux * ux)
            total[3] -= cross * _DEG
            total[4] -= cross
            total[5] += (
                -f_over_l * (wx * wx + wy * wy - uw * uw) + force * (uy * wx - ux * wy)
            ) * _DEG
        return total

    def pam_lengths_mm(self, flexion_deg: float, ap_mm: float, ie_deg: float) -> tuple[float, ...]:
        """Medial and lateral PAM line length, mm."""
        return tuple(line[2] for line in self.lines(flexion_deg, ap_mm, ie_deg))

    def step_braced(
        self,
        flexion_deg: float,
        ap_force_n: float,
        ie_torque_nmm: float,
        medial_n: float,
        lateral_n: float,
        start: tuple[float, float] | None = None,
    ) -> tuple[float, float]:
        """Equilibrium ``(ap_mm, ie_deg)`` of the braced knee, Newton from ``start`` (default:
        the unbraced deficient knee); RuntimeError if it does not converge."""
        p = self.plant
        if start is None:
            x = self.curve("ap", ap_force_n, flexion_deg)[0]
            phi = self.curve("ie", ie_torque_nmm, flexion_deg)[0]
        else:
            x, phi = start
        for _ in range(p.max_iterations):
            d = self.loads_with_derivatives(flexion_deg, x, phi, medial_n, lateral_n)
            # The knee's total load of this evaluation (what the extrapolation count reads).
            self.last_load = (ap_force_n + d[0], ie_torque_nmm + d[1])
            x_new, cx, _ = self.curve("ap", self.last_load[0], flexion_deg)
            phi_new, cphi, _ = self.curve("ie", self.last_load[1], flexion_deg)
            r1, r2 = x - x_new, phi - phi_new
            if abs(r1) < p.tolerance_mm and abs(r2) < p.tolerance_deg:
                return x, phi
            j11 = 1.0 - cx * d[2]
            j12 = -cx * d[3]
            j21 = -cphi * d[4]
            j22 = 1.0 - cphi * d[5]
            det = j11 * j22 - j12 * j21
            dx = (j22 * r1 - j12 * r2) / det
            dphi = (-j21 * r1 + j11 * r2) / det
            x -= dx
            phi -= dphi
            if abs(dx) < _QUADRATIC_STEP and abs(dphi) < _QUADRATIC_STEP:
                return x, phi  # the residual is of order step^2, below the tolerances
        raise RuntimeError(f"braced-knee equilibrium did not converge in {p.max_iterations}")


_NAN = float("nan")
_FAILED_REQUEST = ControllerOutput(_NAN, _NAN, -1, _NAN, _NAN, _NAN, _NAN)


@dataclass(frozen=True)
class StepResult:
    """One reference sample (forces in N, pressures in kPa, motion in mm and deg)."""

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
    extrapolated: bool


class ReferenceLoop:
    """The closed loop of :class:`kneebrace.loop.ClosedLoop`, one sample per :meth:`step`.

    Built from the same settings as :func:`kneebrace.loop.build_closed_loop`; the loop's live
    operations are done on its parts (``controller``, ``supervisor``) or with
    :meth:`apply_settings` and :meth:`set_plant`.
    """

    def __init__(
        self,
        *,
        plant: KneeBracePlant,
        geometry: BraceGeometry,
        tables: InversePlantTables,
        settings: BraceSettings,
        period_samples: int,
        dt_s: float,
        relaxation: float = 0.5,
    ) -> None:
        if settings.controller != "thesis":
            raise ValueError("the reference loop runs the thesis controller only")
        self.knee = ReferencePlant(plant, geometry)
        self.controller = ThesisController(
            tables, period_samples=period_samples, settings=settings, relaxation=relaxation
        )
        self.supervisor = SafetySupervisor(safety_limits_for(settings), dt_s=dt_s)
        self.actuators = PamActuators(pam_limits_for(settings))
        self.dt_s = dt_s
        self.sensor: Sensor | None = None
        self._sequence = 0
        self._pose: tuple[float, float] | None = None

    def apply_settings(self, settings: BraceSettings) -> None:
        """``ClosedLoop.apply_settings``: supervisor, PAM and controller settings."""
        self.supervisor.update_limits(safety_limits_for(settings))
        self.actuators.set_limits(pam_limits_for(settings))
        self.controller.update(settings)

    def set_plant(
        self, plant: KneeBracePlant, geometry: BraceGeometry, tables: InversePlantTables
    ) -> None:
        """``ClosedLoop.set_plant``: another knee; learning, time and the supervisor go on."""
        self.knee = ReferencePlant(plant, geometry)
        self.controller.set_tables(tables)

    def _reading(
        self, ap_mm: float, ie_deg: float, flexion_deg: float
    ) -> tuple[float | None, float | None, float]:
        """``(measured AP, measured IE, measured flexion)``; the channels None when missing."""
        if self.sensor is None:
            return ap_mm, ie_deg, flexion_deg
        readings = self.sensor(self._sequence, 1)
        if bool(np.ravel(readings.missing)[0]):
            return None, None, flexion_deg
        flexion = flexion_deg + float(np.ravel(readings.flexion_offset_deg)[0])
        ap_offset = float(np.ravel(readings.ap_offset_mm)[0])
        return ap_mm + ap_offset, ie_deg + float(np.ravel(readings.ie_offset_deg)[0]), flexion

    def step(
        self,
        *,
        flexion_deg: float,
        ap_force_n: float,
        ie_torque_nmm: float,
        reference_ap_mm: float,
        reference_ie_deg: float,
    ) -> StepResult:
        """One sample: sensors, controller, supervisor, PAMs, plant (``kneebrace.loop``)."""
        if self._pose is None:
            self._pose = self.knee.step_braced(flexion_deg, ap_force_n, ie_torque_nmm, 0.0, 0.0)
        measured_ap, measured_ie, measured_flexion = self._reading(*self._pose, flexion_deg)
        valid = (
            measured_ap is not None
            and measured_ie is not None
            and math.isfinite(measured_ap)
            and math.isfinite(measured_ie)
            and math.isfinite(measured_flexion)
        )
        try:
            request = self.controller.step(
                # a non-finite flexion reading latches a fault; nothing is learned from it
                flexion_deg=measured_flexion if math.isfinite(measured_flexion) else flexion_deg,
                reference_ap_mm=reference_ap_mm,
                reference_ie_deg=reference_ie_deg,
                measured_ap_mm=measured_ap if valid else None,
                measured_ie_deg=measured_ie if valid else None,
            )
        except (ValueError, ArithmeticError):
            request = _FAILED_REQUEST
        measurement = Measurement(
            sequence=self._sequence,
            time_s=self._sequence * self.dt_s,
            flexion_deg=measured_flexion,
            ap_displacement_mm=measured_ap,
            ie_rotation_deg=measured_ie,
        )
        self._sequence += 1
        command = self.supervisor.step(request.f_medial_n, request.f_lateral_n, measurement)
        commanded = forces_from_supervised(command)
        lengths = self.knee.pam_lengths_mm(flexion_deg, *self._pose)
        out = self.actuators.step(np.array(commanded), np.array(lengths), self.dt_s)
        medial, lateral = (float(f) for f in out.force_n)
        ap, ie = self.knee.step_braced(
            flexion_deg, ap_force_n, ie_torque_nmm, medial, lateral, start=self._pose
        )
        self._pose = (ap, ie)
        measured = self.knee.measured_load_range
        extrapolated = bool(
            outside_load_range(ap_force_n, ie_torque_nmm, *measured)
            or outside_load_range(*self.knee.last_load, *measured)
        )
        return StepResult(
            request=request,
            commanded_medial_n=commanded[0],
            commanded_lateral_n=commanded[1],
            delivered_medial_n=medial,
            delivered_lateral_n=lateral,
            pressure_medial_kpa=float(out.pressure_kpa[0]),
            pressure_lateral_kpa=float(out.pressure_kpa[1]),
            reachable=bool(out.reachable.all()),
            braced_ap_mm=ap,
            braced_ie_deg=ie,
            fault=None if command.fault is None else command.fault.kind,
            extrapolated=extrapolated,
        )


def run_reference(
    loop: ReferenceLoop,
    *,
    flexion_deg: np.ndarray,
    ap_force_n: np.ndarray,
    ie_torque_nmm: np.ndarray,
    reference_ap_mm: np.ndarray,
    reference_ie_deg: np.ndarray,
) -> pd.DataFrame:
    """Step ``loop`` through these per-sample inputs; one row per sample, the kernel's column
    names (:data:`kneebrace.loop.COLUMNS`, with ``fault`` the latched fault's kind or None)."""
    rows = []
    for k in range(len(flexion_deg)):
        out = loop.step(
            flexion_deg=float(flexion_deg[k]),
            ap_force_n=float(ap_force_n[k]),
            ie_torque_nmm=float(ie_torque_nmm[k]),
            reference_ap_mm=float(reference_ap_mm[k]),
            reference_ie_deg=float(reference_ie_deg[k]),
        )
        req = out.request
        rows.append(
            (
                out.braced_ap_mm,
                out.braced_ie_deg,
                req.f_medial_n,
                req.f_lateral_n,
                req.saturation_state,
                req.feedforward_ap_n,
                req.feedforward_ie_n,
                req.learned_ap_n,
                req.learned_ie_n,
                out.commanded_medial_n,
                out.commanded_lateral_n,
                out.delivered_medial_n,
                out.delivered_lateral_n,
                out.pressure_medial_kpa,
                out.pressure_lateral_kpa,
                out.reachable,
                out.fault,
                out.extrapolated,
            )
        )
    names = [name if name != "fault_kind" else "fault" for name in COLUMNS]
    return pd.DataFrame(rows, columns=names)
