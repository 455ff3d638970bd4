"""Compiled PAM actuators: force range, slew rate, and the Daerden-Lefeber pressure (Eq. 2.1-2.2).

Per PAM and sample, as :meth:`kneebrace.actuators.PamActuators.step`: clip the supervised
command to ``[0, f_max]``, move the delivered force towards it by at most ``rise * dt`` up or
``fall * dt`` down (the rate limiter of thesis Sec. 3.4.1 / 5.5; infinite rates = the thesis's
ideal actuator), then ask Eq. 2.2 for the pressure at the PAM's current length. A force the PAM
cannot reach (pressure limit, or contraction where the bracket of Eq. 2.2 is <= 0) is not
delivered: the PAM gives the largest reachable force and the sample is flagged unreachable. The
slew state follows the delivered force.
"""

from __future__ import annotations

from kneebrace.kernel._jit import kernel_function, py_max, py_min

__all__ = [
    "KPA_TO_N_PER_MM2",
    "pam_output_one",
    "pam_step_pair",
    "slew_one",
]

#: kPa * mm^2 to N (``actuators._KPA_TO_N_PER_MM2``).
KPA_TO_N_PER_MM2 = 1e-3


@kernel_function
def pam_output_one(pam, m, command_n, length_mm):
    """Eq. 2.1-2.2 for one PAM: ``(force_n, pressure_kpa, contraction, reachable)``
    (:func:`kneebrace.actuators.pam_output`).

    ``epsilon = (l_0 - l) / l_0``; ``F = A p (a (1 - epsilon)^2 - b)`` with ``A = pi D_0^2 / 4``,
    ``a = 3 / tan^2(theta_0)``, ``b = 1 / sin^2(theta_0)``; a stretched PAM (``epsilon < 0``) is
    evaluated at rest length.
    """
    eps = (pam.rest_length_mm[m] - length_mm) / pam.rest_length_mm[m]
    stretch = 1.0 - py_max(eps, 0.0)
    gain = (
        pam.area_mm2[m]
        * KPA_TO_N_PER_MM2
        * (pam.bracket_a[m] * (stretch * stretch) - pam.bracket_b[m])
    )
    if gain <= 0:
        return 0.0, 0.0, eps, command_n == 0.0
    max_pressure = pam.max_pressure_kpa[m]
    capacity = gain * max_pressure
    force = py_min(command_n, capacity)
    return force, py_min(force / gain, max_pressure), eps, command_n <= capacity * (1 + 1e-12)


@kernel_function
def slew_one(settings, r, command_n, before_n, dt_s):
    """The rate limiter for one PAM (:meth:`kneebrace.actuators.SlewLimiter.step`): the slewed
    force, N."""
    f_max = settings.f_max_n[r]
    rise = settings.rise_rate_n_per_s[r] * dt_s
    fall = settings.fall_rate_n_per_s[r] * dt_s
    snap = 1e-9 * f_max  # rounding of rate * dt must not cost an extra sample
    target = py_min(py_max(command_n, 0.0), f_max)
    slewed = before_n + py_min(py_max(target - before_n, -fall), rise)
    if abs(target - slewed) <= snap:
        slewed = target
    return slewed


@kernel_function
def pam_step_pair(pam_model, m, settings, state, supervisor, r, length_m, length_l, dt_s):
    """Both PAMs for one sample, driven by the supervisor's output and nothing else:
    ``(taken, medial_n, lateral_n, medial_kpa, lateral_kpa, reachable)``.

    The command is ``supervisor.output_n[r]``, the force the supervisor issued for this sample
    (there is no force parameter). It is taken only if the supervisor has issued exactly one
    command since the PAMs last stepped (``supervisor.sample_index[r]`` is one more than
    ``state.commands_taken[r]``); otherwise ``taken`` is False and nothing changes: a loop that
    skips the supervisor, or steps the PAMs twice on one command, is refused (the kernel's form
    of :class:`kneebrace.safety.SupervisedCommand` and ``ActuatorPath.accept``).
    ``state.delivered_n[r]`` is the slew state; it becomes the delivered forces.
    """
    issued = supervisor.sample_index[r]
    if issued != state.commands_taken[r] + 1:
        return False, 0.0, 0.0, 0.0, 0.0, False
    state.commands_taken[r] = issued
    slewed_m = slew_one(settings, r, supervisor.output_n[r, 0], state.delivered_n[r, 0], dt_s)
    slewed_l = slew_one(settings, r, supervisor.output_n[r, 1], state.delivered_n[r, 1], dt_s)
    force_m, pressure_m, _, reach_m = pam_output_one(pam_model, m, slewed_m, length_m)
    force_l, pressure_l, _, reach_l = pam_output_one(pam_model, m, slewed_l, length_l)
    state.delivered_n[r, 0] = force_m
    state.delivered_n[r, 1] = force_l
    return True, force_m, force_l, pressure_m, pressure_l, reach_m and reach_l
