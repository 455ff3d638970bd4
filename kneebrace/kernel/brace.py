"""Compiled brace geometry: the two PAM lines of action and the loads they put on the tibia.

Thesis Sec. 3.4.2, in the frames of :mod:`kneebrace.geometry` (the module docstring there has the
drawing): each PAM is a straight line from a femur-cuff point to a tibia-cuff point, the medial
one at ``+y``, the lateral one its mirror image. Working in the flexed, untranslated tibia frame B
keeps the AP axis at ``e_x`` and the long axis at ``e_z``. A PAM of tension ``f`` with unit pull
``u``, length ``l`` and ``w = dp/dpsi`` (the tibia point's velocity per radian of IE rotation)
contributes ``f u_x`` to the AP force, ``f u.w`` to the IE torque, and the analytic pose
derivatives of :func:`kneebrace.geometry.brace_loads_with_derivatives`. Geometry constants come
from :class:`~kneebrace.kernel.pack.BraceArrays` (one row per model ``m``).
"""

from __future__ import annotations

import math

from kneebrace.kernel._jit import kernel_function

__all__ = [
    "DEG",
    "LATERAL",
    "MEDIAL",
    "brace_loads_with_derivatives",
    "cos_sin_deg",
    "pam_lengths_mm",
    "pam_line",
]

#: Degrees to radians, the same float as ``kneebrace.geometry._DEG``.
DEG = math.pi / 180.0
MEDIAL = 1.0
LATERAL = -1.0


@kernel_function
def pam_line(brace, m, c, s, cp, sp, ap_mm, side):
    """One PAM line ``(u_x, u_y, length_mm, w_x, w_y)``
    (:meth:`kneebrace.reference_loop.ReferencePlant.lines`).

    ``c, s`` are cos/sin of flexion, ``cp, sp`` of IE rotation; ``side`` is :data:`MEDIAL` or
    :data:`LATERAL`. The length is NaN if the line has (numerically) zero length.
    """
    xf = brace.femur_anterior_mm[m]
    zf = brace.femur_proximal_mm[m]
    xt = brace.tibia_anterior_mm[m]
    zt = -brace.tibia_distal_mm[m]
    femur_bx = c * xf - s * zf - ap_mm  # femur point relative to the translated long axis
    dz = s * xf + c * zf - zt
    yf = side * brace.femur_half_width_mm[m]
    yt = side * brace.tibia_half_width_mm[m]
    rx = cp * xt - sp * yt  # tibia point relative to the long axis
    ry = sp * xt + cp * yt
    dx = femur_bx - rx
    dy = yf - ry
    length = math.sqrt(dx * dx + dy * dy + dz * dz)
    if length < 1e-6:
        length = math.nan
    return dx / length, dy / length, length, -ry, rx  # w = e_z x r = (-r_y, r_x)


@kernel_function
def cos_sin_deg(angle_deg):
    """``(cos, sin)`` of an angle in deg (flexion is constant over a sample: computed once)."""
    return math.cos(angle_deg * DEG), math.sin(angle_deg * DEG)


@kernel_function
def pam_lengths_mm(brace, m, c, s, ap_mm, ie_deg):
    """Length of the medial and lateral PAM lines, mm (``geometry.pam_lengths_mm``), at the
    flexion whose :func:`cos_sin_deg` is ``(c, s)``."""
    cp = math.cos(ie_deg * DEG)
    sp = math.sin(ie_deg * DEG)
    length_m = pam_line(brace, m, c, s, cp, sp, ap_mm, MEDIAL)[2]
    length_l = pam_line(brace, m, c, s, cp, sp, ap_mm, LATERAL)[2]
    return length_m, length_l


@kernel_function
def brace_loads_with_derivatives(brace, m, c, s, ap_mm, ie_deg, f_medial_n, f_lateral_n):
    """Brace AP force (N), IE torque (N*mm) and their pose derivatives (thesis Sec. 3.4.2), at
    the flexion whose :func:`cos_sin_deg` is ``(c, s)``.

    Returns ``(ap_force_n, ie_torque_nmm, dap_dap_n_per_mm, dap_die_n_per_deg,
    die_dap_nmm_per_mm, die_die_nmm_per_deg)``, term by term as
    :meth:`kneebrace.reference_loop.ReferencePlant.loads_with_derivatives`:
    ``dF/dap = -f (1 - u_x^2) / l``, ``dF/dpsi = dT/dap = -f (w_x - u_x u.w) / l`` and
    ``dT/dpsi = -f (|w|^2 - (u.w)^2) / l + f u.(e_z x w)``, summed over both PAMs.
    """
    cp = math.cos(ie_deg * DEG)
    sp = math.sin(ie_deg * DEG)
    t0 = 0.0
    t1 = 0.0
    t2 = 0.0
    t3 = 0.0
    t4 = 0.0
    t5 = 0.0
    for i in range(2):
        side = MEDIAL if i == 0 else LATERAL
        force = f_medial_n if i == 0 else f_lateral_n
        ux, uy, length, wx, wy = pam_line(brace, m, c, s, cp, sp, ap_mm, side)
        uw = ux * wx + uy * wy
        f_over_l = force / length
        cross = f_over_l * (wx - ux * uw)
        t0 += force * ux
        t1 += force * uw
        t2 -= f_over_l * (1.0 - ux * ux)
        t3 -= cross * DEG
        t4 -= cross
        t5 += (-f_over_l * (wx * wx + wy * wy - uw * uw) + force * (uy * wx - ux * wy)) * DEG
    return t0, t1, t2, t3, t4, t5
