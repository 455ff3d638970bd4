"""Compiled phase-learning controller: gait phase from flexion, the two PAM forces learned per
phase bin by a box-constrained, r-weighted Gauss-Newton step on the controller's knee model.

Not in the thesis (``docs/controller.md``, "The phase-learning controller"). Per sample, for run
``r`` (:func:`phase_learning_step`):

1. **Learn** from the measurement, which shows the knee under the forces commanded in the
   previous sample: the controller's model (its own laxity tables and brace geometry, packed as
   ``model.control_deficient`` / ``model.control_brace``) gives the local Jacobian ``J`` of the
   pose with respect to the two PAM forces at the measured pose (implicit differentiation of the
   static equilibrium, the same terms as the plant's Newton step, with the knee's compliance at
   the load that holds it at the measured pose). The target is the minimum of the linearised,
   r-weighted absolute error ``w_AP |e_AP + J_AP d| + w_IE |e_IE + J_IE d|`` over the
   actuator's box ``f + d in [0, f_max]^2`` (exact: the minimum of a convex piecewise-linear
   function over a rectangle lies on a vertex of the lines ``e + J d = 0`` and the box, which
   are enumerated); a target on a bound is learned as the margin beyond it. The correction
   ``d`` is added to the phase bins around the previous sample's
   phase with a triangular weight across phase (the smoothing) and a gain that decays with the
   strides learned; the memory is clipped to ``[-margin, f_max + margin]`` (anti-windup).
2. **Estimate the gait phase** from the measured flexion only: over the first stride the phase
   runs at the nominal period given to the loop and the flexion seen is written into a template
   (flexion per phase bin); from then on the phase advances at the estimated cadence and a
   phase-locked loop pulls it towards the template point that matches the measured flexion
   (innovation times slope over slope squared plus a floor: no correction where flexion is flat,
   none at a fixed flexion), the cadence following the corrections; the template follows the
   measured flexion slowly.
3. **Output** the memory interpolated at the phase, clipped to ``[0, f_max]``.

``w_AP = max(r, floor) / S_AP`` and ``w_IE = max(1 - r, floor) / S_IE``, where ``S`` is the
running mean absolute error the unbraced knee would have (the controller's model unloads the
measured pose by the commanded brace load), so the weights are those of Eq. 5.1's recoveries.
"""

from __future__ import annotations

import math

from kneebrace.kernel._jit import kernel_function, py_max, py_min
from kneebrace.kernel.brace import (
    LATERAL,
    MEDIAL,
    brace_loads_with_derivatives,
    cos_sin_deg,
    pam_line,
)
from kneebrace.kernel.laxity import AP, IE, disp_inverse, extended_forward, weights

__all__ = [
    "CADENCE_GAIN",
    "DECAY_START_STRIDES",
    "DECAY_STRIDES",
    "ERROR_FILTER",
    "GAIN_FLOOR",
    "HALF_WIDTH_BINS",
    "LEARNING_SCALE",
    "MARGIN_N",
    "MAX_CORRECTION",
    "MAX_LEAD_STRIDES",
    "N_BINS",
    "PHASE_GAIN",
    "SLOPE_FLOOR",
    "TEMPLATE_GAIN",
    "WEIGHT_FLOOR",
    "learn",
    "phase_learning_step",
    "phase_output",
    "target_step",
]

#: Phase bins of the learned memory over one stride.
N_BINS = 250
#: Half-width of the triangular smoothing of an update across phase, bins.
HALF_WIDTH_BINS = 3.0
#: The learned memory may go this far beyond [0, f_max], N (the output is clipped to [0, f_max]).
MARGIN_N = 2.0
#: Weight of the other DOF at r = 1 or r = 0 (ties broken towards it), as the oracle's.
WEIGHT_FLOOR = 1e-3
#: Weight of a new sample in the low-passed learning error (an exponential average whose mean
#: delay, ``(1 - a) / a`` samples, is taken off the phase it is credited to).
ERROR_FILTER = 0.4
#: The longest a slew-limited force change is learned ahead of the error it causes, strides.
MAX_LEAD_STRIDES = 0.15
#: Per-stride learning at learning speed 1: the share of a correction learned in one stride is
#: about ``1 - exp(-LEARNING_SCALE * speed)``.
LEARNING_SCALE = 3.0
#: Strides learned at full gain, then the gain decays as ``1 / (1 + (k - start) / DECAY)``...
DECAY_START_STRIDES = 3.0
DECAY_STRIDES = 3.0
#: ... down to this share of it.
GAIN_FLOOR = 0.03
#: Phase-locked loop on the flexion template: share of the phase error (innovation over slope)
#: corrected per sample, ...
PHASE_GAIN = 0.2
#: ... the slope (deg per stride) below which the correction fades (flat flexion says little),
SLOPE_FLOOR = 30.0
#: ... the largest correction per sample, in samples of phase,
MAX_CORRECTION = 0.5
#: ... and the cadence's share of a correction (per unit phase and rate).
CADENCE_GAIN = 0.5
#: How fast the template follows the measured flexion once it covers a stride (per sample).
TEMPLATE_GAIN = 0.0


@kernel_function
def _wrap(phase):
    """``phase`` in [0, 1)."""
    wrapped = phase - math.floor(phase)
    return 0.0 if wrapped >= 1.0 else wrapped


@kernel_function
def _wrapped_difference(a, b):
    """``a - b`` as the shortest signed way around the cycle, in [-0.5, 0.5)."""
    return _wrap(a - b + 0.5) - 0.5


@kernel_function
def phase_output(memory, n_bins, phase, side):
    """The learned force of PAM ``side`` (0 medial, 1 lateral) at ``phase``: periodic linear
    interpolation between bin centres, N."""
    q = phase * n_bins - 0.5
    i0 = int(math.floor(q))
    w = q - i0
    a = i0 % n_bins
    b = (i0 + 1) % n_bins
    return (1.0 - w) * memory[side, a] + w * memory[side, b]


@kernel_function
def _cost(w_ap, w_ie, e_ap, e_ie, j11, j12, j21, j22, d1, d2):
    return w_ap * abs(e_ap + j11 * d1 + j12 * d2) + w_ie * abs(e_ie + j21 * d1 + j22 * d2)


@kernel_function
def _on_line(e, a_fixed, a_free, fixed, lo, hi):
    """The free coordinate on the zero line ``e + a_fixed fixed + a_free free = 0`` and whether
    it lies in ``[lo, hi]``."""
    if abs(a_free) > 1e-12:
        free = -(e + a_fixed * fixed) / a_free
        return free, lo <= free <= hi
    return 0.0, False


@kernel_function
def target_step(w_ap, w_ie, e_ap, e_ie, j11, j12, j21, j22, lo1, hi1, lo2, hi2):
    """``(d1, d2)`` minimising ``w_ap |e_ap + J_1 d| + w_ie |e_ie + J_2 d|`` over the box
    ``[lo1, hi1] x [lo2, hi2]`` (which contains 0): the best of the box corners, the crossings
    of each zero line ``e + J_i d = 0`` with the box edges and the lines' intersection."""
    best1 = 0.0
    best2 = 0.0
    best = _cost(w_ap, w_ie, e_ap, e_ie, j11, j12, j21, j22, 0.0, 0.0)
    for k in range(13):
        ok = True
        d1 = 0.0
        d2 = 0.0
        if k < 4:  # corners
            d1 = lo1 if k % 2 == 0 else hi1
            d2 = lo2 if k < 2 else hi2
        elif k < 12:  # a zero line on an edge
            line = (k - 4) // 4
            edge = (k - 4) % 4
            e = e_ap if line == 0 else e_ie
            a1 = j11 if line == 0 else j21
            a2 = j12 if line == 0 else j22
            if edge < 2:  # d1 fixed
                d1 = lo1 if edge == 0 else hi1
                d2, ok = _on_line(e, a1, a2, d1, lo2, hi2)
            else:  # d2 fixed
                d2 = lo2 if edge == 2 else hi2
                d1, ok = _on_line(e, a2, a1, d2, lo1, hi1)
        else:  # both zero lines
            det = j11 * j22 - j12 * j21
            scale = abs(j11 * j22) + abs(j12 * j21)
            if abs(det) > 1e-9 * scale and scale > 0.0:
                d1 = (-e_ap * j22 + j12 * e_ie) / det
                d2 = (j21 * e_ap - j11 * e_ie) / det
                ok = lo1 <= d1 <= hi1 and lo2 <= d2 <= hi2
            else:
                ok = False
        if ok:
            cost = _cost(w_ap, w_ie, e_ap, e_ie, j11, j12, j21, j22, d1, d2)
            if cost < best:
                best = cost
                best1 = d1
                best2 = d2
    return best1, best2


@kernel_function
def _jacobian(model, m, flexion_deg, ap_mm, ie_deg, f_medial, f_lateral):
    """The controller model's pose sensitivity to the two PAM forces at a measured pose:
    ``(j11, j12, j21, j22, external_ap_n, external_ie_nmm)``, rows AP (mm/N) and IE (deg/N),
    columns medial and lateral; the external loads are what the model says the knee carries
    besides the brace."""
    knee = model.control_deficient
    brace = model.control_brace
    load_ap = disp_inverse(knee, m, AP, ap_mm, flexion_deg)
    load_ie = disp_inverse(knee, m, IE, ie_deg, flexion_deg)
    a_ap, w_ap = weights(knee, m, AP, flexion_deg)
    a_ie, w_ie = weights(knee, m, IE, flexion_deg)
    c_ap = extended_forward(knee, m, AP, load_ap, a_ap, w_ap)[1]
    c_ie = extended_forward(knee, m, IE, load_ie, a_ie, w_ie)[1]
    c, s = cos_sin_deg(flexion_deg)
    brace_ap, brace_ie, dap_dap, dap_die, die_dap, die_die = brace_loads_with_derivatives(
        brace, m, c, s, ap_mm, ie_deg, f_medial, f_lateral
    )
    cp, sp = cos_sin_deg(ie_deg)
    ux_m, uy_m, _, wx_m, wy_m = pam_line(brace, m, c, s, cp, sp, ap_mm, MEDIAL)
    ux_l, uy_l, _, wx_l, wy_l = pam_line(brace, m, c, s, cp, sp, ap_mm, LATERAL)
    uw_m = ux_m * wx_m + uy_m * wy_m
    uw_l = ux_l * wx_l + uy_l * wy_l
    a11 = 1.0 - c_ap * dap_dap
    a12 = -c_ap * dap_die
    a21 = -c_ie * die_dap
    a22 = 1.0 - c_ie * die_die
    det = a11 * a22 - a12 * a21
    b11 = c_ap * ux_m
    b12 = c_ap * ux_l
    b21 = c_ie * uw_m
    b22 = c_ie * uw_l
    j11 = (a22 * b11 - a12 * b21) / det
    j12 = (a22 * b12 - a12 * b22) / det
    j21 = (-a21 * b11 + a11 * b21) / det
    j22 = (-a21 * b12 + a11 * b22) / det
    return j11, j12, j21, j22, load_ap - brace_ap, load_ie - brace_ie


@kernel_function
def _unbraced_error(model, m, flexion_deg, external_ap, external_ie, ref_ap, ref_ie):
    """``|x - x_ref|`` of the unbraced knee under the external loads (controller's model)."""
    knee = model.control_deficient
    a_ap, w_ap = weights(knee, m, AP, flexion_deg)
    a_ie, w_ie = weights(knee, m, IE, flexion_deg)
    x = extended_forward(knee, m, AP, external_ap, a_ap, w_ap)[0]
    phi = extended_forward(knee, m, IE, external_ie, a_ie, w_ie)[0]
    return abs(x - ref_ap), abs(phi - ref_ie)


@kernel_function
def _beyond_bound(cmd, d, f_max, lo, hi):
    """The step ``d`` from ``cmd``, moved to the margin where ``cmd + d`` is on a bound."""
    target = cmd + d
    if target <= 1e-9:
        return lo - cmd
    if target >= f_max - 1e-9:
        return hi - cmd
    return d


@kernel_function
def learn(model, m, settings, state, r, meas_ap, meas_ie, cmd_m, cmd_l):
    """Credit the measurement (under the commanded ``cmd_m``, ``cmd_l``) to the phase of the
    previous sample (see the module docstring). Returns False if nothing was learned (no
    previous sample, or a non-finite model step)."""
    if state.phase_pending[r] < 0.0:
        return False
    flexion = state.phase_previous_flexion[r]
    ref_ap = state.previous_reference[r, AP]
    ref_ie = state.previous_reference[r, IE]
    j11, j12, j21, j22, ext_ap, ext_ie = _jacobian(
        model, m, flexion, meas_ap, meas_ie, cmd_m, cmd_l
    )
    if not (
        math.isfinite(j11) and math.isfinite(j12) and math.isfinite(j21) and math.isfinite(j22)
    ):
        return False
    def_ap, def_ie = _unbraced_error(model, m, flexion, ext_ap, ext_ie, ref_ap, ref_ie)
    scale = state.phase_error_scale[r]
    if math.isfinite(def_ap) and math.isfinite(def_ie):
        scale[AP] += def_ap
        scale[IE] += def_ie
        state.phase_scale_count[r] += 1
    count = py_max(1.0, float(state.phase_scale_count[r]))
    s_ap = scale[AP] / count + 1e-6
    s_ie = scale[IE] / count + 1e-6
    priority = settings.priority_r[r]
    w_ap = py_max(priority, WEIGHT_FLOOR) / s_ap
    w_ie = py_max(1.0 - priority, WEIGHT_FLOOR) / s_ie
    f_max = settings.f_max_n[r]
    # The learning error, low-passed against sensor noise; credited to the phase of its mean
    # delay (below).
    filtered = state.phase_filtered_error[r]
    if state.phase_scale_count[r] <= 1:
        filtered[AP] = meas_ap - ref_ap
        filtered[IE] = meas_ie - ref_ie
    else:
        filtered[AP] += ERROR_FILTER * (meas_ap - ref_ap - filtered[AP])
        filtered[IE] += ERROR_FILTER * (meas_ie - ref_ie - filtered[IE])
    e_ap = filtered[AP]
    e_ie = filtered[IE]
    d1, d2 = target_step(
        w_ap, w_ie, e_ap, e_ie, j11, j12, j21, j22,
        -cmd_m, f_max - cmd_m, -cmd_l, f_max - cmd_l,
    )  # fmt: skip
    # A target on the actuator's bound is learned as the margin beyond it, so that a saturated
    # stretch of the memory stays saturated under the smoothing (anti-windup: never further).
    lo = -MARGIN_N
    hi = f_max + MARGIN_N
    d1 = _beyond_bound(cmd_m, d1, f_max, lo, hi)
    d2 = _beyond_bound(cmd_l, d2, f_max, lo, hi)
    memory = state.phase_memory[r]
    n_bins = memory.shape[1]
    strides = float(state.phase_strides[r])
    decay = 1.0
    if strides > DECAY_START_STRIDES:
        decay = py_max(GAIN_FLOOR, 1.0 / (1.0 + (strides - DECAY_START_STRIDES) / DECAY_STRIDES))
    # Sum of the triangular weights one bin collects over a stride: samples per bin x half-width.
    per_stride = HALF_WIDTH_BINS / (state.phase_rate[r] * n_bins)
    gain = py_min(1.0, LEARNING_SCALE * settings.learning_speed[r] * decay / per_stride)
    rate = state.phase_rate[r]
    delay = (1.0 - ERROR_FILTER) / ERROR_FILTER * rate
    previous_request = state.phase_previous_request[r]
    previous_command = state.phase_previous_command[r]
    for side in range(2):
        cmd = cmd_m if side == 0 else cmd_l
        d = d1 if side == 0 else d2
        # Slow PAMs: where the command is still slewing towards the request in the direction
        # the step wants, the change has to start earlier, by the samples the PAM needs to
        # cover the step at the rate it is moving.
        lead = 0.0
        moving = abs(cmd - previous_command[side])
        behind = previous_request[side] - cmd
        if moving > 1e-9 and behind * d > 0.0 and abs(behind) > moving:
            lead = py_min(abs(d) / moving, MAX_LEAD_STRIDES / rate)
        q = _wrap(state.phase_pending[r] - delay - lead * rate) * n_bins - 0.5
        first = int(math.ceil(q - HALF_WIDTH_BINS))
        last = int(math.floor(q + HALF_WIDTH_BINS))
        for i in range(first, last + 1):
            w = 1.0 - abs(i - q) / HALF_WIDTH_BINS
            if w <= 0.0:
                continue
            b = i % n_bins
            memory[side, b] = py_min(py_max(memory[side, b] + gain * w * d, lo), hi)
        previous_command[side] = cmd
    return True


@kernel_function
def _template_update(template, n_bins, phase, flexion_deg, gain):
    """Move the template's two bins around ``phase`` towards ``flexion_deg`` (weights of the
    linear interpolation times ``gain``)."""
    q = phase * n_bins - 0.5
    i0 = int(math.floor(q))
    w = q - i0
    a = i0 % n_bins
    b = (i0 + 1) % n_bins
    template[a] += gain * (1.0 - w) * (flexion_deg - template[a])
    template[b] += gain * w * (flexion_deg - template[b])


@kernel_function
def _advance_phase(state, r, flexion_deg):
    """This sample's gait phase from the measured flexion (see the module docstring): the
    phase advances at the estimated cadence and is pulled towards the point of the learned
    flexion template that matches the measurement (a phase-locked loop whose error is the
    flexion innovation over the template's slope), which also corrects the cadence."""
    n = state.phase_samples[r]
    state.phase_samples[r] = n + 1
    template = state.phase_template[r]
    n_bins = template.shape[0]
    if n == 0:
        template[:] = flexion_deg
        return state.phase_value[r]
    rate = state.phase_rate[r]
    old = state.phase_value[r]
    phase = _wrap(old + rate)
    nominal = state.phase_nominal_rate[r]
    if not state.phase_armed[r]:
        # The first stride at the nominal period writes the template.
        _template_update(template, n_bins, phase, flexion_deg, 1.0)
        if n * nominal >= 1.0:
            state.phase_armed[r] = True
    else:
        q = phase * n_bins - 0.5
        i0 = int(math.floor(q))
        w = q - i0
        a = i0 % n_bins
        b = (i0 + 1) % n_bins
        expected = (1.0 - w) * template[a] + w * template[b]
        slope = (template[b] - template[a]) * n_bins  # deg per stride
        innovation = flexion_deg - expected
        correction = PHASE_GAIN * innovation * slope / (slope * slope + SLOPE_FLOOR * SLOPE_FLOOR)
        correction = py_min(py_max(correction, -MAX_CORRECTION * rate), MAX_CORRECTION * rate)
        phase = _wrap(phase + correction)
        rate = py_min(
            py_max(rate + CADENCE_GAIN * rate * correction, 0.8 * nominal), 1.25 * nominal
        )
        state.phase_rate[r] = rate
        _template_update(template, n_bins, phase, flexion_deg, TEMPLATE_GAIN)
    step = phase - old
    if step < -0.5:
        state.phase_strides[r] += 1
    elif step > 0.5:
        state.phase_strides[r] -= 1
    state.phase_value[r] = phase
    return phase


@kernel_function
def phase_learning_step(
    model, m, settings, state, r, flexion_deg, ref_ap, ref_ie, valid, meas_ap, meas_ie, cmd_m,
    cmd_l,
):  # fmt: skip
    """Requested ``(medial_n, lateral_n)`` of one sample (see the module docstring).

    ``valid`` is False when there is no finite measurement: nothing is learned and the memory is
    played back. ``cmd_m``, ``cmd_l`` are the forces the supervisor commanded in the previous
    sample (what the measured pose was under); ``flexion_deg`` is the measured flexion.
    """
    if valid:
        learn(model, m, settings, state, r, meas_ap, meas_ie, cmd_m, cmd_l)
    phase = _advance_phase(state, r, flexion_deg)
    memory = state.phase_memory[r]
    n_bins = memory.shape[1]
    f_max = settings.f_max_n[r]
    medial = py_min(py_max(phase_output(memory, n_bins, phase, 0), 0.0), f_max)
    lateral = py_min(py_max(phase_output(memory, n_bins, phase, 1), 0.0), f_max)
    state.phase_pending[r] = phase
    state.phase_previous_request[r, 0] = medial
    state.phase_previous_request[r, 1] = lateral
    state.phase_previous_flexion[r] = flexion_deg
    state.previous_reference[r, AP] = ref_ap
    state.previous_reference[r, IE] = ref_ie
    return medial, lateral
