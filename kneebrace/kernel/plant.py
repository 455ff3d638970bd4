"""Compiled static plant: the braced ACL-deficient knee's equilibrium (thesis Ch. 3, Sec. 3.1).

For every sample the tibia sits where the knee's laxity balances the external load plus the brace
load, ``x = X(F_ext + F_brace(x, phi))`` and ``phi = PHI(T_ext + T_brace(x, phi))``. The 2x2
system is solved by Newton's method on ``r = (x - X(.), phi - PHI(.))`` with the Jacobian from the
laxity compliances and the brace's analytic pose derivatives, warm-started from the previous
sample's pose, exactly as :meth:`kneebrace.reference_loop.ReferencePlant.step_braced` (the
vectorised :meth:`kneebrace.plant.KneeBracePlant.solve_braced` reaches the same equilibrium).
"""

from __future__ import annotations

import math

from kneebrace.kernel._jit import kernel_function
from kneebrace.kernel.brace import brace_loads_with_derivatives, cos_sin_deg
from kneebrace.kernel.laxity import AP, IE, extended_forward, weights

__all__ = [
    "CONVERGED",
    "NOT_CONVERGED",
    "step_braced",
    "unbraced_pose",
]

#: Status codes of a plant solve (0 = converged).
CONVERGED = 0
NOT_CONVERGED = 1


@kernel_function
def unbraced_pose(model, m, flexion_deg, ap_force_n, ie_torque_nmm):
    """The deficient knee without the brace: ``(ap_mm, ie_deg)`` (Newton's starting point)."""
    knee = model.deficient
    a_ap, w_ap = weights(knee, m, AP, flexion_deg)
    a_ie, w_ie = weights(knee, m, IE, flexion_deg)
    x = extended_forward(knee, m, AP, ap_force_n, a_ap, w_ap)[0]
    phi = extended_forward(knee, m, IE, ie_torque_nmm, a_ie, w_ie)[0]
    return x, phi


@kernel_function
def step_braced(model, m, flexion_deg, ap_force_n, ie_torque_nmm, f_medial_n, f_lateral_n, x, phi):
    """Equilibrium ``(ap_mm, ie_deg, status, ap_load_n, ie_load_nmm)`` of the braced knee,
    started from ``(x, phi)``; the loads are the knee's total (external plus brace) at the last
    Newton evaluation, what the laxity curves were evaluated at.

    Stops when both residuals are below the plant's tolerances, or after a Newton step below
    ``quadratic_step`` (the residual is then of order step^2, below the tolerances). ``status`` is
    :data:`NOT_CONVERGED` after ``max_iterations`` (the reference raises RuntimeError there).
    """
    newton = model.newton
    tolerance_mm = newton.tolerance_mm[m]
    tolerance_deg = newton.tolerance_deg[m]
    quadratic_step = newton.quadratic_step[m]
    knee = model.deficient
    c, s = cos_sin_deg(flexion_deg)  # what is constant over the sample is evaluated once
    a_ap, w_ap = weights(knee, m, AP, flexion_deg)
    a_ie, w_ie = weights(knee, m, IE, flexion_deg)
    for _ in range(newton.max_iterations[m]):
        brace_ap, brace_ie, dap_dap, dap_die, die_dap, die_die = brace_loads_with_derivatives(
            model.brace, m, c, s, x, phi, f_medial_n, f_lateral_n
        )
        load_ap = ap_force_n + brace_ap
        load_ie = ie_torque_nmm + brace_ie
        x_new, cx, _ = extended_forward(knee, m, AP, load_ap, a_ap, w_ap)
        phi_new, cphi, _ = extended_forward(knee, m, IE, load_ie, a_ie, w_ie)
        r1 = x - x_new
        r2 = phi - phi_new
        if abs(r1) < tolerance_mm and abs(r2) < tolerance_deg:
            return x, phi, CONVERGED, load_ap, load_ie
        j11 = 1.0 - cx * dap_dap
        j12 = -cx * dap_die
        j21 = -cphi * die_dap
        j22 = 1.0 - cphi * die_die
        det = j11 * j22 - j12 * j21
        dx = (j22 * r1 - j12 * r2) / det
        dphi = (-j21 * r1 + j11 * r2) / det
        x -= dx
        phi -= dphi
        if abs(dx) < quadratic_step and abs(dphi) < quadratic_step:
            return x, phi, CONVERGED, load_ap, load_ie
    return x, phi, NOT_CONVERGED, math.nan, math.nan
