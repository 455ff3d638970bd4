"""Compiled controllers: the thesis controller (inverse plant, Arimoto ILC, Appendix E
saturation, Sec. 4.4-4.5) and, chosen per run by ``settings.kind``, the phase-learning
controller (:mod:`kneebrace.kernel.phase_learning`).

The thesis controller, one call per sample, as
:meth:`kneebrace.control.controller.ThesisController.step`:

1. inverse-plant feedforward (Eq. 4.1-4.2), ``F = f(x_ref) - f(x_meas)`` relaxed by ``alpha``
   (:mod:`kneebrace.control.inverse_plant`: ``alpha = 0.5`` is the discrete equivalent of the
   thesis's continuous loop, ``alpha = 1`` the literal Eq. 4.1);
2. two Arimoto ILCs (Eq. 4.3), ``u_{k+1}(t) = u_k(t) + gamma e_k(t + 1)``, optionally clamped to
   what the PAMs can deliver (anti-windup);
3. Eq. 4.4-4.5 split into medial and lateral forces, and the Appendix E state machine that brings
   them into ``[0, f_max]`` keeping the average (``r = 1``), the difference (``r = 0``) or a blend.

Sign conventions are those of :mod:`kneebrace.control.ilc`: ``e_AP = x_braced - x_ref`` (mm),
``e_IE = phi_ref - phi_braced`` (deg). Index 0 of the ``[.., 2]`` arrays is AP, 1 is IE.
"""

from __future__ import annotations

import math

from kneebrace.kernel._jit import code, kernel_function, py_max, py_min
from kneebrace.kernel.inverse_plant import force_difference
from kneebrace.kernel.phase_learning import phase_learning_step

__all__ = [
    "AP",
    "ERROR_STATE",
    "IE",
    "PHASE_LEARNING",
    "THESIS",
    "controller_step",
    "feedforward_step",
    "ilc_bounds",
    "ilc_step",
    "saturation_handler",
    "thesis_step",
]

AP = code(0)
IE = code(1)
#: Appendix E's error branch (only NaN reaches it) and the state of a failed request.
ERROR_STATE = -1
#: Controller kinds (``ControllerSettingsArrays.kind``), in the order of
#: :data:`kneebrace.settings.CONTROLLER_KINDS` reversed by :mod:`kneebrace.kernel.pack`.
THESIS = 0
PHASE_LEARNING = 1


# -- inverse-plant feedforward (Eq. 4.1-4.2) -------------------------------------------------


@kernel_function
def feedforward_step(model, m, settings, state, r, flexion_deg, ref_ap, ref_ie, meas_ap, meas_ie):
    """Relaxed Eq. 4.1-4.2 from last sample's measurement: ``F_k = (1 - alpha) F_{k-1} +
    alpha (f(x_ref) - f(x_meas))`` for AP and IE (``InversePlantFeedforward.step``), N."""
    ff = state.feedforward[r]
    if not settings.inverse_plant[r]:
        ff[AP] = 0.0
        ff[IE] = 0.0
        return 0.0, 0.0
    f_ap = force_difference(model.inverse, m, AP, ref_ap, meas_ap, flexion_deg)
    f_ie = force_difference(model.inverse, m, IE, ref_ie, meas_ie, flexion_deg)
    alpha = settings.relaxation[r]
    ff[AP] = (1.0 - alpha) * ff[AP] + alpha * f_ap
    ff[IE] = (1.0 - alpha) * ff[IE] + alpha * f_ie
    return ff[AP], ff[IE]


# -- Arimoto ILC (Eq. 4.3) ---------------------------------------------------------------------


@kernel_function
def ilc_bounds(settings, r, dof):
    """Anti-windup clamp of the learned signal, N: AP ``[0, f_max]``, IE ``[-f_max, f_max]``."""
    f_max = settings.f_max_n[r]
    return (0.0 if dof == AP else -f_max), f_max


@kernel_function
def ilc_step(settings, state, r, dof, has_error, error):
    """One sample of Eq. 4.3 (``ArimotoILC.step``): credit ``error`` (``e_k(t + 1)``) to the
    sample played last, then return this sample's stored output ``u_k(t)``, N."""
    signal = state.ilc_signal[r, dof]
    pending = state.ilc_pending[r, dof]
    if has_error and pending >= 0:
        gamma = settings.gamma_ap_n_per_mm[r] if dof == AP else settings.gamma_ie_n_per_deg[r]
        updated = signal[pending] + gamma * error
        if settings.anti_windup[r]:
            lo, hi = ilc_bounds(settings, r, dof)
            updated = py_min(py_max(updated, lo), hi)
        signal[pending] = updated
    phase = state.ilc_phase[r, dof]
    output = signal[phase]
    state.ilc_pending[r, dof] = phase
    phase += 1
    if phase == state.ilc_period[r]:
        phase = 0
        state.ilc_iteration[r, dof] += 1
    state.ilc_phase[r, dof] = phase
    return output


# -- Appendix E saturation handler (Eq. 4.4-4.5) -----------------------------------------------


@kernel_function
def _blend(r, f_min, f_max, keep_diff, keep_avg):
    """``(1 - r) keep_diff + r keep_avg`` (exact at r in {0, 1}), clamped to the PAM range."""
    if r == 0.0:
        raw = keep_diff
    elif r == 1.0:
        raw = keep_avg
    else:
        raw = (1 - r) * keep_diff + r * keep_avg
    return py_min(f_max, py_max(f_min, raw))


@kernel_function
def saturation_handler(m_in, l_in, r, f_min, f_max):
    """Appendix E ``StateMachineForceRegulator``: ``(medial_n, lateral_n, state)``.

    The branches in the priority order of the MATLAB ``if/elseif`` chain (the states table of
    :mod:`kneebrace.control.saturation`); the free PAM keeps the average (r = 1), the difference
    (r = 0) or the blend, relative to the saturated one held at ``f_max`` or ``f_min``.
    """
    avg = m_in / 2.0 + l_in / 2.0
    diff = abs(m_in - l_in)
    free_vs_max = _blend(r, f_min, f_max, f_max - diff, avg - abs(f_max - avg))
    free_vs_min = _blend(r, f_min, f_max, f_min + diff, avg + abs(f_min - avg))
    m_ok = f_min <= m_in <= f_max
    l_ok = f_min <= l_in <= f_max
    if m_ok and l_ok:
        return m_in, l_in, 0
    if m_in > f_max and l_ok:
        return f_max, free_vs_max, 1
    if m_in < f_min and l_ok:
        return f_min, free_vs_min, 2
    if m_in > f_max and l_in < f_min:
        if abs(m_in - f_max) >= abs(l_in - f_min):
            return f_max, free_vs_max, 3
        return free_vs_min, f_min, 4
    if l_in > f_max and m_ok:
        return free_vs_max, f_max, 5
    if l_in < f_min and m_ok:
        return free_vs_min, f_min, 6
    if l_in > f_max and m_in < f_min:
        if abs(l_in - f_max) >= abs(m_in - f_min):
            return free_vs_max, f_max, 7
        return f_min, free_vs_min, 8
    if m_in > f_max and l_in > f_max:
        if m_in > l_in:
            return f_max, free_vs_max, 9
        if l_in > m_in:
            return free_vs_max, f_max, 10
        return f_max, f_max, 11
    if m_in < f_min and l_in < f_min:
        if m_in < l_in:
            return f_min, free_vs_min, 12
        if l_in < m_in:
            return free_vs_min, f_min, 13
        return f_min, f_min, 14
    return 0.0, 0.0, ERROR_STATE


# -- the controller (Fig. 4.4) -----------------------------------------------------------------


@kernel_function
def controller_step(
    model, m, settings, state, r, flexion_deg, ref_ap, ref_ie, valid, meas_ap, meas_ie, cmd_m,
    cmd_l,
):  # fmt: skip
    """Requested PAM forces for one sample: the run's controller kind.

    ``cmd_m``, ``cmd_l`` are the forces the supervisor commanded in the previous sample (the
    phase-learning controller learns from the pose they gave; the thesis controller does not
    read them). The phase-learning controller returns its forces with saturation state 0, no
    feedforward and the learned AP and IE parts (Eq. 4.4-4.5 inverted: ``(m + l) / 2``,
    ``m - l``); its ILC phase counter advances without learning (stride hooks, displays).
    """
    if settings.kind[r] == PHASE_LEARNING:
        ilc_step(settings, state, r, AP, False, 0.0)
        ilc_step(settings, state, r, IE, False, 0.0)
        medial, lateral = phase_learning_step(
            model, m, settings, state, r, flexion_deg, ref_ap, ref_ie, valid, meas_ap, meas_ie,
            cmd_m, cmd_l,
        )  # fmt: skip
        return medial, lateral, 0, 0.0, 0.0, 0.5 * (medial + lateral), medial - lateral
    return thesis_step(
        model, m, settings, state, r, flexion_deg, ref_ap, ref_ie, valid, meas_ap, meas_ie
    )


@kernel_function
def thesis_step(model, m, settings, state, r, flexion_deg, ref_ap, ref_ie, valid, meas_ap, meas_ie):
    """Requested PAM forces for one sample (``ThesisController.step``).

    ``valid`` is False when there is no finite measurement: the ILC then plays back without
    learning and the feedforward holds. Returns ``(medial_n, lateral_n, saturation_state,
    feedforward_ap_n, feedforward_ie_n, learned_ap_n, learned_ie_n)``; a non-finite request
    (the reference raises and the loop substitutes NaN) is all NaN with state -1.
    """
    has_error = False
    error_ap = 0.0
    error_ie = 0.0
    previous = state.previous_reference[r]
    if valid:
        if state.has_previous_reference[r]:
            error_ap = meas_ap - previous[AP]  # ilc.ap_learning_error_mm
            error_ie = previous[IE] - meas_ie  # ilc.ie_learning_error_deg
            has_error = True
        ff_ap, ff_ie = feedforward_step(
            model, m, settings, state, r, flexion_deg, ref_ap, ref_ie, meas_ap, meas_ie
        )
    elif settings.inverse_plant[r]:
        ff_ap = state.feedforward[r, AP]
        ff_ie = state.feedforward[r, IE]
    else:
        ff_ap = 0.0
        ff_ie = 0.0
    learned_ap = ilc_step(settings, state, r, AP, has_error, error_ap)
    learned_ie = ilc_step(settings, state, r, IE, has_error, error_ie)
    previous[AP] = ref_ap
    previous[IE] = ref_ie
    state.has_previous_reference[r] = True
    f_ap = ff_ap + learned_ap
    f_ie = ff_ie + learned_ie
    medial_star = f_ap + f_ie / 2.0  # Eq. 4.4
    lateral_star = f_ap - f_ie / 2.0  # Eq. 4.5
    if not (math.isfinite(medial_star) and math.isfinite(lateral_star)):
        nan = math.nan
        return nan, nan, ERROR_STATE, nan, nan, nan, nan
    medial, lateral, sat = saturation_handler(
        medial_star, lateral_star, settings.priority_r[r], 0.0, settings.f_max_n[r]
    )
    return medial, lateral, sat, ff_ap, ff_ie, learned_ap, learned_ie
