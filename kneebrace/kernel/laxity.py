"""Compiled laxity curves of the braced (ACL-deficient) knee, ``"displacement"`` mode.

The same arithmetic, operation for operation, as :class:`kneebrace.laxity.KneeLaxityModel` in the
interpolation mode the default plant uses (thesis Sec. 3.3.5-3.3.6; the Sec. 3.6.2 fix): each
fitted angle is a C1 piecewise-quadratic curve x(F) with piecewise-linear compliance on one load
knot grid, and between fitted angles the displacement is blended,
``x(F, theta) = (1 - w) x_a(F) + w x_b(F)``. Beyond the knot tables (+-400 N, +-12 500 N*mm) the
plant continues each curve linearly with its end compliance, up to the hard limit of the inputs
(:mod:`kneebrace.plant`, "Loads beyond the measured range"); :func:`outside_measured` says where
the measured data end (:mod:`kneebrace.extrapolation`).

Tables come from :mod:`kneebrace.kernel.pack` (:class:`~kneebrace.kernel.pack.LaxityArrays`):
``dof`` 0 is AP (load N, displacement mm), 1 is IE (load N*mm, rotation deg); ``m`` picks the
model (patient) of a run.
"""

from __future__ import annotations

import math

from kneebrace.kernel._jit import bisect_right, code, kernel_function, py_max, py_min

__all__ = [
    "AP",
    "IE",
    "disp_forward",
    "disp_inverse",
    "displacement_range",
    "extended_forward",
    "flexion_weights",
    "outside_measured",
    "weights",
]

AP = code(0)
IE = code(1)


@kernel_function
def flexion_weights(angles, n_angles, flexion_deg):
    """Neighbouring fitted angles ``(a, a + 1)`` and the weight ``w`` of ``a + 1``; constant
    beyond the fitted range (``laxity._Tables.weights``; needs at least two angles)."""
    a = py_min(py_max(bisect_right(angles, n_angles, flexion_deg) - 1, 0), n_angles - 2)
    w = py_min(py_max((flexion_deg - angles[a]) / (angles[a + 1] - angles[a]), 0.0), 1.0)
    return a, w


@kernel_function
def weights(tables, m, dof, flexion_deg):
    """:func:`flexion_weights` of one knee's ``dof`` tables (constant over a sample)."""
    return flexion_weights(tables.angles_deg[m, dof], tables.n_angles[m, dof], flexion_deg)


@kernel_function
def disp_forward(tables, m, dof, load, a, w):
    """Displacement x (mm or deg) and compliance dx/dF at ``load`` inside the operating range,
    between fitted angles ``a`` and ``a + 1`` with weight ``w`` (:func:`weights`)
    (``laxity._Tables.disp_forward``, :meth:`kneebrace.reference_loop.ReferencePlant.curve`): the
    blended knot row's quadratic segment."""
    knots = tables.knots_load[m, dof]
    n_knots = tables.n_knots[m, dof]
    k = py_min(py_max(bisect_right(knots, n_knots, load) - 1, 0), n_knots - 2)
    h = knots[k + 1] - knots[k]
    t = load - knots[k]
    v = 1.0 - w
    disp = tables.displacement[m, dof]
    comp = tables.compliance[m, dof]
    x0 = v * disp[a, k] + w * disp[a + 1, k]
    c0 = v * comp[a, k] + w * comp[a + 1, k]
    c1 = v * comp[a, k + 1] + w * comp[a + 1, k + 1]
    slope = (c1 - c0) / h
    return x0 + t * (c0 + 0.5 * slope * t), c0 + slope * t


@kernel_function
def extended_forward(tables, m, dof, load, a, w):
    """:func:`disp_forward` continued linearly (C1) beyond the operating load range
    (``plant._ExtendedKnee.evaluate``): ``(x, compliance, outside_range)``."""
    limit = tables.load_limit[dof]
    clipped = py_min(py_max(load, -limit), limit)
    x, c = disp_forward(tables, m, dof, clipped, a, w)
    if clipped != load:
        return x + c * (load - clipped), c, True
    return x, c, False


@kernel_function
def outside_measured(tables, m, ap_force_n, ie_torque_nmm):
    """True if the AP force (N) or the IE torque (N*mm) lies outside model ``m``'s measured load
    range (``kneebrace.extrapolation.outside_load_range``, ends inside)."""
    measured = tables.measured_load[m]
    return (
        ap_force_n < measured[AP, 0]
        or ap_force_n > measured[AP, 1]
        or ie_torque_nmm < measured[IE, 0]
        or ie_torque_nmm > measured[IE, 1]
    )


@kernel_function
def _solve_segment(dx, c0, c1, h):
    """t in a segment with ``dx = c0 t + (c1 - c0) t^2 / (2 h)``, the stable root
    (``laxity._solve_segment``)."""
    slope = (c1 - c0) / h
    disc = py_max(c0 * c0 + 2.0 * slope * dx, 0.0)
    return 2.0 * dx / (c0 + math.sqrt(disc))


@kernel_function
def disp_inverse(tables, m, dof, x, flexion_deg):
    """Load (N or N*mm) that holds the knee at displacement ``x``: the inverse of
    :func:`disp_forward`, clipped to the operating range (``KneeLaxityModel.ap_force_n`` /
    ``ie_torque_nmm`` in displacement mode, ``laxity._Tables.disp_inverse``). The caller checks
    that ``x`` lies in the range the operating loads produce."""
    knots = tables.knots_load[m, dof]
    a, w = weights(tables, m, dof, flexion_deg)
    v = 1.0 - w
    disp = tables.displacement[m, dof]
    comp = tables.compliance[m, dof]
    n_knots = tables.n_knots[m, dof]
    # The binary search of the blended (monotone) knot row, with the reference's fixed count.
    lo = 0
    hi = n_knots - 1
    for _ in range(int(math.ceil(math.log2(n_knots))) + 1):
        mid = (lo + hi) // 2
        if v * disp[a, mid] + w * disp[a + 1, mid] <= x:
            lo = mid
        else:
            hi = mid
    k = py_min(py_max(lo, 0), n_knots - 2)
    c0 = v * comp[a, k] + w * comp[a + 1, k]
    c1 = v * comp[a, k + 1] + w * comp[a + 1, k + 1]
    xk = v * disp[a, k] + w * disp[a + 1, k]
    h = knots[k + 1] - knots[k]
    t = _solve_segment(x - xk, c0, c1, h)
    load = knots[k] + py_min(py_max(t, 0.0), h)
    limit = tables.load_limit[dof]
    return py_min(py_max(load, -limit), limit)


@kernel_function
def displacement_range(tables, m, dof, flexion_deg):
    """Displacement at the lower and upper operating load limit (``laxity._Tables.disp_ends``)."""
    a, w = weights(tables, m, dof, flexion_deg)
    v = 1.0 - w
    disp = tables.displacement[m, dof]
    last = tables.n_knots[m, dof] - 1
    return (
        v * disp[a, 0] + w * disp[a + 1, 0],
        v * disp[a, last] + w * disp[a + 1, last],
    )
