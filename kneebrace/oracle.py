"""The oracle: the best recovery the brace hardware could physically achieve (not in the thesis).

The plant is static, so the best any controller could do is computable sample by sample: the PAM
forces ``(f_m, f_l)`` in ``[f_min, f_max]^2`` that minimise the r-weighted squared error of the
braced knee to the reference (the ACL-intact knee, thesis Sec. 4.3),

.. math::

    J = w_{AP} \\left(\\frac{x - x_{ref}}{s_{AP}}\\right)^2
      + w_{IE} \\left(\\frac{\\varphi - \\varphi_{ref}}{s_{IE}}\\right)^2,
    \\quad w_{AP} = \\max(r, \\epsilon),\\; w_{IE} = \\max(1 - r, \\epsilon)

where ``s`` is that DOF's deficient-vs-intact mean absolute error over the run (so both DOFs are
in "fraction of the injury" units, like Eq. 5.1) and ``epsilon`` (1e-3) is a tiny weight floor so
the other DOF breaks ties. The solver is a vectorized projected Gauss-Newton: per sample the
plant's 2x2 force-to-motion Jacobian (finite differences) gives a quadratic model, whose
box-constrained minimum is found exactly (interior point, else the best of the four edges).

Its recovery is an upper bound for any controller at the same ``r`` in its prioritized DOF (a
controller also obeys the actuator limits but cannot beat the per-sample optimum). Because our
plant and gait differ from the thesis's, recovery as a percentage of the oracle's is the fair
comparison with the thesis's numbers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from kneebrace.conventions import PAM_MAX_FORCE_N

__all__ = [
    "WEIGHT_FLOOR",
    "OracleSolution",
    "oracle_forces",
]

Array = npt.NDArray[np.float64]

WEIGHT_FLOOR = 1e-3


@dataclass(frozen=True)
class OracleSolution:
    """Per-sample optimal PAM forces and the braced knee they give."""

    f_medial_n: Array
    f_lateral_n: Array
    braced_ap_mm: Array
    braced_ie_deg: Array


def _weights(r: float) -> tuple[float, float]:
    if not 0.0 <= r <= 1.0:
        raise ValueError(f"priority r must be in [0, 1], got {r}")
    return max(r, WEIGHT_FLOOR), max(1.0 - r, WEIGHT_FLOOR)


def _box_qp_2d(
    h11: Array, h12: Array, h22: Array, g1: Array, g2: Array, lo: Array, hi: Array, z0: Array
) -> Array:
    """Minimise 0.5 z'Hz + g'z over the box lo <= z <= hi, per sample (H positive semi-definite).

    ``lo``, ``hi`` have shape (n, 2); returns z of shape (n, 2). Candidates: the unconstrained
    minimum (if inside) and, on each of the four edges, the clamped 1-D minimum; the best wins.
    """
    n = h11.shape[0]
    candidates = []
    det = h11 * h22 - h12 * h12
    safe = np.abs(det) > 1e-12 * (np.abs(h11 * h22) + 1e-30)
    with np.errstate(divide="ignore", invalid="ignore"):
        z1 = np.where(safe, (-h22 * g1 + h12 * g2) / det, z0[:, 0])
        z2 = np.where(safe, (h12 * g1 - h11 * g2) / det, z0[:, 1])
    interior = np.stack([np.clip(z1, lo[:, 0], hi[:, 0]), np.clip(z2, lo[:, 1], hi[:, 1])], axis=1)
    candidates.append(interior)
    for axis in (0, 1):
        other = 1 - axis
        h_oo = h22 if axis == 0 else h11
        g_o = g2 if axis == 0 else g1
        for bound in (lo[:, axis], hi[:, axis]):
            # z[axis] fixed at the bound; minimise over z[other].
            with np.errstate(divide="ignore", invalid="ignore"):
                free = np.where(h_oo > 1e-15, -(g_o + h12 * bound) / h_oo, z0[:, other])
            free = np.clip(free, lo[:, other], hi[:, other])
            z = np.empty((n, 2))
            z[:, axis] = bound
            z[:, other] = free
            candidates.append(z)
    stack = np.stack(candidates, axis=0)  # (k, n, 2)
    a, b = stack[..., 0], stack[..., 1]
    cost = 0.5 * (h11 * a * a + 2 * h12 * a * b + h22 * b * b) + g1 * a + g2 * b
    best = np.argmin(cost, axis=0)
    return stack[best, np.arange(n)]


def oracle_forces(
    plant,
    *,
    flexion_deg: npt.ArrayLike,
    ap_force_n: npt.ArrayLike,
    ie_torque_nmm: npt.ArrayLike,
    reference_ap_mm: npt.ArrayLike,
    reference_ie_deg: npt.ArrayLike,
    ap_scale_mm: float,
    ie_scale_deg: float,
    priority_r: float,
    f_min_n: float = 0.0,
    f_max_n: float = PAM_MAX_FORCE_N,
    iterations: int = 8,
) -> OracleSolution:
    """Per-sample optimal PAM forces (see module docstring); flat arrays, one entry a sample.

    Parameters
    ----------
    plant:
        A :class:`kneebrace.plant.KneeBracePlant`.
    flexion_deg, ap_force_n, ie_torque_nmm:
        The external conditions per sample (deg, N, N*mm).
    reference_ap_mm, reference_ie_deg:
        The target motion (the ACL-intact knee), mm and deg.
    ap_scale_mm, ie_scale_deg:
        Error normalisation per DOF (deficient-vs-intact MAE), mm and deg, > 0.
    priority_r:
        AP-IE prioritization weight in [0, 1] (1 = AP).
    f_min_n, f_max_n:
        PAM force range, N.
    iterations:
        Gauss-Newton iterations.
    """
    if not (ap_scale_mm > 0 and ie_scale_deg > 0):
        raise ValueError("error scales must be positive")
    if not f_min_n < f_max_n:
        raise ValueError("f_min_n must be below f_max_n")
    w_ap, w_ie = _weights(priority_r)
    flexion, ap_force, ie_torque, ref_ap, ref_ie = np.broadcast_arrays(
        *(
            np.asarray(v, dtype=float)
            for v in (flexion_deg, ap_force_n, ie_torque_nmm, reference_ap_mm, reference_ie_deg)
        )
    )
    n = flexion.size
    flexion, ap_force, ie_torque = flexion.ravel(), ap_force.ravel(), ie_torque.ravel()
    ref_ap, ref_ie = ref_ap.ravel(), ref_ie.ravel()
    wa = w_ap / ap_scale_mm**2
    wi = w_ie / ie_scale_deg**2
    lo = np.full((n, 2), f_min_n)
    hi = np.full((n, 2), f_max_n)
    forces = np.full((n, 2), f_min_n)
    step = 0.5  # N, finite-difference step

    def braced(f: Array) -> tuple[Array, Array]:
        return plant.solve_braced(flexion, ap_force, ie_torque, f[:, 0], f[:, 1])

    def cost(ap: Array, ie: Array) -> Array:
        return wa * (ap - ref_ap) ** 2 + wi * (ie - ref_ie) ** 2

    ap, ie = braced(forces)
    for _ in range(iterations):
        shift_m = np.where(forces[:, 0] + step <= f_max_n, step, -step)
        shift_l = np.where(forces[:, 1] + step <= f_max_n, step, -step)
        ap_m, ie_m = braced(forces + np.stack([shift_m, np.zeros(n)], axis=1))
        ap_l, ie_l = braced(forces + np.stack([np.zeros(n), shift_l], axis=1))
        # Jacobian of (ap, ie) with respect to (f_m, f_l).
        j11, j21 = (ap_m - ap) / shift_m, (ie_m - ie) / shift_m
        j12, j22 = (ap_l - ap) / shift_l, (ie_l - ie) / shift_l
        e1, e2 = ap - ref_ap, ie - ref_ie
        h11 = wa * j11 * j11 + wi * j21 * j21
        h12 = wa * j11 * j12 + wi * j21 * j22
        h22 = wa * j12 * j12 + wi * j22 * j22
        g1 = wa * j11 * e1 + wi * j21 * e2
        g2 = wa * j12 * e1 + wi * j22 * e2
        delta = _box_qp_2d(h11, h12, h22, g1, g2, lo - forces, hi - forces, np.zeros((n, 2)))
        candidate = np.clip(forces + delta, f_min_n, f_max_n)
        ap_new, ie_new = braced(candidate)
        better = cost(ap_new, ie_new) <= cost(ap, ie)
        # Backtrack once (half step) where the full step did not help.
        if not np.all(better):
            half = np.clip(forces + 0.5 * delta, f_min_n, f_max_n)
            ap_half, ie_half = braced(half)
            half_better = ~better & (cost(ap_half, ie_half) <= cost(ap, ie))
            candidate = np.where(half_better[:, None], half, candidate)
            ap_new = np.where(half_better, ap_half, ap_new)
            ie_new = np.where(half_better, ie_half, ie_new)
            better = better | half_better
        forces = np.where(better[:, None], candidate, forces)
        ap = np.where(better, ap_new, ap)
        ie = np.where(better, ie_new, ie)
    return OracleSolution(
        f_medial_n=forces[:, 0], f_lateral_n=forces[:, 1], braced_ap_mm=ap, braced_ie_deg=ie
    )
