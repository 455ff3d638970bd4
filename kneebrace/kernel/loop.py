"""The compiled closed loop: one sample of controller -> supervisor -> PAMs -> plant.

Per run and sample, as :meth:`kneebrace.simulation.ClosedLoop.step` (thesis Sec. 4.2-4.5):

1. the sensors report the braced knee as it was at the end of the previous sample (plus the
   run's sensor offset; a missing sample reports nothing, a NaN/inf offset a non-finite reading);
2. the thesis controller turns the reference and that measurement into a request
   (:mod:`kneebrace.kernel.control`);
3. the safety supervisor turns the request into the PAM commands
   (:mod:`kneebrace.kernel.supervisor`);
4. the PAMs apply their range, slew and Eq. 2.2 pressure at their current lengths
   (:mod:`kneebrace.kernel.pam`);
5. the plant solves the braced knee's equilibrium under the delivered forces
   (:mod:`kneebrace.kernel.plant`).

:func:`run_samples` steps one run over a span of samples (a live run's chunk);
:func:`run_range` steps a range of runs (one task of a batch that Python threads spread over
the cores: the compiled code releases the GIL).
Inputs are ``[R, N]`` or ``[1, N]`` (shared by every run) arrays in a :class:`LoopInputs`; what is
recorded goes to ``recorded[R, C, N]``, column ``COLUMNS[i]`` at ``column_slot[i]`` (-1: not
recorded).
"""

from __future__ import annotations

import math
from typing import Final, NamedTuple

import numpy as np
import numpy.typing as npt

from kneebrace.kernel._jit import kernel_function
from kneebrace.kernel.brace import cos_sin_deg, pam_lengths_mm
from kneebrace.kernel.control import controller_step
from kneebrace.kernel.laxity import AP, IE, extended_forward, weights
from kneebrace.kernel.pam import pam_step_pair
from kneebrace.kernel.plant import CONVERGED, step_braced, unbraced_pose
from kneebrace.kernel.state import PLANT_NOT_CONVERGED, RUNNING
from kneebrace.kernel.supervisor import NON_FINITE, PRESENT, supervise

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
    "deficient_ap_mm",
    "deficient_ie_deg",
)
(
    BRACED_AP, BRACED_IE, REQUESTED_M, REQUESTED_L, SATURATION, FEEDFORWARD_AP, FEEDFORWARD_IE,
    LEARNED_AP, LEARNED_IE, COMMANDED_M, COMMANDED_L, MEDIAL, LATERAL, PRESSURE_M, PRESSURE_L,
    REACHABLE, FAULT_KIND, DEFICIENT_AP, DEFICIENT_IE,
) = range(len(COLUMNS))  # fmt: skip


class LoopInputs(NamedTuple):
    """Per-sample inputs, each ``[R, N]`` or ``[1, N]`` (shared by every run)."""

    flexion_deg: npt.NDArray[np.float64]
    ap_force_n: npt.NDArray[np.float64]
    ie_torque_nmm: npt.NDArray[np.float64]
    reference_ap_mm: npt.NDArray[np.float64]
    reference_ie_deg: npt.NDArray[np.float64]
    sensor_ap_offset_mm: npt.NDArray[np.float64]
    """Added to the true AP before it is reported (noise); NaN/inf gives a non-finite reading."""
    sensor_ie_offset_deg: npt.NDArray[np.float64]
    sensor_missing: npt.NDArray[np.bool_]
    """True where the sensor reports nothing (both channels missing: the watchdog path)."""


@kernel_function
def _at(values, r, j):
    """``values[r, j]``, or ``values[0, j]`` when one row serves every run."""
    return values[r if values.shape[0] > 1 else 0, j]


@kernel_function
def _record(recorded, column_slot, r, column, j, value):
    slot = column_slot[column]
    if slot >= 0:
        recorded[r, slot, j] = value


@kernel_function
def loop_sample(model, settings, state, r, inputs, j, recorded, column_slot):
    """One closed-loop sample of run ``r``: inputs from column ``j``, recorded at
    ``recorded[r, :, j]``. Returns the plant status (0 = converged)."""
    m = settings.model_index[r]
    dt_s = settings.dt_s[r]
    flexion = _at(inputs.flexion_deg, r, j)
    force = _at(inputs.ap_force_n, r, j)
    torque = _at(inputs.ie_torque_nmm, r, j)
    plant = state.plant
    if not plant.has_pose[r]:  # before the first sample the knee sits with the brace off
        x0, phi0 = unbraced_pose(model, m, flexion, force, torque)
        x, phi, status = step_braced(model, m, flexion, force, torque, 0.0, 0.0, x0, phi0)
        if status != CONVERGED:
            return status
        plant.pose[r, AP] = x
        plant.pose[r, IE] = phi
        plant.has_pose[r] = True
    pose_ap = plant.pose[r, AP]
    pose_ie = plant.pose[r, IE]

    missing = _at(inputs.sensor_missing, r, j)
    if missing:
        measured_ap = math.nan
        measured_ie = math.nan
        valid = False
        how = PRESENT  # a Measurement with its channels missing
    else:
        measured_ap = pose_ap + _at(inputs.sensor_ap_offset_mm, r, j)
        measured_ie = pose_ie + _at(inputs.sensor_ie_offset_deg, r, j)
        valid = math.isfinite(measured_ap) and math.isfinite(measured_ie)
        how = PRESENT if valid else NON_FINITE

    ref_ap = _at(inputs.reference_ap_mm, r, j)
    ref_ie = _at(inputs.reference_ie_deg, r, j)
    req_m, req_l, sat, ff_ap, ff_ie, learned_ap, learned_ie = controller_step(
        model, m, settings.controller, state.controller, r, flexion, ref_ap, ref_ie, valid,
        measured_ap, measured_ie,
    )  # fmt: skip

    sequence = plant.sequence[r]
    plant.sequence[r] = sequence + 1
    cmd_m, cmd_l = supervise(
        settings.supervisor, state.supervisor, r, dt_s, req_m, req_l, True, how,
        float(sequence), sequence * dt_s, flexion, measured_ap, measured_ie, missing,
    )  # fmt: skip

    c, s = cos_sin_deg(flexion)
    length_m, length_l = pam_lengths_mm(model.brace, m, c, s, pose_ap, pose_ie)
    medial, lateral, pressure_m, pressure_l, reachable = pam_step_pair(
        model.pam, m, settings.pam, state.pam, r, cmd_m, cmd_l, length_m, length_l, dt_s
    )
    ap, ie, status = step_braced(
        model, m, flexion, force, torque, medial, lateral, pose_ap, pose_ie
    )
    if status != CONVERGED:
        return status
    plant.pose[r, AP] = ap
    plant.pose[r, IE] = ie

    if recorded.shape[1] > 0:
        k = j
        _record(recorded, column_slot, r, BRACED_AP, k, ap)
        _record(recorded, column_slot, r, BRACED_IE, k, ie)
        _record(recorded, column_slot, r, REQUESTED_M, k, req_m)
        _record(recorded, column_slot, r, REQUESTED_L, k, req_l)
        _record(recorded, column_slot, r, SATURATION, k, float(sat))
        _record(recorded, column_slot, r, FEEDFORWARD_AP, k, ff_ap)
        _record(recorded, column_slot, r, FEEDFORWARD_IE, k, ff_ie)
        _record(recorded, column_slot, r, LEARNED_AP, k, learned_ap)
        _record(recorded, column_slot, r, LEARNED_IE, k, learned_ie)
        _record(recorded, column_slot, r, COMMANDED_M, k, cmd_m)
        _record(recorded, column_slot, r, COMMANDED_L, k, cmd_l)
        _record(recorded, column_slot, r, MEDIAL, k, medial)
        _record(recorded, column_slot, r, LATERAL, k, lateral)
        _record(recorded, column_slot, r, PRESSURE_M, k, pressure_m)
        _record(recorded, column_slot, r, PRESSURE_L, k, pressure_l)
        _record(recorded, column_slot, r, REACHABLE, k, 1.0 if reachable else 0.0)
        _record(recorded, column_slot, r, FAULT_KIND, k, float(state.supervisor.fault_kind[r]))
        if column_slot[DEFICIENT_AP] >= 0 or column_slot[DEFICIENT_IE] >= 0:
            knee = model.deficient
            a_ap, w_ap = weights(knee, m, AP, flexion)
            a_ie, w_ie = weights(knee, m, IE, flexion)
            deficient_ap = extended_forward(knee, m, AP, force, a_ap, w_ap)[0]
            deficient_ie = extended_forward(knee, m, IE, torque, a_ie, w_ie)[0]
            _record(recorded, column_slot, r, DEFICIENT_AP, k, deficient_ap)
            _record(recorded, column_slot, r, DEFICIENT_IE, k, deficient_ie)
    return CONVERGED


@kernel_function
def run_samples(model, settings, state, r, inputs, n, recorded, column_slot):
    """Step run ``r`` over input columns ``0 .. n - 1``. Returns the samples done: ``n``, or
    where the plant failed (the run's status then says why and it does not step again)."""
    if state.plant.status[r] != RUNNING:
        return 0
    for j in range(n):
        if loop_sample(model, settings, state, r, inputs, j, recorded, column_slot) != CONVERGED:
            state.plant.status[r] = PLANT_NOT_CONVERGED
            state.plant.status_sample[r] = j
            return j
    return n


@kernel_function
def run_range(model, settings, state, first, last, inputs, n, recorded, column_slot):
    """:func:`run_samples` for runs ``first .. last - 1`` (one task of a parallel batch; the
    GIL is released, so Python threads run such tasks on every core)."""
    for r in range(first, last):
        run_samples(model, settings, state, r, inputs, n, recorded, column_slot)
