"""Inverse-plant feedforward (thesis Sec. 4.4.1, Eq. 4.1-4.2).

Identification, as the thesis did it (Sec. 4.4.1, Appendix J): sweep the braced ACL-deficient
plant with no external load,

* AP: the same force ``a`` on both PAMs, 0..f_max -> AP displacement ``x(a)`` (decreasing);
* IE: a medial-lateral difference ``m`` from -f_max to f_max, the other PAM at 0 N
  (``m > 0``: medial pulls) -> IE rotation ``phi(m)`` (increasing);

and invert the curves: ``f(x)`` is the AP force component that holds the unloaded knee at ``x``,
``g(phi)`` the IE force component that holds it at ``phi``. Between identified flexion angles the
inverse is linear in force at fixed displacement (the thesis's linear-interpolant surface,
Sec. 5.6); outside the swept range it continues linearly with the end slope.

Feedforward (Eq. 4.1-4.2): ``F_AP = f(x_ref) - f(x_meas)``, ``F_IE = g(phi_ref) - g(phi_meas)``.

The one-sample loop. The measurement is the previous sample's (as a real sensor gives it). On a
static plant ``f(x_meas)`` is, near zero load, the force already applied, so the literal Eq. 4.1
gives ``F_k = f(x_ref) - F_{k-1} - d``: a loop gain of -1 that chatters between full correction
and none. The thesis's Simulink model solved that loop in continuous time, where it settles at the
fixed point ``F = f(x_ref) - f(x(F))``. :class:`InversePlantFeedforward` uses the discrete
*relaxation* ``F_k = (1 - alpha) F_{k-1} + alpha (f(x_ref) - f(x_meas))``, which has the same fixed
point and, for the unit loop gain of the static plant, is dead-beat at ``alpha = 0.5`` (the default;
``alpha = 1`` is the literal Eq. 4.1 and is kept to show the chatter).
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import numpy.typing as npt

from kneebrace.conventions import PAM_MAX_FORCE_N

__all__ = [
    "THESIS_FLEXION_GRID_DEG",
    "InversePlantFeedforward",
    "InversePlantTables",
    "check_relaxation",
    "identify_inverse_plant",
]

Array = npt.NDArray[np.float64]

THESIS_FLEXION_GRID_DEG = (0.0, 30.0, 60.0, 90.0)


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
    """

    flexion_deg: Array
    ap_displacement_mm: Array
    ap_force_component_n: Array
    ie_rotation_deg: Array
    ie_force_component_n: Array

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
        if len(angles) == 1:
            rows: tuple[tuple[float, list[float], list[float]], ...] = ((1.0, xs[0], ys[0]),)
        else:
            j = min(max(bisect.bisect_right(angles, flexion_deg) - 1, 0), len(angles) - 2)
            w = min(max((flexion_deg - angles[j]) / (angles[j + 1] - angles[j]), 0.0), 1.0)
            rows = ((1.0 - w, xs[j], ys[j]), (w, xs[j + 1], ys[j + 1]))
        total = 0.0
        for weight, x, y in rows:
            if weight == 0.0:
                continue
            value = _interp_scalar(reference, x, y)
            if measured is not None:
                value -= _interp_scalar(measured, x, y)
            total += weight * value
        return total

    def _evaluate(
        self, xs: Array, ys: Array, value: npt.ArrayLike, flexion_deg: npt.ArrayLike
    ) -> Array:
        value_arr, flexion = np.broadcast_arrays(
            np.asarray(value, dtype=float), np.asarray(flexion_deg, dtype=float)
        )
        angles = self.flexion_deg
        if len(angles) == 1:
            return _interp_linear_extrapolate(value_arr, xs[0], ys[0])
        index = np.clip(np.searchsorted(angles, flexion, side="right") - 1, 0, len(angles) - 2)
        weight = np.clip((flexion - angles[index]) / (angles[index + 1] - angles[index]), 0, 1)
        out = np.empty(value_arr.shape)
        for j in np.unique(index):
            sel = index == j
            low = _interp_linear_extrapolate(value_arr[sel], xs[j], ys[j])
            high = _interp_linear_extrapolate(value_arr[sel], xs[j + 1], ys[j + 1])
            out[sel] = (1.0 - weight[sel]) * low + weight[sel] * high
        return out


def _interp_scalar(x: float, xp: list[float], fp: list[float]) -> float:
    """:func:`_interp_linear_extrapolate` for one value (the tables are increasing in ``xp``)."""
    k = min(max(bisect.bisect_right(xp, x) - 1, 0), len(xp) - 2)
    return fp[k] + (fp[k + 1] - fp[k]) * (x - xp[k]) / (xp[k + 1] - xp[k])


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
) -> InversePlantTables:
    """Sweep the braced deficient knee with no external load (thesis Sec. 4.4.1).

    Parameters
    ----------
    plant:
        A :class:`kneebrace.plant.KneeBracePlant`.
    flexion_deg:
        Flexion angles to identify at, deg (the thesis: 0, 30, 60, 90).
    f_max_n:
        Maximum PAM force of the sweep, N.
    ap_steps, ie_steps:
        Sweep points (AP from 0 to f_max; IE from -f_max to f_max).
    """
    angles = np.asarray(sorted(flexion_deg), dtype=float)
    ap_component = np.linspace(0.0, f_max_n, ap_steps)
    ie_component = np.linspace(-f_max_n, f_max_n, ie_steps)
    theta_ap = np.repeat(angles, ap_steps)
    a = np.tile(ap_component, len(angles))
    x, _ = plant.solve_braced(theta_ap, 0.0, 0.0, a, a)
    theta_ie = np.repeat(angles, ie_steps)
    m = np.tile(ie_component, len(angles))
    _, phi = plant.solve_braced(theta_ie, 0.0, 0.0, np.maximum(m, 0.0), np.maximum(-m, 0.0))
    x = x.reshape(len(angles), ap_steps)
    phi = phi.reshape(len(angles), ie_steps)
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
    )


def check_relaxation(relaxation: object) -> float:
    """``relaxation`` as a float if it is a number in (0, 1], else ValueError."""
    if isinstance(relaxation, bool) or not isinstance(relaxation, int | float):
        raise ValueError(f"relaxation must be a number in (0, 1], got {relaxation!r}")
    if not 0.0 < relaxation <= 1.0:
        raise ValueError(f"relaxation must be in (0, 1], got {relaxation}")
    return float(relaxation)


@dataclass
class InversePlantFeedforward:
    """Per-sample Eq. 4.1-4.2 with the relaxation described in the module docstring.

    Parameters
    ----------
    tables:
        The identified inverse plant.
    relaxation:
        ``alpha`` in (0, 1]; 0.5 (default) is the discrete equivalent of the thesis's continuous
        loop, 1.0 the literal one-sample Eq. 4.1 (chatters on a static plant).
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
