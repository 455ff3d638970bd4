"""Compiled inverse plant (thesis Sec. 4.4.1, Eq. 4.1-4.2): its tables as arrays, their evaluation.

An identified :class:`~kneebrace.control.inverse_plant.InversePlantTables` holds, per flexion
angle, the unloaded braced knee's displacement against the force component that holds it there.
The kernel reads them here only: :func:`pack_inverse_plant` copies the tables into
:class:`InversePlantArrays`, and :func:`force_difference` evaluates Eq. 4.1's
``f(x_ref) - f(x_meas)`` (or Eq. 4.2's ``g(.) - g(.)``): linear in the tables, held at the end
values or continued linearly with the end slopes beyond them (``InversePlantTables.extrapolation``),
and between identified angles either the inverse of the displacement blended at fixed force
component (``between_angles="displacement"``, the default) or linear in force at fixed
displacement (the thesis's linear-interpolant surface, Sec. 5.6), exactly as
:meth:`InversePlantTables.force_differences_scalar` does it.

A change of how the inverse plant is identified or interpolated (another flexion grid, another
interpolation between angles, another extension beyond the sweep) is made in
:mod:`kneebrace.control.inverse_plant` (identification and the Python evaluation) and here (the
packing and the compiled evaluation); nothing else in the kernel reads the tables.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from kneebrace.control.inverse_plant import InversePlantTables
from kneebrace.kernel._jit import bisect_right, kernel_function, py_max, py_min

__all__ = [
    "InversePlantArrays",
    "force_difference",
    "interp_table",
    "inverse_of_blend",
    "pack_inverse_plant",
]

Array = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


class InversePlantArrays(NamedTuple):
    """:class:`~kneebrace.control.inverse_plant.InversePlantTables` per model, zero-padded."""

    flexion_deg: Array
    """[M, A] identified flexion angles, deg (the first ``n_angles`` are used)."""
    n_angles: IntArray
    """[M] number of identified angles (>= 1)."""
    displacement: Array
    """[M, 2, A, P] AP displacement (mm) / IE rotation (deg) of the unloaded braced knee."""
    force_component_n: Array
    """[M, 2, A, P] matching AP / IE force components, N."""
    n_points: IntArray
    """[M, 2] points per table (AP sweep, IE sweep)."""
    hold: IntArray
    """[M] 1 where the tables are held at their end values beyond the sweep, 0 where they
    continue linearly (``InversePlantTables.extrapolation``)."""
    blend_displacement: IntArray
    """[M] 1 where the displacement is blended between angles and inverted, 0 where the force
    is blended (``InversePlantTables.between_angles``)."""


def pack_inverse_plant(tables: Sequence[InversePlantTables]) -> InversePlantArrays:
    """The tables of ``M`` models as :class:`InversePlantArrays` (model ``m`` is ``tables[m]``)."""
    n_models = len(tables)
    n_angles = max(t.flexion_deg.size for t in tables)
    n_points = max(max(t.ap_displacement_mm.shape[1], t.ie_rotation_deg.shape[1]) for t in tables)
    out = InversePlantArrays(
        flexion_deg=np.zeros((n_models, n_angles)),
        n_angles=np.array([t.flexion_deg.size for t in tables], dtype=np.int64),
        displacement=np.zeros((n_models, 2, n_angles, n_points)),
        force_component_n=np.zeros((n_models, 2, n_angles, n_points)),
        n_points=np.zeros((n_models, 2), dtype=np.int64),
        hold=np.array([t.extrapolation == "hold" for t in tables], dtype=np.int64),
        blend_displacement=np.array(
            [t.between_angles == "displacement" for t in tables], dtype=np.int64
        ),
    )
    for m, t in enumerate(tables):
        out.flexion_deg[m, : t.flexion_deg.size] = t.flexion_deg
        pairs = (
            (t.ap_displacement_mm, t.ap_force_component_n),
            (t.ie_rotation_deg, t.ie_force_component_n),
        )
        for d, (xs, ys) in enumerate(pairs):
            a, p = xs.shape
            out.displacement[m, d, :a, :p] = xs
            out.force_component_n[m, d, :a, :p] = ys
            out.n_points[m, d] = p
    return out


@kernel_function
def interp_table(x, xp, fp, n, hold):
    """``np.interp`` on ``xp[:n]``: held at the end values (``hold``) or continued linearly with
    the end slopes (``inverse_plant._interp_scalar``)."""
    if hold:
        x = py_min(py_max(x, xp[0]), xp[n - 1])
    k = py_min(py_max(bisect_right(xp, n, x) - 1, 0), n - 2)
    return fp[k] + (fp[k + 1] - fp[k]) * (x - xp[k]) / (xp[k + 1] - xp[k])


@kernel_function
def inverse_of_blend(value, low, high, w, fp, n, hold):
    """The force at displacement ``value`` on the table ``(1 - w) low + w high`` (first ``n``
    points) against ``fp`` (``inverse_plant._inverse_of_blend_scalar``, operation for
    operation)."""
    if hold:
        first = (1.0 - w) * low[0] + w * high[0]
        last = (1.0 - w) * low[n - 1] + w * high[n - 1]
        value = py_min(py_max(value, first), last)
    lo = 0
    hi = n - 1
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if (1.0 - w) * low[mid] + w * high[mid] <= value:
            lo = mid
        else:
            hi = mid
    x0 = (1.0 - w) * low[lo] + w * high[lo]
    x1 = (1.0 - w) * low[lo + 1] + w * high[lo + 1]
    return fp[lo] + (fp[lo + 1] - fp[lo]) * (value - x0) / (x1 - x0)


@kernel_function
def force_difference(inverse, m, dof, reference, measured, flexion_deg):
    """``f(reference) - f(measured)`` (Eq. 4.1, ``dof`` 0 = AP) or ``g(.) - g(.)`` (Eq. 4.2,
    ``dof`` 1 = IE), N, at this flexion (``InversePlantTables.force_differences_scalar``)."""
    angles = inverse.flexion_deg[m]
    n_angles = inverse.n_angles[m]
    n = inverse.n_points[m, dof]
    xs = inverse.displacement[m, dof]
    ys = inverse.force_component_n[m, dof]
    hold = inverse.hold[m] != 0
    if n_angles == 1:
        j = 0
        w = 0.0
    else:
        j = py_min(py_max(bisect_right(angles, n_angles, flexion_deg) - 1, 0), n_angles - 2)
        w = py_min(py_max((flexion_deg - angles[j]) / (angles[j + 1] - angles[j]), 0.0), 1.0)
    if inverse.blend_displacement[m] != 0:
        upper = j + 1 if n_angles > 1 else j
        value = inverse_of_blend(reference, xs[j], xs[upper], w, ys[j], n, hold)
        return value - inverse_of_blend(measured, xs[j], xs[upper], w, ys[j], n, hold)
    total = 0.0
    for i in range(1 if n_angles == 1 else 2):
        weight = 1.0 if n_angles == 1 else (1.0 - w if i == 0 else w)
        if weight == 0.0:
            continue
        value = interp_table(reference, xs[j + i], ys[j + i], n, hold)
        value -= interp_table(measured, xs[j + i], ys[j + i], n, hold)
        total += weight * value
    return total
