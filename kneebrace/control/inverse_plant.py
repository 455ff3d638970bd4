"""Inverse-plant controller (thesis Sec. 4.4.1, Eq. 4.1-4.2): a state feedback on the measured pose.

Identification, as the thesis did it (Sec. 4.4.1, Appendix J): sweep the braced ACL-deficient
plant with no external load,

* AP: the same force ``a`` on both PAMs, 0..f_max -> AP displacement ``x(a)`` (decreasing);
* IE: a medial-lateral difference ``m`` from -f_max to f_max, the other PAM at 0 N
  (``m > 0``: medial pulls) -> IE rotation ``phi(m)`` (increasing);

and invert the curves: ``f(x)`` is the AP force component that holds the unloaded knee at ``x``,
``g(phi)`` the IE force component that holds it at ``phi``.

Eq. 4.1-4.2, ``F_AP = f(x_ref) - f(x_meas)``, ``F_IE = g(phi_ref) - g(phi_meas)``, is a
feedback on the measured pose: it vanishes when the measurement equals the reference. The
measurement is the previous sample's (as a real sensor gives it), so the law is a discrete loop.
:class:`InversePlantFeedforward` (the name is kept for the columns ``feedforward_*_n`` that REST,
the dashboard and the CSV exports use) runs it relaxed,
``F_k = (1 - alpha) F_{k-1} + alpha (f(x_ref) - f(x_meas))``, which has the fixed point
``F = f(x_ref) - f(x(F))`` of the thesis's continuous-time Simulink loop.

Loop gain. Linearised about a pose, a change ``dF`` of the applied force components changes
``f(x_meas)`` by ``G dF`` one sample later, with ``G = [[f' dx/dF_AP, f' dx/dF_IE],
[g' dphi/dF_AP, g' dphi/dF_IE]]`` (:func:`loop_gain`): the identified inverse's slope times the
braced knee's compliance at the present load. The errors then evolve as
``dF_k = ((1 - alpha) I - alpha G) dF_{k-1}``; for a scalar gain ``G`` the factor is
``1 - alpha (1 + G)``, stable for ``-1 < G < 2 / alpha - 1`` (:func:`relaxation_stability_limit`:
3 at ``alpha = 0.5``, 1 at the literal ``alpha = 1``, where an exact inverse, ``G = 1``,
alternates for ever). ``alpha = 0.5`` at ``G = 1`` is dead-beat; elsewhere it is not.

Two identifications (:data:`INVERSE_PLANT_VARIANTS`):

* ``"fine"`` (default): every 1 deg of flexion (:data:`FINE_FLEXION_GRID_DEG`); between two
  angles the unloaded knee's displacement is blended at fixed force component and the blend
  inverted (``between_angles="displacement"``, as the knee model blends its laxity curves,
  docs/model.md); the AP sweep extended beyond the PAMs' range (:data:`FINE_AP_EXTENSION_N`,
  anteriorly as a virtual push) so that the inverse covers the AP displacements of the loaded
  knee; beyond the sweep the tables continue linearly, as the thesis's. Its loop gain stays
  below 3 over the flexion x load range (tests/kneebrace/test_inverse_plant.py).
* ``"thesis"``: only the knee's fitted flexion angles (the thesis's 0/30/60/90 deg), linear in
  force at fixed displacement between them (the thesis's linear-interpolant surface, Sec. 5.6;
  ``between_angles="force"``) and continued linearly with the end slopes. Interpolated between
  0 and 30 deg, where the 0 deg IE curve is nearly rigid, and extrapolated under load, its loop
  gain exceeds 3 (the relaxed loop then diverges until the slew limit holds it: a PAM command
  alternating every sample). Kept to reproduce the thesis's set-up (docs/controller.md).
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass, field
from functools import cached_property
from typing import Literal, get_args

import numpy as np
import numpy.typing as npt

from kneebrace.conventions import PAM_MAX_FORCE_N
from kneebrace.plant import OFFLINE_NEWTON_ITERATIONS

__all__ = [
    "BETWEEN_ANGLES",
    "EXTRAPOLATIONS",
    "BetweenAngles",
    "FINE_AP_EXTENSION_N",
    "FINE_FLEXION_GRID_DEG",
    "INVERSE_PLANT_VARIANTS",
    "THESIS_FLEXION_GRID_DEG",
    "Extrapolation",
    "InversePlantFeedforward",
    "InversePlantTables",
    "InversePlantVariant",
    "check_relaxation",
    "identify_inverse_plant",
    "iteration_spectral_radius",
    "loop_gain",
    "relaxation_stability_limit",
]

Array = npt.NDArray[np.float64]

THESIS_FLEXION_GRID_DEG = (0.0, 30.0, 60.0, 90.0)
#: The default identification grid: every 1 deg of the knee's 0-90 deg range.
FINE_FLEXION_GRID_DEG = tuple(float(a) for a in range(91))
#: The default AP sweep's extension beyond the PAM range, N of AP component (3 f_max: a push
#: of about 280 N anteriorly, :func:`identify_inverse_plant`).
FINE_AP_EXTENSION_N = 3.0 * PAM_MAX_FORCE_N

#: Beyond the swept displacements: continue ``"linear"`` ly with the end slopes (both variants),
#: or ``"hold"`` the end values (an option: Eq. 4.1 then does nothing where reference and
#: measurement both lie beyond the sweep, e.g. anterior of the unpulled knee without the AP
#: extension).
Extrapolation = Literal["hold", "linear"]
EXTRAPOLATIONS: tuple[str, ...] = get_args(Extrapolation)
#: Between identified flexion angles: blend the ``"displacement"`` of the unloaded knee at fixed
#: force component and invert the blend (default), or blend the ``"force"`` component at fixed
#: displacement (the thesis's linear-interpolant surface, the ``"thesis"`` variant).
BetweenAngles = Literal["displacement", "force"]
BETWEEN_ANGLES: tuple[str, ...] = get_args(BetweenAngles)
#: How the inverse plant is identified (the module docstring).
InversePlantVariant = Literal["fine", "thesis"]
INVERSE_PLANT_VARIANTS: tuple[str, ...] = get_args(InversePlantVariant)


@dataclass(frozen=True)
class InversePlantTables:
    """Identified inverse plant: per flexion angle, displacement -> force-component tables.

    Attributes
    ----------
    flexion_deg:
        Identified flexion angles, deg, increasing.
    ap_displacement_mm:
        Shape (angles, n_ap): AP displacement of the unloaded braced knee, increasing along
        axis 1 (the force component decreases along it).
    ap_force_component_n:
        Matching AP force components, N (same force on both PAMs).
    ie_rotation_deg:
        Shape (angles, n_ie): IE rotation, increasing along axis 1.
    ie_force_component_n:
        Matching IE force components (medial minus lateral), N.
    extrapolation:
        Beyond the swept displacements: ``"hold"`` the end values, or ``"linear"``.
    between_angles:
        Between identified angles (:data:`BetweenAngles`); ``"displacement"`` needs the same
        force components at every angle (as :func:`identify_inverse_plant` sweeps them).
    """

    flexion_deg: Array
    ap_displacement_mm: Array
    ap_force_component_n: Array
    ie_rotation_deg: Array
    ie_force_component_n: Array
    extrapolation: Extrapolation = "linear"
    between_angles: BetweenAngles = "force"

    def __post_init__(self) -> None:
        if self.extrapolation not in EXTRAPOLATIONS:
            raise ValueError(
                f"extrapolation must be one of {EXTRAPOLATIONS}, got {self.extrapolation!r}"
            )
        if self.between_angles not in BETWEEN_ANGLES:
            raise ValueError(
                f"between_angles must be one of {BETWEEN_ANGLES}, got {self.between_angles!r}"
            )
        if self.between_angles == "displacement":
            for ys in (self.ap_force_component_n, self.ie_force_component_n):
                if np.any(ys != ys[:1]):
                    raise ValueError(
                        "between_angles='displacement' needs the same force components at "
                        "every identified angle"
                    )

    def f_ap(self, ap_displacement_mm: npt.ArrayLike, flexion_deg: npt.ArrayLike) -> Array:
        """Eq. 4.1's ``f(x)``: AP force component (N) that holds the unloaded knee at ``x``."""
        return self._evaluate(
            self.ap_displacement_mm, self.ap_force_component_n, ap_displacement_mm, flexion_deg
        )

    def g_ie(self, ie_rotation_deg: npt.ArrayLike, flexion_deg: npt.ArrayLike) -> Array:
        """Eq. 4.2's ``g(phi)``: IE force component (N) that holds the unloaded knee at ``phi``."""
        return self._evaluate(
            self.ie_rotation_deg, self.ie_force_component_n, ie_rotation_deg, flexion_deg
        )

    @cached_property
    def _lists(self) -> dict[str, tuple[list[float], list[list[float]], list[list[float]]]]:
        angles = self.flexion_deg.tolist()
        return {
            "ap": (angles, self.ap_displacement_mm.tolist(), self.ap_force_component_n.tolist()),
            "ie": (angles, self.ie_rotation_deg.tolist(), self.ie_force_component_n.tolist()),
        }

    def force_component_scalar(self, dof: str, value: float, flexion_deg: float) -> float:
        """:meth:`f_ap` (``dof="ap"``) or :meth:`g_ie` (``"ie"``) for one sample, plain Python."""
        return self.force_differences_scalar(dof, value, None, flexion_deg)

    def force_differences_scalar(
        self, dof: str, reference: float, measured: float | None, flexion_deg: float
    ) -> float:
        """``f(reference) - f(measured)`` (Eq. 4.1-4.2) for one sample, the flexion weights
        found once; ``measured=None`` gives ``f(reference)``."""
        angles, xs, ys = self._lists[dof]
        linear = self.extrapolation == "linear"
        if len(angles) == 1:
            j, w = 0, 0.0
        else:
            j = min(max(bisect.bisect_right(angles, flexion_deg) - 1, 0), len(angles) - 2)
            w = min(max((flexion_deg - angles[j]) / (angles[j + 1] - angles[j]), 0.0), 1.0)
        if self.between_angles == "displacement":
            upper = xs[j + 1] if len(angles) > 1 else xs[0]
            value = _inverse_of_blend_scalar(reference, xs[j], upper, w, ys[j], linear)
            if measured is not None:
                value -= _inverse_of_blend_scalar(measured, xs[j], upper, w, ys[j], linear)
            return value
        rows: tuple[tuple[float, list[float], list[float]], ...]
        if len(angles) == 1:
            rows = ((1.0, xs[0], ys[0]),)
        else:
            rows = ((1.0 - w, xs[j], ys[j]), (w, xs[j + 1], ys[j + 1]))
        total = 0.0
        for weight, x, y in rows:
            if weight == 0.0:
                continue
            value = _interp_scalar(reference, x, y, linear)
            if measured is not None:
                value -= _interp_scalar(measured, x, y, linear)
            total += weight * value
        return total

    def _evaluate(
        self, xs: Array, ys: Array, value: npt.ArrayLike, flexion_deg: npt.ArrayLike
    ) -> Array:
        value_arr, flexion = np.broadcast_arrays(
            np.asarray(value, dtype=float), np.asarray(flexion_deg, dtype=float)
        )
        angles = self.flexion_deg
        linear = self.extrapolation == "linear"
        interp = _interp_linear_extrapolate if linear else _interp_hold
        if len(angles) == 1:
            return interp(value_arr, xs[0], ys[0])
        index = np.clip(np.searchsorted(angles, flexion, side="right") - 1, 0, len(angles) - 2)
        weight = np.clip((flexion - angles[index]) / (angles[index + 1] - angles[index]), 0, 1)
        out = np.empty(value_arr.shape)
        for j in np.unique(index):
            sel = index == j
            w = weight[sel]
            if self.between_angles == "displacement":
                blend = (1.0 - w)[:, None] * xs[j] + w[:, None] * xs[j + 1]
                out[sel] = _inverse_of_blend(value_arr[sel], blend, ys[j], linear)
                continue
            low = interp(value_arr[sel], xs[j], ys[j])
            high = interp(value_arr[sel], xs[j + 1], ys[j + 1])
            out[sel] = (1.0 - w) * low + w * high
        return out


def _inverse_of_blend(value: Array, blend: Array, fp: Array, linear: bool) -> Array:
    """Per row ``i``: the force at displacement ``value[i]`` on the table ``blend[i]`` (increasing)
    against ``fp``, held or continued linearly beyond it (:func:`_inverse_of_blend_scalar`)."""
    n = fp.size
    if not linear:
        value = np.clip(value, blend[:, 0], blend[:, -1])
    k = np.clip(np.sum(blend[:, 1:-1] <= value[:, None], axis=1), 0, n - 2)
    rows = np.arange(value.size)
    x0, x1 = blend[rows, k], blend[rows, k + 1]
    return np.asarray(fp[k] + (fp[k + 1] - fp[k]) * (value - x0) / (x1 - x0), dtype=float)


def _inverse_of_blend_scalar(
    value: float, low: list[float], high: list[float], w: float, fp: list[float], linear: bool
) -> float:
    """The force at displacement ``value`` on the table ``(1 - w) low + w high`` against ``fp``:
    the inverse of the unloaded knee's displacement blended between two identified angles at
    fixed force component (the kernel's ``inverse_of_blend``, operation for operation)."""
    n = len(fp)
    if not linear:
        first = (1.0 - w) * low[0] + w * high[0]
        last = (1.0 - w) * low[n - 1] + w * high[n - 1]
        value = min(max(value, first), last)
    lo, hi = 0, n - 1
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if (1.0 - w) * low[mid] + w * high[mid] <= value:
            lo = mid
        else:
            hi = mid
    x0 = (1.0 - w) * low[lo] + w * high[lo]
    x1 = (1.0 - w) * low[lo + 1] + w * high[lo + 1]
    return fp[lo] + (fp[lo + 1] - fp[lo]) * (value - x0) / (x1 - x0)


def _interp_scalar(x: float, xp: list[float], fp: list[float], linear: bool) -> float:
    """:func:`_interp_linear_extrapolate` (``linear``) or :func:`_interp_hold` for one value (the
    tables are increasing in ``xp``)."""
    if not linear:
        x = min(max(x, xp[0]), xp[-1])
    k = min(max(bisect.bisect_right(xp, x) - 1, 0), len(xp) - 2)
    return fp[k] + (fp[k + 1] - fp[k]) * (x - xp[k]) / (xp[k + 1] - xp[k])


def _interp_hold(x: Array, xp: Array, fp: Array) -> Array:
    """np.interp: the end values held beyond the table."""
    return np.asarray(np.interp(x, xp, fp), dtype=float)


def _interp_linear_extrapolate(x: Array, xp: Array, fp: Array) -> Array:
    """np.interp, continued linearly with the end slopes instead of held constant."""
    y = np.interp(x, xp, fp)
    below = x < xp[0]
    above = x > xp[-1]
    if np.any(below):
        slope = (fp[1] - fp[0]) / (xp[1] - xp[0])
        y = np.where(below, fp[0] + slope * (x - xp[0]), y)
    if np.any(above):
        slope = (fp[-1] - fp[-2]) / (xp[-1] - xp[-2])
        y = np.where(above, fp[-1] + slope * (x - xp[-1]), y)
    return np.asarray(y, dtype=float)


def identify_inverse_plant(
    plant,
    *,
    flexion_deg: tuple[float, ...] = THESIS_FLEXION_GRID_DEG,
    f_max_n: float = PAM_MAX_FORCE_N,
    ap_steps: int = 33,
    ie_steps: int = 65,
    extrapolation: Extrapolation = "linear",
    between_angles: BetweenAngles = "force",
    extend_to_n: float | None = None,
    extension_steps: int = 24,
) -> InversePlantTables:
    """Sweep the braced deficient knee with no external load (thesis Sec. 4.4.1).

    The defaults are the thesis's identification; the controller's default is
    :func:`kneebrace.loop.identify_patient_inverse_plant` (``variant="fine"``).

    Parameters
    ----------
    plant:
        A :class:`kneebrace.plant.KneeBracePlant`.
    flexion_deg:
        Flexion angles to identify at, deg (the thesis: 0, 30, 60, 90; the default controller:
        :data:`FINE_FLEXION_GRID_DEG`, see :func:`kneebrace.loop.identify_patient_inverse_plant`).
    f_max_n:
        Maximum PAM force of the sweep, N.
    ap_steps, ie_steps:
        Sweep points (AP from 0 to f_max; IE from -f_max to f_max).
    extrapolation, between_angles:
        Beyond the swept displacements and between identified angles
        (:attr:`InversePlantTables.extrapolation`, :attr:`InversePlantTables.between_angles`).
    extend_to_n:
        If set, the AP sweep continues beyond the PAMs' range to AP components of
        ``+-extend_to_n`` (N) in ``extension_steps`` more points each side, so that the inverse
        covers the AP displacements the loaded knee reaches: posteriorly by larger PAM forces,
        anteriorly (a push, which a PAM cannot give) by the external anterior load equal to the
        brace's AP force for that component at the pose reached (the unloaded knee's equilibrium
        is the same to first order). The IE sweep stays within the PAMs' range (extended the
        same way, the IE loop gain reaches 3.7 under 100 N anterior load). None: the thesis's
        sweep over the PAM range only.

    The sweep is one vectorised :meth:`~kneebrace.plant.KneeBracePlant.solve_braced` call per
    DOF and five for the anterior extension (91 angles: about 50 ms).
    """
    angles = np.asarray(sorted(flexion_deg), dtype=float)
    ap_component = np.linspace(0.0, f_max_n, ap_steps)
    ie_component = np.linspace(-f_max_n, f_max_n, ie_steps)
    if extend_to_n is not None:
        if not extend_to_n > f_max_n:
            raise ValueError(f"extend_to_n must exceed f_max_n, got {extend_to_n}")
        beyond = np.linspace(f_max_n, extend_to_n, extension_steps + 1)[1:]
        push = -np.linspace(0.0, extend_to_n, extension_steps + 1)[:0:-1]
        ap_component = np.concatenate([ap_component, beyond])
    theta_ap = np.repeat(angles, ap_component.size)
    a = np.tile(ap_component, len(angles))
    x, _ = plant.solve_braced(theta_ap, 0.0, 0.0, a, a, max_iterations=OFFLINE_NEWTON_ITERATIONS)
    x = x.reshape(len(angles), ap_component.size)
    if extend_to_n is not None:
        x_push = _anterior_extension(plant, angles, push)
        x = np.concatenate([x_push, x], axis=1)
        ap_component = np.concatenate([push, ap_component])
    theta_ie = np.repeat(angles, ie_component.size)
    m = np.tile(ie_component, len(angles))
    _, phi = plant.solve_braced(
        theta_ie,
        0.0,
        0.0,
        np.maximum(m, 0.0),
        np.maximum(-m, 0.0),
        max_iterations=OFFLINE_NEWTON_ITERATIONS,
    )
    phi = phi.reshape(len(angles), ie_component.size)
    if np.any(np.diff(x, axis=1) >= 0):
        raise RuntimeError("AP sweep is not strictly decreasing: the brace cannot be inverted")
    if np.any(np.diff(phi, axis=1) <= 0):
        raise RuntimeError("IE sweep is not strictly increasing: the brace cannot be inverted")
    return InversePlantTables(
        flexion_deg=angles,
        ap_displacement_mm=x[:, ::-1].copy(),
        ap_force_component_n=np.broadcast_to(ap_component[::-1], x.shape).copy(),
        ie_rotation_deg=phi,
        ie_force_component_n=np.broadcast_to(ie_component, phi.shape).copy(),
        extrapolation=extrapolation,
        between_angles=between_angles,
    )


def _anterior_extension(plant, angles: Array, push: Array) -> Array:
    """AP displacement (mm), shape (angles, pushes), of the unloaded braced knee under a virtual
    AP component ``push < 0``: the external anterior load that equals the brace's AP force for
    that component at the pose it produces (found by fixed-point iteration on the pose)."""
    theta = np.repeat(angles, push.size)
    component = np.tile(push, angles.size)
    zero = np.zeros_like(theta)
    x, phi = plant.solve_braced(theta, zero, zero, zero, zero)
    for _ in range(4):
        # Brace AP force per N of AP component (both PAMs at 1 N) at the pose: negative.
        per_n, _ = plant.brace.loads(theta, x, phi, 1.0, 1.0)
        x, phi = plant.solve_braced(
            theta,
            np.asarray(per_n) * component,
            zero,
            zero,
            zero,
            max_iterations=OFFLINE_NEWTON_ITERATIONS,
        )
    return np.asarray(x, dtype=float).reshape(angles.size, push.size)


def loop_gain(
    tables: InversePlantTables,
    plant,
    flexion_deg: npt.ArrayLike,
    ap_force_n: npt.ArrayLike,
    ie_torque_nmm: npt.ArrayLike,
    f_medial_n: npt.ArrayLike,
    f_lateral_n: npt.ArrayLike,
    *,
    step_n: float = 1e-3,
    step_displacement: float = 1e-5,
) -> Array:
    """Loop gain ``G`` of the one-sample Eq. 4.1-4.2 loop at these poses (module docstring).

    ``G[..., i, j]`` is the change of the inverse plant's output for DOF ``i`` (0 = AP: ``f`` of
    the measured AP displacement; 1 = IE: ``g`` of the measured IE rotation) per N of the applied
    force component ``j`` (0 = AP: both PAMs; 1 = IE: medial minus lateral, Eq. 4.4-4.5), at the
    braced knee's equilibrium under the external load and PAM forces given (broadcast together).
    An exact inverse at zero load gives ``G = I``.

    Parameters
    ----------
    tables:
        The identified inverse plant.
    plant:
        The :class:`kneebrace.plant.KneeBracePlant` the loop runs on.
    flexion_deg, ap_force_n, ie_torque_nmm, f_medial_n, f_lateral_n:
        Flexion (deg), external AP load (N, + anterior) and IE torque (N*mm, + internal), PAM
        forces (N, >= 0).
    step_n, step_displacement:
        Forward-difference step of the PAM forces (N, each PAM on its own, so that no force goes
        below 0) and central-difference step of the tables (mm or deg).
    """
    th, load, torque, medial, lateral = np.broadcast_arrays(
        *(
            np.asarray(v, dtype=float)
            for v in (flexion_deg, ap_force_n, ie_torque_nmm, f_medial_n, f_lateral_n)
        )
    )
    x, phi = plant.solve_braced(th, load, torque, medial, lateral)
    x_m, phi_m = plant.solve_braced(th, load, torque, medial + step_n, lateral)
    x_l, phi_l = plant.solve_braced(th, load, torque, medial, lateral + step_n)
    # Per N of medial and of lateral force, then per N of F_AP (both) and of F_IE (half each).
    dx_m, dx_l = (x_m - x) / step_n, (x_l - x) / step_n
    dphi_m, dphi_l = (phi_m - phi) / step_n, (phi_l - phi) / step_n
    h = step_displacement
    slope_f = (tables.f_ap(x + h, th) - tables.f_ap(x - h, th)) / (2.0 * h)
    slope_g = (tables.g_ie(phi + h, th) - tables.g_ie(phi - h, th)) / (2.0 * h)
    gain = np.empty(th.shape + (2, 2))
    gain[..., 0, 0] = slope_f * (dx_m + dx_l)
    gain[..., 0, 1] = slope_f * (dx_m - dx_l) / 2.0
    gain[..., 1, 0] = slope_g * (dphi_m + dphi_l)
    gain[..., 1, 1] = slope_g * (dphi_m - dphi_l) / 2.0
    return gain


def relaxation_stability_limit(relaxation: float) -> float:
    """Largest scalar loop gain for which the relaxed loop converges: ``2 / alpha - 1``
    (3 at ``alpha = 0.5``; 1 at the literal Eq. 4.1, which only oscillates there)."""
    return 2.0 / check_relaxation(relaxation) - 1.0


def iteration_spectral_radius(gain: npt.ArrayLike, relaxation: float) -> Array:
    """Spectral radius of ``(1 - alpha) I - alpha G`` per pose (``gain`` from :func:`loop_gain`,
    shape ``(..., 2, 2)``): the relaxed loop converges where it is below 1."""
    alpha = check_relaxation(relaxation)
    g = np.asarray(gain, dtype=float)
    iteration = (1.0 - alpha) * np.eye(2) - alpha * g
    return np.asarray(np.abs(np.linalg.eigvals(iteration)).max(axis=-1), dtype=float)


def check_relaxation(relaxation: object) -> float:
    """``relaxation`` as a float if it is a number in (0, 1], else ValueError."""
    if isinstance(relaxation, bool) or not isinstance(relaxation, int | float):
        raise ValueError(f"relaxation must be a number in (0, 1], got {relaxation!r}")
    if not 0.0 < relaxation <= 1.0:
        raise ValueError(f"relaxation must be in (0, 1], got {relaxation}")
    return float(relaxation)


@dataclass
class InversePlantFeedforward:
    """Per-sample Eq. 4.1-4.2, a state feedback on the measured pose, relaxed as described in
    the module docstring (the name is historical: it is not a feedforward).

    Parameters
    ----------
    tables:
        The identified inverse plant.
    relaxation:
        ``alpha`` in (0, 1]; 0.5 (default) converges for loop gains below 3 and has the fixed
        point of the thesis's continuous loop; 1.0 is the literal one-sample Eq. 4.1 (alternates
        for ever at the unit loop gain of an exact inverse).
    enabled:
        When False the outputs are zero (thesis Sec. 5.2: "ILC only").
    """

    tables: InversePlantTables
    relaxation: float = 0.5
    enabled: bool = True
    _ap_n: float = field(default=0.0, init=False)
    _ie_n: float = field(default=0.0, init=False)

    def __post_init__(self) -> None:
        check_relaxation(self.relaxation)

    def reset(self) -> None:
        self._ap_n = 0.0
        self._ie_n = 0.0

    def last_output(self) -> tuple[float, float]:
        """The last AP and IE force components (N), held while no measurement arrives."""
        if not self.enabled:
            return 0.0, 0.0
        return self._ap_n, self._ie_n

    def step(
        self,
        *,
        flexion_deg: float,
        reference_ap_mm: float,
        reference_ie_deg: float,
        measured_ap_mm: float,
        measured_ie_deg: float,
    ) -> tuple[float, float]:
        """AP and IE force components (N) for this sample from last sample's measurement."""
        if not self.enabled:
            self._ap_n = self._ie_n = 0.0
            return 0.0, 0.0
        difference = self.tables.force_differences_scalar
        f_ap = difference("ap", reference_ap_mm, measured_ap_mm, flexion_deg)
        f_ie = difference("ie", reference_ie_deg, measured_ie_deg, flexion_deg)
        alpha = self.relaxation
        self._ap_n = (1.0 - alpha) * self._ap_n + alpha * f_ap
        self._ie_n = (1.0 - alpha) * self._ie_n + alpha * f_ie
        return self._ap_n, self._ie_n
