"""Virtual knees scaled from a fitted healthy/injured pair, monotone and without refitting.

A virtual patient's knees (:mod:`kneebrace.cohort`) are the cadaver knees with their
compliance c(F) = dx/dF scaled per degree of freedom, at every fitted angle and load knot:

* the healthy knee: ``c_int'(F) = k c_int(F)`` (``k`` > 0: a laxer or stiffer healthy knee);
* the injured knee: ``c_def'(F) = k (c_int(F) + s (c_def(F) - c_int(F)))`` (``s`` >= 0 scales the
  extra laxity of the ACL tear, which is >= 0 and only on the anterior/internal branch).

Unit scales give the fitted curves bit for bit. Where a scaled compliance leaves the curves'
stiffness bounds (:data:`~kneebrace.laxity.MAX_STIFFNESS`, the knee's
:class:`~kneebrace.laxity.MinStiffness`) it is clipped and integrated again from the zero-load
displacement, so every curve stays strictly increasing (c > 0), C1, exactly invertible, and the
injured knee is never stiffer than its healthy one; the posterior/external branch (F <= 0) of the
injured knee is the scaled healthy one bit for bit, as in the fitted pair (thesis Sec. 3.3.5.1,
3.3.6.1). Scaling takes about 2 ms per knee pair, against seconds for a fit.

>>> from kneebrace.laxity import default_knee_models
>>> knees = default_knee_models()
>>> intact, injured = scaled_knee_pair(knees["intact"], knees["deficient"], extra_ap_scale=2.0)
>>> base = anterior_side_to_side_mm(knees["intact"], knees["deficient"])
>>> round(anterior_side_to_side_mm(intact, injured) / base, 6)
2.0
"""

from __future__ import annotations

import numpy as np

from kneebrace.conventions import DOFS
from kneebrace.laxity.curve import MAX_STIFFNESS, MonotoneCurve
from kneebrace.laxity.knee import KneeLaxityModel
from kneebrace.plant import LaxityModel

__all__ = [
    "SIDE_TO_SIDE_FLEXION_DEG",
    "SIDE_TO_SIDE_LOAD_N",
    "anterior_side_to_side_mm",
    "scaled_knee_pair",
]

#: Flexion of the anterior side-to-side difference, deg (arthrometer tests: Lachman position).
SIDE_TO_SIDE_FLEXION_DEG = 30.0
#: Anterior load of the side-to-side difference, N (30 lb, the KT-1000/2000 passive test).
SIDE_TO_SIDE_LOAD_N = 133.0


def _integrated(knots: np.ndarray, compliance: np.ndarray, zero_disp: float) -> np.ndarray:
    """Displacement at the knots of a piecewise-linear compliance, ``zero_disp`` at F = 0."""
    zero = int(np.flatnonzero(knots == 0.0)[0])
    steps = 0.5 * np.diff(knots) * (compliance[:-1] + compliance[1:])
    disp = np.empty_like(knots)
    disp[zero] = zero_disp
    disp[zero + 1 :] = zero_disp + np.cumsum(steps[zero:])
    disp[:zero] = zero_disp - np.cumsum(steps[:zero][::-1])[::-1]
    return disp


def _scaled_pair(
    base: MonotoneCurve, torn: MonotoneCurve, k: float, s: float, low: float, high: float
) -> tuple[MonotoneCurve, MonotoneCurve]:
    """One angle's healthy and injured curve scaled (module docstring).

    Written as the fitted curve plus its change, so unit scales give the fitted curves bit for
    bit; where a stiffness bound binds, the clipped compliance is integrated again.
    """
    knots = base.knots_load
    c_int = base.compliance + (k - 1.0) * base.compliance
    c_def = (
        torn.compliance
        + (k * s - 1.0) * (torn.compliance - base.compliance)
        + (k - 1.0) * (base.compliance)
    )
    zero = knots == 0.0
    x0 = float(base.displacement[zero][0])
    inside = (
        np.all((c_int >= low) & (c_int <= high))
        and np.all((c_def >= low) & (c_def <= high))
        and np.all(c_def >= c_int)
    )
    if inside:
        x_int = base.displacement + (k - 1.0) * (base.displacement - x0)
        x_def = (
            torn.displacement
            + (k * s - 1.0) * (torn.displacement - base.displacement)
            + (k - 1.0) * (base.displacement - x0)
        )
    else:
        c_int = np.clip(c_int, low, high)
        c_def = np.maximum(np.clip(c_def, low, high), c_int)
        c_def[knots <= 0] = c_int[knots <= 0]
        x_int, x_def = _integrated(knots, c_int, x0), _integrated(knots, c_def, x0)
    return (
        MonotoneCurve(knots.copy(), c_int, x_int),
        MonotoneCurve(knots.copy(), c_def, x_def),
    )


def scaled_knee_pair(
    intact: KneeLaxityModel,
    deficient: KneeLaxityModel,
    *,
    intact_ap_scale: float = 1.0,
    intact_ie_scale: float = 1.0,
    extra_ap_scale: float = 1.0,
    extra_ie_scale: float = 1.0,
) -> tuple[KneeLaxityModel, KneeLaxityModel]:
    """The healthy and injured knee with scaled compliance (see the module docstring).

    Parameters
    ----------
    intact, deficient:
        A fitted pair: ``deficient`` fitted against ``intact``
        (:meth:`~kneebrace.laxity.KneeLaxityModel.fit_deficient`).
    intact_ap_scale, intact_ie_scale:
        ``k`` per DoF, > 0 (1: the fitted healthy knee).
    extra_ap_scale, extra_ie_scale:
        ``s`` per DoF, >= 0 (0: the injured knee equals the healthy one; 1: the fitted tear).

    Raises
    ------
    ValueError
        For scales out of range or a ``deficient`` knee not fitted against ``intact``.
    """
    if deficient.reference is not intact:
        raise ValueError("deficient must be the injured knee fitted against intact")
    scales = {"ap": (intact_ap_scale, extra_ap_scale), "ie": (intact_ie_scale, extra_ie_scale)}
    for dof, (k, s) in scales.items():
        if not (np.isfinite(k) and k > 0 and np.isfinite(s) and s >= 0):
            raise ValueError(f"{dof.upper()} scales need k > 0 and s >= 0, got {k!r}, {s!r}")
    healthy: dict[str, tuple[MonotoneCurve, ...]] = {}
    injured: dict[str, tuple[MonotoneCurve, ...]] = {}
    for dof in DOFS:
        k, s = scales[dof]
        low = 1.0 / MAX_STIFFNESS[dof]
        high = 1.0 / deficient.min_stiffness.for_dof(dof)
        pairs = zip(intact.curves[dof], deficient.curves[dof], strict=True)
        healthy_curves, injured_curves = [], []
        for base, torn in pairs:
            healthy_curve, injured_curve = _scaled_pair(base, torn, k, s, low, high)
            healthy_curves.append(healthy_curve)
            injured_curves.append(injured_curve)
        healthy[dof], injured[dof] = tuple(healthy_curves), tuple(injured_curves)
    new_intact = intact.with_curves(healthy)
    return new_intact, deficient.with_curves(injured, reference=new_intact)


def anterior_side_to_side_mm(
    intact: LaxityModel,
    deficient: LaxityModel,
    *,
    load_n: float = SIDE_TO_SIDE_LOAD_N,
    flexion_deg: float = SIDE_TO_SIDE_FLEXION_DEG,
) -> float:
    """Anterior side-to-side difference, mm: injured minus healthy anterior translation from
    zero load to ``load_n`` (N) at ``flexion_deg`` (deg), what an arthrometer reports."""
    loads = np.array([0.0, load_n])
    injured = deficient.ap_displacement_mm(loads, flexion_deg)
    healthy = intact.ap_displacement_mm(loads, flexion_deg)
    return float((injured[1] - injured[0]) - (healthy[1] - healthy[0]))
