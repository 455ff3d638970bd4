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
   r-weighted absolute error ``w_AP |e_AP + J_AP d| + w_IE |e_IE + J_IE d|`` over the box
   ``f + d in [-margin, f_max + margin]^2`` (exact: the minimum of a convex piecewise-linear
   function over a rectangle lies on a vertex of the lines ``e + J d = 0`` and the box, which
   are enumerated). The correction ``d`` is added to the phase bins around the previous sample's
   phase with a triangular weight across phase (the smoothing) and a gain that decays with the
   strides learned; the memory is clipped to ``[-margin, f_max + margin]`` (anti-windup).
2. **Estimate the gait phase** from the measured flexion only: the phase advances at the
   estimated cadence and is re-anchored where flexion crosses the middle of its range upward
   (swing onset) and downward (late swing), with hysteresis; the cadence is the smoothed time
   between upward crossings. Without crossings (a fixed flexion) the phase runs at the nominal
   period given to the loop.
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
    "ANCHOR_BLEND",
    "CADENCE_BLEND",
    "DECAY_START_STRIDES",
    "DECAY_STRIDES",
    "GAIN_FLOOR",
    "HALF_WIDTH_BINS",
    "HYSTERESIS",
    "LEARNING_SCALE",
    "MARGIN_N",
    "MIN_FLEXION_RANGE_DEG",
    "N_BINS",
    "RANGE_LEAK_PER_STRIDE",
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
#: Per-stride learning at learning speed 1: the share of a correction learned in one stride is
#: about ``1 - exp(-LEARNING_SCALE * speed)``.
LEARNING_SCALE = 3.0
#: Strides learned at full gain, then the gain decays as ``1 / (1 + (k - start) / DECAY)``...
DECAY_START_STRIDES = 3.0
DECAY_STRIDES = 3.0
#: ... down to this share of it.
GAIN_FLOOR = 0.15
#: Flexion must span this much before its crossings are used as phase anchors, deg.
MIN_FLEXION_RANGE_DEG = 15.0
#: Hysteresis of a crossing, share of the flexion range either side of its middle.
HYSTERESIS = 0.15
#: The tracked flexion extremes relax towards each other by this share of the range per stride.
RANGE_LEAK_PER_STRIDE = 0.02
#: Weight of a new stride time in the cadence estimate.
CADENCE_BLEND = 0.5
#: Weight of a new observation in the late-swing anchor's phase.
ANCHOR_BLEND = 0.2

UP = 0
DOWN = 1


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
                if abs(a2) > 1e-12:
                    d2 = -(e + a1 * d1) / a2
                    ok = lo2 <= d2 <= hi2
                else:
                    ok = False
            else:  # d2 fixed
                d2 = lo2 if edge == 2 else hi2
                if abs(a1) > 1e-12:
                    d1 = -(e + a2 * d2) / a1
                    ok = lo1 <= d1 <= hi1
                else:
                    ok = False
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
    lo = -MARGIN_N
    hi = f_max + MARGIN_N
    d1, d2 = target_step(
        w_ap, w_ie, meas_ap - ref_ap, meas_ie - ref_ie, j11, j12, j21, j22,
        lo - cmd_m, hi - cmd_m, lo - cmd_l, hi - cmd_l,
    )  # fmt: skip
    memory = state.phase_memory[r]
    n_bins = memory.shape[1]
    strides = float(state.phase_strides[r])
    decay = 1.0
    if strides > DECAY_START_STRIDES:
        decay = py_max(GAIN_FLOOR, 1.0 / (1.0 + (strides - DECAY_START_STRIDES) / DECAY_STRIDES))
    # Sum of the triangular weights one bin collects over a stride: samples per bin x half-width.
    per_stride = HALF_WIDTH_BINS / (state.phase_rate[r] * n_bins)
    gain = py_min(1.0, LEARNING_SCALE * settings.learning_speed[r] * decay / per_stride)
    q = state.phase_pending[r] * n_bins - 0.5
    first = int(math.ceil(q - HALF_WIDTH_BINS))
    last = int(math.floor(q + HALF_WIDTH_BINS))
    for i in range(first, last + 1):
        w = 1.0 - abs(i - q) / HALF_WIDTH_BINS
        if w <= 0.0:
            continue
        b = i % n_bins
        memory[0, b] = py_min(py_max(memory[0, b] + gain * w * d1, lo), hi)
        memory[1, b] = py_min(py_max(memory[1, b] + gain * w * d2, lo), hi)
    return True


@kernel_function
def _advance_phase(state, r, flexion_deg):
    """This sample's gait phase from the measured flexion (see the module docstring)."""
    n = state.phase_samples[r]
    state.phase_samples[r] = n + 1
    extremes = state.phase_flexion_range[r]
    if n == 0:
        extremes[0] = flexion_deg
        extremes[1] = flexion_deg
        return state.phase_value[r]
    rate = state.phase_rate[r]
    old = state.phase_value[r]
    phase = _wrap(old + rate)
    leak = RANGE_LEAK_PER_STRIDE * rate * (extremes[1] - extremes[0])
    extremes[0] = py_min(flexion_deg, extremes[0] + leak)
    extremes[1] = py_max(flexion_deg, extremes[1] - leak)
    spread = extremes[1] - extremes[0]
    middle = 0.5 * (extremes[0] + extremes[1])
    band = HYSTERESIS * spread
    nominal = 1.0 / state.phase_nominal_rate[r]
    if spread >= MIN_FLEXION_RANGE_DEG and n >= nominal:
        if not state.phase_armed[r]:
            state.phase_armed[r] = True
            state.phase_above[r] = flexion_deg > middle
        elif not state.phase_above[r] and flexion_deg > middle + band:
            state.phase_above[r] = True
            last_up = state.phase_last_up[r]
            if last_up >= 0:
                stride = float(n - last_up)
                if 0.5 * nominal <= stride <= 2.0 * nominal:
                    period = 1.0 / rate
                    rate = 1.0 / (period + CADENCE_BLEND * (stride - period))
                    state.phase_rate[r] = rate
            state.phase_last_up[r] = n
            if state.phase_has_anchor[r, UP]:
                phase = state.phase_anchor[r, UP]
            else:
                state.phase_anchor[r, UP] = phase
                state.phase_has_anchor[r, UP] = True
        elif state.phase_above[r] and flexion_deg < middle - band:
            state.phase_above[r] = False
            if state.phase_has_anchor[r, DOWN]:
                anchor = _wrap(
                    state.phase_anchor[r, DOWN]
                    + ANCHOR_BLEND * _wrapped_difference(phase, state.phase_anchor[r, DOWN])
                )
                state.phase_anchor[r, DOWN] = anchor
                phase = anchor
            else:
                state.phase_anchor[r, DOWN] = phase
                state.phase_has_anchor[r, DOWN] = True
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
    state.phase_previous_flexion[r] = flexion_deg
    state.previous_reference[r, AP] = ref_ap
    state.previous_reference[r, IE] = ref_ie
    return medial, lateral
