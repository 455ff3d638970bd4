"""The static knee-and-brace plant (thesis Ch. 3).

For every sample the tibia sits where the knee's laxity load balances the external load plus the
brace load (thesis Sec. 3.1: the Simulink model is treated as static):

.. math::

    F_{lax}(x, \\theta) = F_{ext} + F_{brace}(x, \\varphi, \\theta, f_m, f_l), \\qquad
    T_{lax}(\\varphi, \\theta) = T_{ext} + T_{brace}(x, \\varphi, \\theta, f_m, f_l)

solved for three knees under identical loads and flexion: ACL intact, ACL deficient, and ACL
deficient with the brace. The two unbraced knees need no solve: they are the laxity model's
compliance curves evaluated at the external load. The braced knee is a 2x2 nonlinear system
(the PAM lines of action move with the tibia), solved by a vectorized Newton iteration started
from the unbraced deficient knee.

Loads beyond the measured range. The laxity data cover far less than gait loads (the cadaver:
AP +-99.8 N, IE +-5 159.7 N*mm); beyond them every laxity curve is its end stiffness continued
(constant compliance, monotone, C1), for all three knees, up to the hard limit of external loads
(AP +-800 N, IE +-25 000 N*mm, :data:`~kneebrace.conventions.LOAD_HARD_LIMIT`;
:class:`~kneebrace.errors.OperatingRangeError` beyond). The thesis allowed external loads only
within +-400 N / +-12 500 N*mm (Sec. 3.7); lifting that wall is listed in ``docs/model.md``.
:attr:`PlantState.outside_measured_range` flags the extrapolated samples
(:mod:`kneebrace.extrapolation`) and :attr:`PlantState.outside_operating_range` those whose
braced-knee load (external plus brace) leaves +-400 N / +-12 500 N*mm, the span of the fitted
knot tables.

Examples
--------
A linear knee (1 mm per 10 N, 1 deg per 1000 N*mm) with a brace that pulls straight back:

>>> import numpy as np
>>> from kneebrace.plant import KneeBracePlant, LinearKnee, LinearBrace
>>> knee = LinearKnee(ap_stiffness_n_per_mm=10.0, ie_stiffness_nmm_per_deg=1000.0)
>>> plant = KneeBracePlant(intact=knee, deficient=knee, brace=LinearBrace(lever_arm_mm=50.0))
>>> state = plant.solve(30.0, 100.0, 0.0, 20.0, 20.0)
>>> float(state.deficient_ap_mm), float(state.braced_ap_mm)
(10.0, 6.0)
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Literal, Protocol

import numpy as np
import numpy.typing as npt

from kneebrace.conventions import (
    AP_LOAD_HARD_LIMIT_N,
    FLEXION_MAX_DEG,
    FLEXION_MIN_DEG,
    IE_TORQUE_HARD_LIMIT_NMM,
    LOAD_LIMIT,
    Dof,
)
from kneebrace.errors import OperatingRangeError
from kneebrace.extrapolation import LoadRange, outside_load_range

__all__ = [
    "OFFLINE_NEWTON_ITERATIONS",
    "BraceModel",
    "KneeBracePlant",
    "LaxityModel",
    "LinearBrace",
    "LinearKnee",
    "LoadDerivatives",
    "PlantState",
    "check_operating_range",
]

ArrayLike = npt.ArrayLike
Array = npt.NDArray[np.float64]


class LaxityModel(Protocol):
    """What the plant needs of a fitted knee (see :class:`kneebrace.laxity.KneeLaxityModel`).

    ``dof`` is ``"ap"`` (load N, displacement mm) or ``"ie"`` (load N*mm, displacement deg).
    """

    def ap_displacement_mm(self, ap_force_n: ArrayLike, flexion_deg: ArrayLike) -> Array: ...

    def ie_rotation_deg(self, ie_torque_nmm: ArrayLike, flexion_deg: ArrayLike) -> Array: ...

    def displacement_and_compliance(
        self, dof: Literal["ap", "ie"], load: ArrayLike, flexion_deg: ArrayLike
    ) -> tuple[Array, Array]: ...

    def measured_load_range(self, dof: Literal["ap", "ie"]) -> LoadRange: ...


class LoadDerivatives(Protocol):
    """Brace loads and pose derivatives (:class:`kneebrace.geometry.BraceLoadDerivatives`)."""

    @property
    def ap_force_n(self) -> Array: ...
    @property
    def ie_torque_nmm(self) -> Array: ...
    @property
    def dap_dap_n_per_mm(self) -> Array: ...
    @property
    def dap_die_n_per_deg(self) -> Array: ...
    @property
    def die_dap_nmm_per_mm(self) -> Array: ...
    @property
    def die_die_nmm_per_deg(self) -> Array: ...


class BraceModel(Protocol):
    """Brace loads on the tibia for given pose and PAM forces (see :mod:`kneebrace.geometry`)."""

    def loads(
        self,
        flexion_deg: ArrayLike,
        ap_displacement_mm: ArrayLike,
        ie_rotation_deg: ArrayLike,
        f_medial_n: ArrayLike,
        f_lateral_n: ArrayLike,
    ) -> tuple[Array, Array]: ...

    def loads_with_derivatives(
        self,
        flexion_deg: ArrayLike,
        ap_displacement_mm: ArrayLike,
        ie_rotation_deg: ArrayLike,
        f_medial_n: ArrayLike,
        f_lateral_n: ArrayLike,
    ) -> LoadDerivatives: ...


@dataclass(frozen=True)
class LinearKnee:
    """An analytic knee with constant stiffness: the test case with a known equilibrium.

    Attributes
    ----------
    ap_stiffness_n_per_mm:
        AP stiffness in N/mm, > 0.
    ie_stiffness_nmm_per_deg:
        IE stiffness in N*mm/deg, > 0.
    ap_offset_mm, ie_offset_deg:
        Displacement at zero load (mm, deg).
    """

    ap_stiffness_n_per_mm: float
    ie_stiffness_nmm_per_deg: float
    ap_offset_mm: float = 0.0
    ie_offset_deg: float = 0.0

    def __post_init__(self) -> None:
        if not (self.ap_stiffness_n_per_mm > 0 and self.ie_stiffness_nmm_per_deg > 0):
            raise ValueError("LinearKnee stiffnesses must be positive")

    def ap_displacement_mm(self, ap_force_n: ArrayLike, flexion_deg: ArrayLike) -> Array:
        force = np.asarray(ap_force_n, dtype=float)
        return (
            self.ap_offset_mm
            + force / self.ap_stiffness_n_per_mm
            + 0.0 * np.asarray(flexion_deg, dtype=float)
        )

    def ie_rotation_deg(self, ie_torque_nmm: ArrayLike, flexion_deg: ArrayLike) -> Array:
        torque = np.asarray(ie_torque_nmm, dtype=float)
        return (
            self.ie_offset_deg
            + torque / self.ie_stiffness_nmm_per_deg
            + 0.0 * np.asarray(flexion_deg, dtype=float)
        )

    def displacement_and_compliance(
        self, dof: Literal["ap", "ie"], load: ArrayLike, flexion_deg: ArrayLike
    ) -> tuple[Array, Array]:
        stiffness, offset = self._constants(dof)
        load_arr, _ = np.broadcast_arrays(np.asarray(load, dtype=float), np.asarray(flexion_deg))
        return offset + load_arr / stiffness, np.full(load_arr.shape, 1.0 / stiffness)

    def measured_load_range(self, dof: Dof) -> LoadRange:
        """An analytic knee holds at every load: nothing is extrapolated."""
        return -np.inf, np.inf

    def _constants(self, dof: Dof) -> tuple[float, float]:
        if dof == "ap":
            return self.ap_stiffness_n_per_mm, self.ap_offset_mm
        return self.ie_stiffness_nmm_per_deg, self.ie_offset_deg


@dataclass(frozen=True)
class LinearBrace:
    """An analytic brace whose PAMs pull straight back at a fixed lever arm.

    AP load = -(f_medial + f_lateral) N (posterior); IE torque =
    lever_arm_mm * (f_medial - f_lateral) N*mm (internal when the medial PAM pulls harder).

    Attributes
    ----------
    lever_arm_mm:
        Distance of each PAM's line of action from the tibia's long axis, mm.
    """

    lever_arm_mm: float

    def loads(
        self,
        flexion_deg: ArrayLike,
        ap_displacement_mm: ArrayLike,
        ie_rotation_deg: ArrayLike,
        f_medial_n: ArrayLike,
        f_lateral_n: ArrayLike,
    ) -> tuple[Array, Array]:
        medial = np.asarray(f_medial_n, dtype=float)
        lateral = np.asarray(f_lateral_n, dtype=float)
        shape = np.broadcast_shapes(
            np.shape(flexion_deg), np.shape(ap_displacement_mm), np.shape(ie_rotation_deg)
        )
        zero = np.zeros(shape)
        return zero - (medial + lateral), zero + self.lever_arm_mm * (medial - lateral)

    def loads_with_derivatives(
        self,
        flexion_deg: ArrayLike,
        ap_displacement_mm: ArrayLike,
        ie_rotation_deg: ArrayLike,
        f_medial_n: ArrayLike,
        f_lateral_n: ArrayLike,
    ) -> LoadDerivatives:
        ap, ie = self.loads(
            flexion_deg, ap_displacement_mm, ie_rotation_deg, f_medial_n, f_lateral_n
        )
        zero = np.zeros(np.shape(ap))
        return _Derivatives(ap, ie, zero, zero, zero, zero)


@dataclass(frozen=True)
class _Derivatives:
    ap_force_n: Array
    ie_torque_nmm: Array
    dap_dap_n_per_mm: Array
    dap_die_n_per_deg: Array
    die_dap_nmm_per_mm: Array
    die_die_nmm_per_deg: Array


@dataclass(frozen=True)
class PlantState:
    """The three knees at each sample (arrays of one shape; units in the names)."""

    intact_ap_mm: Array
    intact_ie_deg: Array
    deficient_ap_mm: Array
    deficient_ie_deg: Array
    braced_ap_mm: Array
    braced_ie_deg: Array
    brace_ap_force_n: Array
    brace_ie_torque_nmm: Array
    outside_operating_range: npt.NDArray[np.bool_]
    """The braced knee's load (external plus brace) beyond +-400 N / +-12 500 N*mm."""
    outside_measured_range: npt.NDArray[np.bool_]
    """Extrapolated: a knee's load outside the measured range (:mod:`kneebrace.extrapolation`)."""

    def as_dict(self) -> dict[str, Array]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


class _ExtendedKnee:
    """A laxity model continued linearly (C1) beyond its knot tables (+-400 N, +-12 500 N*mm);
    beyond the measured range the curves are already linear, so this continues the end
    stiffness (module doc)."""

    def __init__(self, model: LaxityModel) -> None:
        self.model = model

    def evaluate(
        self, dof: Literal["ap", "ie"], load: Array, flexion: Array
    ) -> tuple[Array, Array, npt.NDArray[np.bool_]]:
        limit = LOAD_LIMIT[dof]
        clipped = np.clip(load, -limit, limit)
        outside = clipped != load
        displacement, slope = self.model.displacement_and_compliance(dof, clipped, flexion)
        if np.any(outside):
            displacement = displacement + slope * (load - clipped)
        return displacement, slope, outside


#: Newton step (mm, deg) below which the per-sample solve (:mod:`kneebrace.kernel.plant`) stops
#: without a confirming iteration: Newton converges quadratically, so the residual is then of
#: order step^2 (< 1e-9), below the tolerances.
_QUADRATIC_STEP = 1e-5


def check_operating_range(
    flexion_deg: Array, ap_force_n: Array, ie_torque_nmm: Array, *, what: str = "external load"
) -> None:
    """Raise :class:`OperatingRangeError` naming the first sample outside flexion 0-90 deg or
    beyond the hard load limit (AP +-800 N, IE +-25 000 N*mm; ``docs/model.md``), if any.

    Loads between the measured range and the hard limit are extrapolated and counted
    (:mod:`kneebrace.extrapolation`), not refused.
    """
    checks = (
        ("flexion_deg", flexion_deg, FLEXION_MIN_DEG, FLEXION_MAX_DEG, "deg", "the model's range"),
        (
            "ap_force_n",
            ap_force_n,
            -AP_LOAD_HARD_LIMIT_N,
            AP_LOAD_HARD_LIMIT_N,
            "N",
            _HARD_LIMIT_REASON,
        ),
        (
            "ie_torque_nmm",
            ie_torque_nmm,
            -IE_TORQUE_HARD_LIMIT_NMM,
            IE_TORQUE_HARD_LIMIT_NMM,
            "N*mm",
            _HARD_LIMIT_REASON,
        ),
    )
    for name, values, low, high, unit, reason in checks:
        values = np.asarray(values, dtype=float)
        bad = ~np.isfinite(values) | (values < low) | (values > high)
        if np.any(bad):
            index = int(np.flatnonzero(bad.ravel())[0])
            value = float(values.ravel()[index])
            raise OperatingRangeError(
                f"{what}: {name} = {value:g} {unit} at sample {index} is outside "
                f"[{low:g}, {high:g}] {unit}, {reason}"
            )


#: Why the hard limit is where it is, in the words of its error message.
_HARD_LIMIT_REASON = (
    "the knee model's hard limit (twice the thesis's +-400 N / +-12 500 N*mm): beyond it the "
    "extrapolated knee stops being meaningful"
)


#: Newton iterations an offline solve may take (the inverse-plant sweep, the bounds): started
#: from the unbraced pose, far from the solution (up to 240 N a PAM in the fine sweep, 80 N with
#: gait loads in a bound's multi-start) a lax knee needs more than a live sample's 30. Measured:
#: 6 of the default cohort's 1000 virtual knees (``kneebrace.cohort``) need more than 30 in the
#: sweep; all converge within 200.
OFFLINE_NEWTON_ITERATIONS = 200


class KneeBracePlant:
    """ACL intact, ACL deficient and braced ACL deficient knee under identical loads.

    Parameters
    ----------
    intact, deficient:
        Fitted laxity models (:class:`kneebrace.laxity.KneeLaxityModel` or any
        :class:`LaxityModel`).
    brace:
        The brace (:class:`kneebrace.geometry.BraceGeometry` wrapped by
        :func:`kneebrace.geometry.as_brace_model`, or any :class:`BraceModel`).
    tolerance_mm, tolerance_deg:
        Newton stops when both residuals are below these (mm, deg).
    max_iterations:
        Newton iteration cap; a sample that has not converged by then raises RuntimeError.
    """

    def __init__(
        self,
        *,
        intact: LaxityModel,
        deficient: LaxityModel,
        brace: BraceModel,
        tolerance_mm: float = 1e-7,
        tolerance_deg: float = 1e-7,
        max_iterations: int = 30,
    ) -> None:
        self.intact = intact
        self.deficient = deficient
        self.brace = brace
        self._intact = _ExtendedKnee(intact)
        self._deficient = _ExtendedKnee(deficient)
        self.tolerance_mm = tolerance_mm
        self.tolerance_deg = tolerance_deg
        self.max_iterations = max_iterations

    def solve(
        self,
        flexion_deg: ArrayLike,
        ap_force_n: ArrayLike,
        ie_torque_nmm: ArrayLike,
        f_medial_n: ArrayLike,
        f_lateral_n: ArrayLike,
    ) -> PlantState:
        """Static equilibrium of the three knees, vectorized over samples.

        Parameters
        ----------
        flexion_deg:
            Knee flexion, deg, within 0-90.
        ap_force_n, ie_torque_nmm:
            External AP load (N, + anterior) and IE torque (N*mm, + internal), within the
            hard limit (:func:`check_operating_range`).
        f_medial_n, f_lateral_n:
            PAM forces (N, >= 0) acting on the braced knee.
        """
        flexion, ap_force, ie_torque, medial, lateral = np.broadcast_arrays(
            *(
                np.asarray(v, dtype=float)
                for v in (flexion_deg, ap_force_n, ie_torque_nmm, f_medial_n, f_lateral_n)
            )
        )
        check_operating_range(flexion, ap_force, ie_torque)
        if not (np.all(np.isfinite(medial)) and np.all(np.isfinite(lateral))):
            raise ValueError("PAM forces must be finite")
        if np.any(medial < 0) or np.any(lateral < 0):
            raise ValueError("PAM forces pull only: f_medial_n and f_lateral_n must be >= 0")

        intact_ap, intact_ie, deficient_ap, deficient_ie = self._unbraced(
            flexion, ap_force, ie_torque
        )
        braced_ap, braced_ie, brace_ap, brace_ie, outside = self._solve_braced(
            flexion, ap_force, ie_torque, medial, lateral, deficient_ap, deficient_ie
        )
        measured = (self.measured_load_range("ap"), self.measured_load_range("ie"))
        extrapolated = outside_load_range(ap_force, ie_torque, *measured) | outside_load_range(
            ap_force + brace_ap, ie_torque + brace_ie, *measured
        )
        return PlantState(
            intact_ap_mm=intact_ap,
            intact_ie_deg=intact_ie,
            deficient_ap_mm=deficient_ap,
            deficient_ie_deg=deficient_ie,
            braced_ap_mm=braced_ap,
            braced_ie_deg=braced_ie,
            brace_ap_force_n=brace_ap,
            brace_ie_torque_nmm=brace_ie,
            outside_operating_range=outside,
            outside_measured_range=extrapolated,
        )

    def solve_unbraced(
        self, flexion_deg: ArrayLike, ap_force_n: ArrayLike, ie_torque_nmm: ArrayLike
    ) -> tuple[Array, Array, Array, Array]:
        """The healthy and the injured knee without the brace, vectorized over samples: intact
        AP (mm) and IE (deg), deficient AP (mm) and IE (deg), as :meth:`solve` gives them
        (without the braced knee's Newton solve). Arguments as :meth:`solve`."""
        flexion, ap_force, ie_torque = np.broadcast_arrays(
            *(np.asarray(v, dtype=float) for v in (flexion_deg, ap_force_n, ie_torque_nmm))
        )
        check_operating_range(flexion, ap_force, ie_torque)
        return self._unbraced(flexion, ap_force, ie_torque)

    def _unbraced(
        self, flexion: Array, ap_force: Array, ie_torque: Array
    ) -> tuple[Array, Array, Array, Array]:
        return (
            self._intact.evaluate("ap", ap_force, flexion)[0],
            self._intact.evaluate("ie", ie_torque, flexion)[0],
            self._deficient.evaluate("ap", ap_force, flexion)[0],
            self._deficient.evaluate("ie", ie_torque, flexion)[0],
        )

    def measured_load_range(self, dof: Dof) -> LoadRange:
        """Loads (N or N*mm) at which both knees were measured: the intersection of their
        :meth:`~kneebrace.laxity.KneeLaxityModel.measured_load_range` (the cadaver: AP
        +-99.764 N, IE +-5 159.7 N*mm). Outside it a sample counts as extrapolated."""
        intact = self.intact.measured_load_range(dof)
        deficient = self.deficient.measured_load_range(dof)
        return max(intact[0], deficient[0]), min(intact[1], deficient[1])

    def solve_braced(
        self,
        flexion_deg: ArrayLike,
        ap_force_n: ArrayLike,
        ie_torque_nmm: ArrayLike,
        f_medial_n: ArrayLike,
        f_lateral_n: ArrayLike,
        *,
        max_iterations: int | None = None,
    ) -> tuple[Array, Array]:
        """Only the braced knee: ``(ap_displacement_mm, ie_rotation_deg)``, vectorized.

        ``max_iterations``: Newton iterations allowed (default :attr:`max_iterations`); a sweep
        far beyond the PAMs' range, started from the unbraced pose, may need more."""
        flexion, ap_force, ie_torque, medial, lateral = np.broadcast_arrays(
            *(
                np.asarray(v, dtype=float)
                for v in (flexion_deg, ap_force_n, ie_torque_nmm, f_medial_n, f_lateral_n)
            )
        )
        x0 = self._deficient.evaluate("ap", ap_force, flexion)[0]
        phi0 = self._deficient.evaluate("ie", ie_torque, flexion)[0]
        ap, ie, _, _, _ = self._solve_braced(
            flexion, ap_force, ie_torque, medial, lateral, x0, phi0, max_iterations
        )
        return ap, ie

    def _solve_braced(
        self,
        flexion: Array,
        ap_force: Array,
        ie_torque: Array,
        medial: Array,
        lateral: Array,
        x: Array,
        phi: Array,
        max_iterations: int | None = None,
    ) -> tuple[Array, Array, Array, Array, npt.NDArray[np.bool_]]:
        # Newton on r(x, phi) = (x - X(F_ext + F_b), phi - PHI(T_ext + T_b)); the Jacobian from
        # the laxity compliances and the brace's analytic pose derivatives. Converged samples
        # drop out of the active set.
        x = np.array(x, dtype=float, copy=True)
        phi = np.array(phi, dtype=float, copy=True)
        brace_ap = np.zeros_like(x)
        brace_ie = np.zeros_like(x)
        outside = np.zeros(x.shape, dtype=bool)
        active = np.arange(x.size)
        flat = [a.ravel() for a in (flexion, ap_force, ie_torque, medial, lateral)]
        xf, phif = x.ravel(), phi.ravel()
        bap, bie, outf = brace_ap.ravel(), brace_ie.ravel(), outside.ravel()
        iterations = self.max_iterations if max_iterations is None else max_iterations
        for _ in range(iterations):
            th, f_ext, t_ext, fm, fl = (a[active] for a in flat)
            xa, pa = xf[active], phif[active]
            d = self.brace.loads_with_derivatives(th, xa, pa, fm, fl)
            x_new, cx, out_ap = self._deficient.evaluate("ap", f_ext + d.ap_force_n, th)
            phi_new, cphi, out_ie = self._deficient.evaluate("ie", t_ext + d.ie_torque_nmm, th)
            r1 = xa - x_new
            r2 = pa - phi_new
            done = (np.abs(r1) < self.tolerance_mm) & (np.abs(r2) < self.tolerance_deg)
            finished = active[done]
            bap[finished] = d.ap_force_n[done]
            bie[finished] = d.ie_torque_nmm[done]
            outf[finished] = (out_ap | out_ie)[done]
            if np.all(done):
                return x, phi, brace_ap, brace_ie, outside
            j11 = 1.0 - cx * d.dap_dap_n_per_mm
            j12 = -cx * d.dap_die_n_per_deg
            j21 = -cphi * d.die_dap_nmm_per_mm
            j22 = 1.0 - cphi * d.die_die_nmm_per_deg
            det = j11 * j22 - j12 * j21
            keep = ~done
            idx = active[keep]
            xf[idx] = xa[keep] - ((j22 * r1 - j12 * r2) / det)[keep]
            phif[idx] = pa[keep] - ((-j21 * r1 + j11 * r2) / det)[keep]
            active = idx
        raise RuntimeError(f"braced-knee equilibrium did not converge in {iterations} iterations")
