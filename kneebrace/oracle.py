"""The bounds: the best recovery the brace hardware could physically achieve (not in the thesis).

Recovery (thesis Eq. 5.1) over a window is ``100 - 100 * MAE_brace / D`` per DOF, where ``D`` is
the deficient-vs-intact MAE over that window. With the priority ``r`` the objective a controller
is judged by is the Eq.-5.1-consistent weighted recovery

.. math::

    J = r\\,Rec_{AP} + (1 - r)\\,Rec_{IE}
      = 100 - \\frac{100}{n} \\sum_t \\left( r \\frac{|e_{AP,t}|}{D_{AP}}
        + (1 - r) \\frac{|e_{IE,t}|}{D_{IE}} \\right)

(``e`` the braced knee's error to the ACL-intact reference, thesis Sec. 4.3). The plant is
static, so the sum is smallest when every term is: :func:`oracle_forces` finds, per sample, the
PAM forces in ``[f_min, f_max]^2`` minimising ``w_AP |e_AP| + w_IE |e_IE|``. That per-sample
optimum bounds ``J`` over the window whose ``D`` set the weights; at ``r = 1`` (``r = 0``) it is
the smallest ``|e_AP|`` (``|e_IE|``) of every sample, so it bounds that DOF's recovery over any
window at once (the other DOF, with the weight :data:`WEIGHT_FLOOR`, only breaks ties).

Solver: per sample, the plant's 2x2 force-to-motion Jacobian (finite differences on the
vectorised :meth:`~kneebrace.plant.KneeBracePlant.solve_braced`) linearises the two errors; the
minimum of the linearised weighted L1 cost over the box is at a vertex of the arrangement of
the box edges and the two zero-error lines (21 candidates, all evaluated); a step is kept only if
the true plant's cost falls (else half of it, and so on down to 1/32, else none). Iterated
until no sample moves, from no force and from the best point of a 5 x 5 force grid, the better
end kept per sample (the plant is nonlinear: from either start alone the descent stalled in some
samples).

A PAM cannot change its force faster than its slew rate. :func:`slew_limited_oracle_forces` is
the best force trajectory over a window with ``|f_t - f_{t-1}| <= max_step`` and the box, its
initial forces free (so any controller's delivered trajectory is feasible): a sequential linear
program (scipy's HiGHS, sparse) on the plant linearised per sample, the L1 cost through
auxiliary variables, a trust region on the forces, every step evaluated on the true plant. Its
result is the best feasible trajectory found (a local optimum of the true, nearly linear plant);
the tests check that no controller and no random feasible trajectory beats it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import scipy.sparse as sp
from scipy.optimize import linprog

from kneebrace.conventions import PAM_MAX_FORCE_N
from kneebrace.plant import OFFLINE_NEWTON_ITERATIONS

__all__ = [
    "WEIGHT_FLOOR",
    "OracleSolution",
    "objective_weights",
    "oracle_forces",
    "slew_limited_oracle_forces",
]

Array = npt.NDArray[np.float64]

#: Weight of the non-prioritised DOF at r = 0 or 1 (relative): it only breaks ties.
WEIGHT_FLOOR = 1e-6
#: Finite-difference step of the force-to-motion Jacobian, N.
_FD_STEP_N = 0.25
#: Force levels per PAM of the grid that seeds the per-sample descent.
_GRID_LEVELS = 5
#: Fractions of a linearised step tried on the true plant, largest first.
_STEP_SCALES = (1.0, 0.5, 0.25, 0.125, 1.0 / 16, 1.0 / 32)


@dataclass(frozen=True)
class OracleSolution:
    """Optimal PAM forces per sample and the braced knee they give (mm, deg, N)."""

    f_medial_n: Array
    f_lateral_n: Array
    braced_ap_mm: Array
    braced_ie_deg: Array


def objective_weights(r: float, d_ap: npt.ArrayLike, d_ie: npt.ArrayLike) -> tuple[Array, Array]:
    """Weights of ``|e_AP|`` and ``|e_IE|`` in J: ``r / D_AP`` and ``(1 - r) / D_IE``.

    ``d_ap``, ``d_ie``: the deficient-vs-intact MAE (mm, deg, > 0) of the window each sample
    is scored in. At r = 0 or 1 the other DOF gets :data:`WEIGHT_FLOOR` (a tie-breaker).

    Examples
    --------
    >>> [float(w) for w in objective_weights(0.5, 2.0, 0.5)]
    [0.25, 1.0]
    """
    if not 0.0 <= r <= 1.0:
        raise ValueError(f"priority r must be in [0, 1], got {r}")
    d_ap_arr, d_ie_arr = np.asarray(d_ap, dtype=float), np.asarray(d_ie, dtype=float)
    if not (np.all(d_ap_arr > 0) and np.all(d_ie_arr > 0)):
        raise ValueError("error scales must be positive")
    return max(r, WEIGHT_FLOOR) / d_ap_arr, max(1.0 - r, WEIGHT_FLOOR) / d_ie_arr


class _Conditions:
    """The external conditions and the reference of some samples, and the plant on them."""

    def __init__(
        self,
        plant,
        flexion_deg: npt.ArrayLike,
        ap_force_n: npt.ArrayLike,
        ie_torque_nmm: npt.ArrayLike,
        reference_ap_mm: npt.ArrayLike,
        reference_ie_deg: npt.ArrayLike,
        weight_ap: npt.ArrayLike,
        weight_ie: npt.ArrayLike,
    ) -> None:
        arrays = np.broadcast_arrays(
            *(
                np.asarray(v, dtype=float)
                for v in (
                    flexion_deg,
                    ap_force_n,
                    ie_torque_nmm,
                    reference_ap_mm,
                    reference_ie_deg,
                    weight_ap,
                    weight_ie,
                )
            )
        )
        flat = [np.ascontiguousarray(a.ravel()) for a in arrays]
        self.flexion, self.ap_force, self.ie_torque, self.ref_ap, self.ref_ie = flat[:5]
        self.w_ap, self.w_ie = flat[5], flat[6]
        if not (np.all(self.w_ap >= 0) and np.all(self.w_ie >= 0)):
            raise ValueError("weights must not be negative")
        self.n = self.flexion.size
        self._plant = plant

    def errors(self, f: Array, at: npt.NDArray[np.intp] | None = None) -> tuple[Array, Array]:
        """Braced-minus-reference AP (mm) and IE (deg) errors for forces ``f`` (k, 2)."""
        sel = slice(None) if at is None else at
        ap, ie = self._plant.solve_braced(
            self.flexion[sel],
            self.ap_force[sel],
            self.ie_torque[sel],
            f[:, 0],
            f[:, 1],
            max_iterations=OFFLINE_NEWTON_ITERATIONS,
        )
        return np.asarray(ap) - self.ref_ap[sel], np.asarray(ie) - self.ref_ie[sel]

    def jacobian(
        self, f: Array, e_ap: Array, e_ie: Array, f_max_n: float, at=None
    ) -> tuple[Array, Array, Array, Array]:
        """Forward-difference d(e_AP, e_IE)/d(f_m, f_l), each (k,), steps kept inside the box."""
        cols = []
        for axis in (0, 1):
            h = np.where(f[:, axis] + _FD_STEP_N <= f_max_n, _FD_STEP_N, -_FD_STEP_N)
            shifted = f.copy()
            shifted[:, axis] += h
            ap, ie = self.errors(shifted, at)
            cols.append(((ap - e_ap) / h, (ie - e_ie) / h))
        (j11, j21), (j12, j22) = cols
        return j11, j12, j21, j22

    def cost(self, e_ap: Array, e_ie: Array, at=None) -> Array:
        sel = slice(None) if at is None else at
        return self.w_ap[sel] * np.abs(e_ap) + self.w_ie[sel] * np.abs(e_ie)


def _l1_box_vertices(
    e1: Array,
    e2: Array,
    j: tuple[Array, Array, Array, Array],
    w1: Array,
    w2: Array,
    lo: Array,
    hi: Array,
) -> Array:
    """Per sample, the step ``d`` (k, 2) in ``lo <= d <= hi`` minimising the linearised cost
    ``w1 |e1 + j11 d1 + j12 d2| + w2 |e2 + j21 d1 + j22 d2|``.

    The cost is convex and piecewise linear, so its minimum over the box is at a vertex of the
    arrangement: a box corner, a zero-error line meeting a box edge, or both lines meeting.
    """
    j11, j12, j21, j22 = j
    k = e1.shape[0]
    cands: list[Array] = []
    # Box corners.
    for a in (lo[:, 0], hi[:, 0]):
        for b in (lo[:, 1], hi[:, 1]):
            cands.append(np.stack([a, b], axis=1))
    with np.errstate(divide="ignore", invalid="ignore"):
        # Zero-error lines (rows (j11, j12, e1), (j21, j22, e2)) meeting the edges.
        for ja, jb, e in ((j11, j12, e1), (j21, j22, e2)):
            for d1 in (lo[:, 0], hi[:, 0]):
                cands.append(np.stack([d1, -(e + ja * d1) / jb], axis=1))
            for d2 in (lo[:, 1], hi[:, 1]):
                cands.append(np.stack([-(e + jb * d2) / ja, d2], axis=1))
        det = j11 * j22 - j12 * j21
        cands.append(np.stack([(-e1 * j22 + e2 * j12) / det, (-e2 * j11 + e1 * j21) / det], axis=1))
    stack = np.stack(cands)  # (c, k, 2)
    tol = 1e-9 * (1.0 + np.abs(hi - lo))
    inside = np.all(np.isfinite(stack), axis=2) & np.all(
        (stack >= lo - tol) & (stack <= hi + tol), axis=2
    )
    stack = np.clip(np.nan_to_num(stack), lo, hi)
    d1, d2 = stack[..., 0], stack[..., 1]
    cost = w1 * np.abs(e1 + j11 * d1 + j12 * d2) + w2 * np.abs(e2 + j21 * d1 + j22 * d2)
    cost = np.where(inside, cost, np.inf)
    best = np.argmin(cost, axis=0)
    return stack[best, np.arange(k)]


def _per_sample(
    cond: _Conditions, f_min_n: float, f_max_n: float, iterations: int, start: Array | None
) -> Array:
    n = cond.n
    f = np.full((n, 2), f_min_n) if start is None else np.clip(start, f_min_n, f_max_n)
    e_ap, e_ie = cond.errors(f)
    active = np.arange(n)
    for _ in range(iterations):
        if active.size == 0:
            break
        fa = f[active]
        ea, ei = e_ap[active], e_ie[active]
        jac = cond.jacobian(fa, ea, ei, f_max_n, active)
        step = _l1_box_vertices(
            ea, ei, jac, cond.w_ap[active], cond.w_ie[active], f_min_n - fa, f_max_n - fa
        )
        old = cond.cost(ea, ei, active)
        moved = np.zeros(active.size, dtype=bool)
        for scale in _STEP_SCALES:
            todo = ~moved & (np.abs(step).max(axis=1) * scale > 1e-7)
            if not np.any(todo):
                break
            idx = active[todo]
            trial = np.clip(fa[todo] + scale * step[todo], f_min_n, f_max_n)
            ta, ti = cond.errors(trial, idx)
            better = cond.cost(ta, ti, idx) < old[todo] - 1e-12 * (1.0 + old[todo])
            f[idx[better]] = trial[better]
            e_ap[idx[better]], e_ie[idx[better]] = ta[better], ti[better]
            moved[np.flatnonzero(todo)[better]] = True
        active = active[moved]
    return f


def oracle_forces(
    plant,
    *,
    flexion_deg: npt.ArrayLike,
    ap_force_n: npt.ArrayLike,
    ie_torque_nmm: npt.ArrayLike,
    reference_ap_mm: npt.ArrayLike,
    reference_ie_deg: npt.ArrayLike,
    ap_scale_mm: npt.ArrayLike,
    ie_scale_deg: npt.ArrayLike,
    priority_r: float,
    f_min_n: float = 0.0,
    f_max_n: float = PAM_MAX_FORCE_N,
    iterations: int = 30,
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
        ``D_AP``, ``D_IE``: the deficient-vs-intact MAE of the window a sample is scored in
        (mm, deg, > 0), scalars or one per sample (:func:`objective_weights`).
    priority_r:
        AP-IE prioritization weight in [0, 1] (1 = AP).
    f_min_n, f_max_n:
        PAM force range, N.
    iterations:
        Most linearise-and-step iterations (it stops when no sample improves).
    """
    if not f_min_n < f_max_n:
        raise ValueError("f_min_n must be below f_max_n")
    w_ap, w_ie = objective_weights(priority_r, ap_scale_mm, ie_scale_deg)
    cond = _Conditions(
        plant, flexion_deg, ap_force_n, ie_torque_nmm, reference_ap_mm, reference_ie_deg, w_ap, w_ie
    )
    # Each sample's problem is its own: samples with identical conditions, reference and
    # weights (a repeated gait cycle) are solved once.
    rows = np.stack(
        [
            cond.flexion,
            cond.ap_force,
            cond.ie_torque,
            cond.ref_ap,
            cond.ref_ie,
            cond.w_ap,
            cond.w_ie,
        ],
        axis=1,
    )
    unique, inverse = np.unique(rows, axis=0, return_inverse=True)
    distinct = _Conditions(plant, *unique.T)
    f = _multi_start(distinct, f_min_n, f_max_n, iterations)[inverse.ravel()]
    return _solution(cond, f)


def _multi_start(cond: _Conditions, f_min_n: float, f_max_n: float, iterations: int) -> Array:
    """The per-sample descent from no force and from the best point of a 5 x 5 force grid, the
    better end per sample (the plant is nonlinear: from either start alone the descent stalled
    in some samples, from no force where a PAM's first newtons do not help)."""
    levels = np.linspace(f_min_n, f_max_n, _GRID_LEVELS)
    grid = np.stack(np.meshgrid(levels, levels, indexing="ij"), axis=-1).reshape(-1, 2)
    every = np.repeat(np.arange(cond.n), grid.shape[0])
    e_ap, e_ie = cond.errors(np.tile(grid, (cond.n, 1)), every)
    cost = cond.cost(e_ap, e_ie, every).reshape(cond.n, grid.shape[0])
    ends = [
        _per_sample(cond, f_min_n, f_max_n, iterations, start)
        for start in (np.full((cond.n, 2), f_min_n), grid[np.argmin(cost, axis=1)])
    ]
    costs = [cond.cost(*cond.errors(f)) for f in ends]
    return np.where((costs[1] < costs[0])[:, None], ends[1], ends[0])


def _solution(cond: _Conditions, f: Array) -> OracleSolution:
    e_ap, e_ie = cond.errors(f)
    return OracleSolution(
        f_medial_n=f[:, 0].copy(),
        f_lateral_n=f[:, 1].copy(),
        braced_ap_mm=e_ap + cond.ref_ap,
        braced_ie_deg=e_ie + cond.ref_ie,
    )


def slew_feasible(f: Array, max_step_n: float, segments: npt.NDArray[np.intp]) -> Array:
    """``f`` (n, 2) clamped forward in time to steps of at most ``max_step_n`` (N) within each
    segment (``segments``: the sample indices where a new, independent segment starts)."""
    out = f.copy()
    starts = set(int(s) for s in segments) | {0}
    for t in range(1, f.shape[0]):
        if t in starts:
            continue
        out[t] = np.clip(out[t], out[t - 1] - max_step_n, out[t - 1] + max_step_n)
    return out


def _slew_lp_matrices(n: int, segments: npt.NDArray[np.intp]) -> sp.csr_matrix:
    """Rows ``f_t - f_{t-1}`` for every t not starting a segment, for both PAMs (2n columns)."""
    keep = np.ones(n, dtype=bool)
    keep[0] = False
    keep[segments[(segments > 0) & (segments < n)]] = False
    t = np.flatnonzero(keep)
    m = t.size
    diff = sp.csr_matrix(
        (
            np.concatenate([np.ones(m), -np.ones(m)]),
            (np.concatenate([np.arange(m), np.arange(m)]), np.concatenate([t, t - 1])),
        ),
        shape=(m, n),
    )
    return sp.block_diag([diff, diff], format="csr")


def slew_limited_oracle_forces(
    plant,
    *,
    flexion_deg: npt.ArrayLike,
    ap_force_n: npt.ArrayLike,
    ie_torque_nmm: npt.ArrayLike,
    reference_ap_mm: npt.ArrayLike,
    reference_ie_deg: npt.ArrayLike,
    ap_scale_mm: npt.ArrayLike,
    ie_scale_deg: npt.ArrayLike,
    priority_r: float,
    max_step_n: float,
    segments: npt.ArrayLike = (0,),
    f_min_n: float = 0.0,
    f_max_n: float = PAM_MAX_FORCE_N,
    start: OracleSolution | None = None,
    iterations: int = 12,
    trust_n: float = 20.0,
) -> OracleSolution:
    """The best force trajectory under the box and ``|f_t - f_{t-1}| <= max_step_n``.

    Parameters as :func:`oracle_forces`, and:

    max_step_n:
        Largest force change of a PAM between samples, N (slew rate times sample period).
    segments:
        Sample indices where an independent segment starts (no slew constraint to the sample
        before, its initial forces free): e.g. the strides, for one bound per stride.
    start:
        The per-sample optimum of the same problem if known (the initial trajectory is it,
        made slew-feasible).
    iterations, trust_n:
        Sequential-LP iterations and the initial trust region on the forces, N.
    """
    if not max_step_n > 0:
        raise ValueError(f"max_step_n must be positive, got {max_step_n}")
    w_ap, w_ie = objective_weights(priority_r, ap_scale_mm, ie_scale_deg)
    cond = _Conditions(
        plant, flexion_deg, ap_force_n, ie_torque_nmm, reference_ap_mm, reference_ie_deg, w_ap, w_ie
    )
    n = cond.n
    seg = np.unique(np.concatenate([[0], np.asarray(segments, dtype=np.intp)]))
    if start is None:
        start = _solution(cond, _multi_start(cond, f_min_n, f_max_n, 30))
    f = slew_feasible(np.stack([start.f_medial_n, start.f_lateral_n], axis=1), max_step_n, seg)
    e_ap, e_ie = cond.errors(f)
    total = float(np.sum(cond.cost(e_ap, e_ie)))
    ideal = float(
        np.sum(cond.cost(start.braced_ap_mm - cond.ref_ap, start.braced_ie_deg - cond.ref_ie))
    )
    if total <= ideal + 1e-12 * (1.0 + ideal):
        # The per-sample optimum, made slew-feasible, loses nothing (its steps were only where
        # the optimum is not unique): it is the slew-limited optimum too.
        return _solution(cond, f)
    slew = _slew_lp_matrices(n, seg)
    eye = sp.identity(n, format="csr")
    c = np.concatenate([np.zeros(2 * n), cond.w_ap, cond.w_ie])
    trust = trust_n
    for _ in range(iterations):
        j11, j12, j21, j22 = cond.jacobian(f, e_ap, e_ie, f_max_n)
        # a >= +-(e_ap + J1 (f' - f)), b >= +-(e_ie + J2 (f' - f)), in the unknowns (f', a, b).
        ja = sp.hstack([sp.diags(j11), sp.diags(j12)])
        ji = sp.hstack([sp.diags(j21), sp.diags(j22)])
        zero = sp.csr_matrix((n, n))
        lin_ap = e_ap - j11 * f[:, 0] - j12 * f[:, 1]
        lin_ie = e_ie - j21 * f[:, 0] - j22 * f[:, 1]
        a_ub = sp.vstack(
            [
                sp.hstack([ja, -eye, zero]),
                sp.hstack([-ja, -eye, zero]),
                sp.hstack([ji, zero, -eye]),
                sp.hstack([-ji, zero, -eye]),
                sp.hstack([slew, sp.csr_matrix((slew.shape[0], 2 * n))]),
                sp.hstack([-slew, sp.csr_matrix((slew.shape[0], 2 * n))]),
            ],
            format="csr",
        )
        b_ub = np.concatenate(
            [-lin_ap, lin_ap, -lin_ie, lin_ie, np.full(2 * slew.shape[0], max_step_n)]
        )
        flat = np.concatenate([f[:, 0], f[:, 1]])
        bounds = np.empty((4 * n, 2))
        bounds[: 2 * n, 0] = np.maximum(f_min_n, flat - trust)
        bounds[: 2 * n, 1] = np.minimum(f_max_n, flat + trust)
        bounds[2 * n :, 0] = 0.0
        bounds[2 * n :, 1] = np.inf
        res = linprog(c, A_ub=a_ub, b_ub=b_ub, bounds=bounds, method="highs")
        if res.status != 0:
            # The LP is feasible (the current forces) and bounded (cost >= 0): a failure is a
            # solver problem, and stopping here would report a bound that is none.
            raise RuntimeError(f"slew-limited bound: the LP solver failed ({res.message})")
        trial = np.stack([res.x[:n], res.x[n : 2 * n]], axis=1)
        # Round-off in the LP may exceed the box or the slew limit by ~1e-9: make it exact.
        trial = slew_feasible(np.clip(trial, f_min_n, f_max_n), max_step_n, seg)
        ta, ti = cond.errors(trial)
        new_total = float(np.sum(cond.cost(ta, ti)))
        predicted = float(res.fun)
        if new_total < total - 1e-9 * (1.0 + total):
            gain, expected = total - new_total, total - predicted
            f, e_ap, e_ie = trial, ta, ti
            total = new_total
            if expected > 0 and gain < 5e-4 * total:
                break
            if expected > 0 and gain > 0.75 * expected:
                trust = min(2.0 * trust, f_max_n - f_min_n)
        else:
            trust *= 0.25
            if trust < 0.05:
                break
    return _solution(cond, f)
