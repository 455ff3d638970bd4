"""The compiled closed loop: one sample of controller -> supervisor -> PAMs -> plant.

Per run and sample, as the reference loop (:class:`kneebrace.reference_loop.ReferenceLoop`, thesis
Sec. 4.2-4.5):

1. the sensors report the braced knee as it was at the end of the previous sample and the
   flexion now (plus the sensor model's offsets; a missing sample reports nothing, a NaN/inf
   offset a non-finite reading); the controller and the supervisor read the measured flexion,
   the plant bends at the true one;
2. the run's controller (phase learning or the thesis's) turns the reference and that
   measurement into a request (:mod:`kneebrace.kernel.control`);
3. the safety supervisor turns the request into the PAM command
   (:mod:`kneebrace.kernel.supervisor`);
4. the PAMs take that command, and only that one, and apply their range, slew and Eq. 2.2
   pressure at their current lengths (:mod:`kneebrace.kernel.pam`);
5. the plant solves the braced knee's equilibrium under the delivered forces
   (:mod:`kneebrace.kernel.plant`), and the sample is counted as extrapolated if a knee's load
   (the external one, or the braced knee's external plus brace) lies outside the measured range
   (:mod:`kneebrace.extrapolation`; ``state.plant.extrapolated_samples``, column
   ``extrapolated``).

:func:`run_span` is the one compiled entry point of the loop: it steps runs ``first .. last - 1``
over ``n`` samples (one run for a live loop's chunk, a range of runs for one task of a batch that
Python threads spread over the cores: the compiled code releases the GIL).

Inputs (:class:`LoopInputs`) are ``[R, L]`` or ``[1, L]`` (shared by every run) arrays; sample
``j`` of a call reads column ``(start + j) % L``, so one gait cycle serves a run of any length and
a live run passes its gait cycle with the phase it is at. The sensor model
(:class:`SensorArrays`) is ``[R or 1, n or 1]``: a length of 1 applies to every run or sample.
What is recorded goes to ``recorded[R, C, n]``, column ``COLUMNS[i]`` at ``column_slot[i]`` (-1:
not recorded); ``error_sums[R, 2]`` adds ``|braced - reference|`` (AP mm, IE deg) over the
samples ``j >= window_first`` (a cohort's Eq. 5.1 without recording the motion).
"""

from __future__ import annotations

import math
from typing import Final, NamedTuple

import numpy as np
import numpy.typing as npt

from kneebrace.kernel._jit import TRUE, code, kernel_function
from kneebrace.kernel.brace import cos_sin_deg, pam_lengths_mm
from kneebrace.kernel.control import controller_step
from kneebrace.kernel.laxity import AP, IE, outside_measured
from kneebrace.kernel.pam import pam_step_pair
from kneebrace.kernel.plant import CONVERGED, step_braced, unbraced_pose
from kneebrace.kernel.state import PLANT_NOT_CONVERGED, RUNNING, UNSUPERVISED
from kneebrace.kernel.supervisor import NON_FINITE, PRESENT, supervise

__all__ = [
    "COLUMNS",
    "LoopInputs",
    "SensorArrays",
    "loop_sample",
    "run_span",
]

#: Recordable columns per sample (``simulate()``'s names where it records them).
COLUMNS: Final = (
    "braced_ap_mm",
    "braced_ie_deg",
    "requested_medial_n",
    "requested_lateral_n",
    "saturation_state",
    "feedforward_ap_n",
    "feedforward_ie_n",
    "learned_ap_n",
    "learned_ie_n",
    "commanded_medial_n",
    "commanded_lateral_n",
    "medial_n",
    "lateral_n",
    "pressure_medial_kpa",
    "pressure_lateral_kpa",
    "reachable",
    "fault_kind",
    "extrapolated",
)
(
    BRACED_AP, BRACED_IE, REQUESTED_M, REQUESTED_L, SATURATION, FEEDFORWARD_AP, FEEDFORWARD_IE,
    LEARNED_AP, LEARNED_IE, COMMANDED_M, COMMANDED_L, MEDIAL, LATERAL, PRESSURE_M, PRESSURE_L,
    REACHABLE, FAULT_KIND, EXTRAPOLATED,
) = (code(i) for i in range(len(COLUMNS)))  # fmt: skip


class LoopInputs(NamedTuple):
    """Per-sample inputs, each ``[R, L]`` or ``[1, L]`` (shared by every run), read cyclically."""

    flexion_deg: npt.NDArray[np.float64]
    ap_force_n: npt.NDArray[np.float64]
    ie_torque_nmm: npt.NDArray[np.float64]
    reference_ap_mm: npt.NDArray[np.float64]
    reference_ie_deg: npt.NDArray[np.float64]


class SensorArrays(NamedTuple):
    """The sensor model of one call, each ``[R or 1, n or 1]`` (see the module docstring)."""

    ap_offset_mm: npt.NDArray[np.float64]
    """Added to the true AP before it is reported (noise); NaN/inf gives a non-finite reading."""
    ie_offset_deg: npt.NDArray[np.float64]
    missing: npt.NDArray[np.bool_]
    """True where the sensor reports nothing (both channels missing: the watchdog path)."""
    flexion_offset_deg: npt.NDArray[np.float64]
    """Added to the true flexion before the controller and the supervisor read it (the plant
    always bends at the true flexion); NaN/inf gives a non-finite reading."""


@kernel_function
def _input_at(values, r, col):
    """``values[r, col]``, or ``values[0, col]`` when one row serves every run."""
    return values[r if values.shape[0] > 1 else 0, col]


@kernel_function
def _sensor_at(values, r, j):
    """``values[r, j]``, a length of 1 along either axis serving every run or sample."""
    return values[r if values.shape[0] > 1 else 0, j if values.shape[1] > 1 else 0]


@kernel_function
def _record(recorded, column_slot, r, column, j, value):
    slot = column_slot[column]
    if slot >= 0:
        recorded[r, slot, j] = value


@kernel_function
def loop_sample(
    model, settings, state, r, inputs, col, sensor, j, recorded, column_slot, error_sums, window
):
    """One closed-loop sample of run ``r``: inputs from column ``col``, sensor and records at
    ``j``. Returns the run status (:data:`RUNNING` = the sample was done)."""
    m = settings.model_index[r]
    dt_s = settings.dt_s[r]
    flexion = _input_at(inputs.flexion_deg, r, col)
    force = _input_at(inputs.ap_force_n, r, col)
    torque = _input_at(inputs.ie_torque_nmm, r, col)
    plant = state.plant
    if not plant.has_pose[r]:  # before the first sample the knee sits with the brace off
        x0, phi0 = unbraced_pose(model, m, flexion, force, torque)
        x, phi, status, _, _ = step_braced(model, m, flexion, force, torque, 0.0, 0.0, x0, phi0)
        if status != CONVERGED:
            return PLANT_NOT_CONVERGED
        plant.pose[r, AP] = x
        plant.pose[r, IE] = phi
        plant.has_pose[r] = True
    pose_ap = plant.pose[r, AP]
    pose_ie = plant.pose[r, IE]

    missing = _sensor_at(sensor.missing, r, j)
    if missing:  # nothing reported, flexion neither: the supervisor logs the true flexion
        measured_flexion = flexion
        measured_ap = math.nan
        measured_ie = math.nan
        valid = False
        how = PRESENT  # a Measurement with its channels missing
    else:
        measured_flexion = flexion + _sensor_at(sensor.flexion_offset_deg, r, j)
        measured_ap = pose_ap + _sensor_at(sensor.ap_offset_mm, r, j)
        measured_ie = pose_ie + _sensor_at(sensor.ie_offset_deg, r, j)
        valid = (
            math.isfinite(measured_ap)
            and math.isfinite(measured_ie)
            and math.isfinite(measured_flexion)
        )
        how = PRESENT if valid else NON_FINITE
    # a non-finite flexion reading latches a fault (the supervisor reads it); nothing learns from it
    control_flexion = measured_flexion if math.isfinite(measured_flexion) else flexion

    ref_ap = _input_at(inputs.reference_ap_mm, r, col)
    ref_ie = _input_at(inputs.reference_ie_deg, r, col)
    req_m, req_l, sat, ff_ap, ff_ie, learned_ap, learned_ie = controller_step(
        model, m, settings.controller, state.controller, r, control_flexion, ref_ap, ref_ie,
        valid, measured_ap, measured_ie, state.supervisor.output_n[r, 0],
        state.supervisor.output_n[r, 1],
    )  # fmt: skip

    sequence = plant.sequence[r]
    plant.sequence[r] = sequence + 1
    supervise(
        settings.supervisor, state.supervisor, r, dt_s, req_m, req_l, TRUE, how,
        float(sequence), sequence * dt_s, measured_flexion, measured_ap, measured_ie, missing,
    )  # fmt: skip

    c, s = cos_sin_deg(flexion)
    length_m, length_l = pam_lengths_mm(model.brace, m, c, s, pose_ap, pose_ie)
    taken, medial, lateral, pressure_m, pressure_l, reachable = pam_step_pair(
        model.pam, m, settings.pam, state.pam, state.supervisor, r, length_m, length_l, dt_s
    )
    if not taken:
        return UNSUPERVISED
    ap, ie, status, load_ap, load_ie = step_braced(
        model, m, flexion, force, torque, medial, lateral, pose_ap, pose_ie
    )
    if status != CONVERGED:
        return PLANT_NOT_CONVERGED
    plant.pose[r, AP] = ap
    plant.pose[r, IE] = ie
    extrapolated = outside_measured(model.deficient, m, force, torque) or outside_measured(
        model.deficient, m, load_ap, load_ie
    )
    if extrapolated:
        plant.extrapolated_samples[r] += 1

    if j >= window:
        error_sums[r, AP] += abs(ap - ref_ap)
        error_sums[r, IE] += abs(ie - ref_ie)
    if recorded.shape[1] > 0:
        _record(recorded, column_slot, r, BRACED_AP, j, ap)
        _record(recorded, column_slot, r, BRACED_IE, j, ie)
        _record(recorded, column_slot, r, REQUESTED_M, j, req_m)
        _record(recorded, column_slot, r, REQUESTED_L, j, req_l)
        _record(recorded, column_slot, r, SATURATION, j, float(sat))
        _record(recorded, column_slot, r, FEEDFORWARD_AP, j, ff_ap)
        _record(recorded, column_slot, r, FEEDFORWARD_IE, j, ff_ie)
        _record(recorded, column_slot, r, LEARNED_AP, j, learned_ap)
        _record(recorded, column_slot, r, LEARNED_IE, j, learned_ie)
        _record(recorded, column_slot, r, COMMANDED_M, j, state.supervisor.output_n[r, 0])
        _record(recorded, column_slot, r, COMMANDED_L, j, state.supervisor.output_n[r, 1])
        _record(recorded, column_slot, r, MEDIAL, j, medial)
        _record(recorded, column_slot, r, LATERAL, j, lateral)
        _record(recorded, column_slot, r, PRESSURE_M, j, pressure_m)
        _record(recorded, column_slot, r, PRESSURE_L, j, pressure_l)
        _record(recorded, column_slot, r, REACHABLE, j, 1.0 if reachable else 0.0)
        _record(recorded, column_slot, r, FAULT_KIND, j, float(state.supervisor.fault_kind[r]))
        _record(recorded, column_slot, r, EXTRAPOLATED, j, 1.0 if extrapolated else 0.0)
    return RUNNING


@kernel_function
def run_span(
    model, settings, state, first, last, inputs, start, n, sensor, recorded, column_slot,
    error_sums, window,
):  # fmt: skip
    """Step runs ``first .. last - 1`` over ``n`` samples from input column ``start``.

    A run whose status is not :data:`RUNNING` is skipped; one that fails (the plant does not
    converge, or the PAMs are stepped without a supervised command) stops there, with the status
    and the sample of this call in ``state.plant``. Returns the samples done by run ``last - 1``.
    """
    length = inputs.flexion_deg.shape[1]
    done = 0
    for r in range(first, last):
        done = 0
        if state.plant.status[r] != RUNNING:
            continue
        col = start % length
        for j in range(n):
            status = loop_sample(
                model, settings, state, r, inputs, col, sensor, j, recorded, column_slot,
                error_sums, window,
            )  # fmt: skip
            if status != RUNNING:
                state.plant.status[r] = status
                state.plant.status_sample[r] = j
                break
            done += 1
            col += 1
            if col == length:
                col = 0
    return done
