"""One knee's laxity over flexion 0-90 deg: :class:`KneeLaxityModel`, fitted with
:meth:`KneeLaxityModel.fit_intact` (a healthy knee, or any knee on its own) or
:meth:`KneeLaxityModel.fit_deficient` (an injured knee against its healthy reference).

Built from the curves of :mod:`kneebrace.laxity.curve`, blended across flexion by
:mod:`kneebrace.laxity.interpolation`, with the extra laxity of :mod:`kneebrace.laxity.deficient`.
The module is one class of about 500 lines: its queries in the compliance and the stiffness
direction, in both interpolation modes, share the private knot tables and read best together.
"""

from __future__ import annotations

from collections.abc import Collection, Mapping
from dataclasses import dataclass, field, replace
from types import MappingProxyType
from typing import Final, Literal

import numpy as np
import numpy.typing as npt

from kneebrace.conventions import DOFS, FLEXION_MAX_DEG, FLEXION_MIN_DEG, LOAD_LIMIT, as_dof
from kneebrace.datasets import COLUMNS, Dof, LaxityData
from kneebrace.errors import OperatingRangeError
from kneebrace.laxity.curve import (
    DEFAULT_SMOOTHING,
    MAX_STIFFNESS,
    MinStiffness,
    MonotoneCurve,
    _within,
    default_load_knots,
    fit_monotone_curve,
)
from kneebrace.laxity.deficient import (
    ExtraLaxityShape,
    _check_angles_against_reference,
    _extra_laxity_curve,
    _fit_extra_laxity,
    _shaped_extra_laxity_curve,
)
from kneebrace.laxity.interpolation import _solve_increasing, _Tables

__all__ = [
    "INTERPOLATIONS",
    "THESIS_LINEAR_FITS",
    "DataOffsets",
    "Interpolation",
    "KneeLaxityModel",
]

Interpolation = Literal["displacement", "load"]
INTERPOLATIONS: Final = ("displacement", "load")


#: Fits that are straight lines (thesis App. F.2/G.2: ``fit(..., 'poly1')`` for IE at 0 deg,
#: where the data are flat and noisy).
THESIS_LINEAR_FITS: Final = frozenset({("ie", 0.0)})


DataOffsets = Mapping[str, Mapping[float, Mapping[float, float]]]


@dataclass(frozen=True, eq=False)
class KneeLaxityModel:
    """Fitted laxity of one knee (intact or deficient) over flexion 0-90 deg.

    Build with :meth:`fit_intact` or :meth:`fit_deficient`. All query methods are vectorised,
    broadcast their two arguments and raise :class:`~kneebrace.errors.OperatingRangeError` for
    flexion outside 0-90 deg, loads outside AP +-400 N / IE +-12 500 N*mm (Sec. 3.7), or
    displacements outside the range those loads produce at the queried flexion.

    Attributes
    ----------
    data:
        The laxity data the model was fitted to.
    interpolation:
        ``"displacement"`` (default; x(F, θ) = (1-w) x_a(F) + w x_b(F), the fix proposed in
        Sec. 3.6.2) or ``"load"`` (the thesis surface: F(x, θ) = (1-w) F_a(x) + w F_b(x)).
    min_stiffness:
        Minimum stiffness every curve keeps.
    curves:
        Per DoF (``"ap"``, ``"ie"``), the fitted curve at each fitted angle.
    flexion_deg_by_dof:
        Per DoF, the fitted flexion angles (deg).
    extra_laxity_ratio:
        Per DoF and fitted angle, the compliance ratio g >= 1 of the anterior/internal branch
        relative to the reference knee (all 1.0 for a knee fitted without reference).
    reference:
        The intact knee this (deficient) knee was fitted against, or ``None``.
    data_offsets:
        The displacement offsets (mm or deg) applied to :attr:`data` before fitting (empty: the
        measured data were fitted as they are), see :meth:`fit`.
    """

    data: LaxityData
    interpolation: Interpolation
    min_stiffness: MinStiffness
    curves: Mapping[str, tuple[MonotoneCurve, ...]]
    flexion_deg_by_dof: Mapping[str, tuple[float, ...]]
    extra_laxity_ratio: Mapping[str, tuple[float, ...]]
    reference: KneeLaxityModel | None = None
    data_offsets: DataOffsets = field(default_factory=dict)
    _own: Mapping[str, _Tables] = field(default_factory=dict, repr=False)
    _extra: Mapping[str, _Tables] = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        if self.interpolation not in INTERPOLATIONS:
            raise ValueError(f"interpolation must be one of {INTERPOLATIONS}")

    @classmethod
    def fit_intact(
        cls,
        data: LaxityData,
        *,
        interpolation: Interpolation = "displacement",
        min_stiffness: MinStiffness = MinStiffness(),  # noqa: B008 (frozen, immutable)
        linear_fits: Collection[tuple[str, float]] = THESIS_LINEAR_FITS,
        smoothing: float = DEFAULT_SMOOTHING,
        data_offsets: DataOffsets | None = None,
    ) -> KneeLaxityModel:
        """Fit a knee on its own: a healthy (ACL-intact) knee, or any knee without reference.

        Parameters
        ----------
        data:
            Laxity data of this knee.
        interpolation:
            ``"displacement"`` or ``"load"``, see the class docstring.
        min_stiffness:
            Minimum stiffness of every curve.
        linear_fits:
            ``(dof, flexion_deg)`` pairs fitted with a straight line (default: IE at 0 deg, as
            the thesis).
        smoothing:
            Curvature penalty weight, see :func:`~kneebrace.laxity.curve.fit_monotone_curve`.
        data_offsets:
            Per DoF, angle and data load, an offset (mm or deg) added to every data displacement
            at that load before fitting (default ``None``: the data as measured).
            ``kneebrace.calibration`` uses this to place each curve within the data's error
            (e.g. between the two differing zero-load readings) jointly with the brace,
            ``docs/calibration.md``. :attr:`data` stays the measured data, so fit errors are
            still reported against the measurements.

        Raises
        ------
        ValueError
            If ``data_offsets`` names a DoF, angle or load that the data lack, or an offset is
            not finite.
        """
        offsets = _frozen_offsets(data, data_offsets or {})
        curves: dict[str, tuple[MonotoneCurve, ...]] = {}
        angles: dict[str, tuple[float, ...]] = {}
        for dof in DOFS:
            angles[dof] = data.flexion_angles_deg(dof)
            blocks = [
                _offset_block(data.block(dof, a), offsets.get(dof, {}).get(a, {}))
                for a in angles[dof]
            ]
            knots = default_load_knots([blk[0] for blk in blocks], LOAD_LIMIT[dof])
            curves[dof] = tuple(
                fit_monotone_curve(
                    loads,
                    disps,
                    min_stiffness=min_stiffness.for_dof(dof),
                    max_stiffness=MAX_STIFFNESS[dof],
                    load_limit=LOAD_LIMIT[dof],
                    linear=(dof, angle) in linear_fits,
                    knots_load=knots,
                    smoothing=smoothing,
                )
                for angle, (loads, disps, _) in zip(angles[dof], blocks, strict=True)
            )
        return cls(
            data=data,
            interpolation=interpolation,
            min_stiffness=min_stiffness,
            curves=curves,
            flexion_deg_by_dof=angles,
            extra_laxity_ratio={dof: tuple(1.0 for _ in angles[dof]) for dof in DOFS},
            data_offsets=offsets,
            _own={dof: _Tables.from_curves(angles[dof], curves[dof]) for dof in DOFS},
        )

    @classmethod
    def fit_deficient(
        cls,
        data: LaxityData,
        *,
        reference: KneeLaxityModel,
        interpolation: Interpolation = "displacement",
        min_stiffness: MinStiffness = MinStiffness(),  # noqa: B008 (frozen, immutable)
        extra_laxity_shapes: Mapping[str, Mapping[float, ExtraLaxityShape]] | None = None,
    ) -> KneeLaxityModel:
        """Fit an injured (ACL-deficient) knee against its healthy ``reference`` knee.

        Its posterior (AP) and external (IE) branches *are* the reference's (thesis Sec.
        3.3.5.1, 3.3.6.1: the ACL restrains anterior translation and internal rotation only) and
        only its anterior/internal data are fitted, as extra laxity
        (:mod:`kneebrace.laxity.deficient`).

        Parameters
        ----------
        data:
            Laxity data of the injured knee.
        reference:
            The intact (healthy) knee fitted on the same subject (:meth:`fit_intact`).
        interpolation:
            ``"displacement"`` or ``"load"``, see the class docstring.
        min_stiffness:
            Minimum stiffness of every curve.
        extra_laxity_shapes:
            Per DoF and angle, an :class:`~kneebrace.laxity.deficient.ExtraLaxityShape`
            replacing the ratio-g extra laxity there (default ``None``: the ratio g at every
            angle). See :meth:`with_extra_laxity_shapes`.

        Raises
        ------
        KneebraceDataError
            If the injured knee has flexion angles its reference lacks.
        ValueError
            If an extra-laxity shape is infeasible.
        """
        _check_angles_against_reference(data, reference)
        curves: dict[str, tuple[MonotoneCurve, ...]] = {}
        angles: dict[str, tuple[float, ...]] = {}
        ratios: dict[str, tuple[float, ...]] = {}
        for dof in DOFS:
            angles[dof] = reference.flexion_deg_by_dof[dof]
            ratios[dof], curves[dof] = _fit_extra_laxity(
                data, reference, dof, min_stiffness.for_dof(dof)
            )
        model = cls(
            data=data,
            interpolation=interpolation,
            min_stiffness=min_stiffness,
            curves=curves,
            flexion_deg_by_dof=angles,
            extra_laxity_ratio=ratios,
            reference=reference,
        )
        own, extra = model._injured_tables(curves, reference)
        model = replace(model, _own=own, _extra=extra)
        return model.with_extra_laxity_shapes(extra_laxity_shapes) if extra_laxity_shapes else model

    def with_extra_laxity_shapes(
        self, shapes: Mapping[str, Mapping[float, ExtraLaxityShape]]
    ) -> KneeLaxityModel:
        """This injured knee with the extra laxity at some angles given by a profile (no refit of
        the other angles).

        At each ``(dof, angle)`` of ``shapes`` the anterior/internal branch becomes the reference
        curve plus the :class:`ExtraLaxityShape` profile through the injured point at the largest
        load (the FE point); F <= 0 stays the reference's bit for bit. ``extra_laxity_ratio``
        there reports the mean compliance ratio over [0, F_end], (x(F_end) - x(0)) divided by the
        reference's. Used by :mod:`kneebrace.calibration`, cheap (no least squares).

        Raises
        ------
        ValueError
            If this knee has no reference, a DoF/angle is unknown or has no injured data with
            F > 0, or a profile is infeasible (see :func:`_shaped_extra_laxity_curve`).
        """
        reference = self.reference
        if reference is None:
            raise ValueError("extra-laxity shapes apply to an injured knee (fitted with reference)")
        curves, ratios = dict(self.curves), dict(self.extra_laxity_ratio)
        for key, per_angle in shapes.items():
            dof = as_dof(key)
            angles = reference.flexion_deg_by_dof[dof]
            dof_curves, dof_ratios = list(curves[dof]), list(ratios[dof])
            for angle, shape in per_angle.items():
                if angle not in angles or angle not in self.data.flexion_angles_deg(dof):
                    raise ValueError(f"no {dof.upper()} data at {angle:g} deg for a shape")
                loads, disps, _ = self.data.block(dof, angle)
                if not np.any(loads > 0):
                    raise ValueError(
                        f"no {dof.upper()} injured data with load > 0 at {angle:g} deg"
                    )
                end_load = float(loads.max())
                end_disp = float(np.mean(disps[loads == end_load]))
                j = angles.index(angle)
                base = reference.curves[dof][j]
                curve = _shaped_extra_laxity_curve(
                    base, shape, end_load, end_disp, self.min_stiffness.for_dof(dof)
                )
                dof_curves[j] = curve
                k = int(np.flatnonzero(base.knots_load == end_load)[0])
                zero = int(np.flatnonzero(base.knots_load == 0.0)[0])
                dof_ratios[j] = float(
                    (curve.displacement[k] - curve.displacement[zero])
                    / (base.displacement[k] - base.displacement[zero])
                )
            curves[dof], ratios[dof] = tuple(dof_curves), tuple(dof_ratios)
        own, extra = self._injured_tables(curves, reference)
        return replace(self, curves=curves, extra_laxity_ratio=ratios, _own=own, _extra=extra)

    def _injured_tables(
        self, curves: Mapping[str, tuple[MonotoneCurve, ...]], reference: KneeLaxityModel
    ) -> tuple[dict[str, _Tables], dict[str, _Tables]]:
        """Evaluation tables of injured-knee curves and of their extra laxity over
        ``reference`` (what load mode adds to the reference's load-mode surface)."""
        own = {
            dof: _Tables.from_curves(self.flexion_deg_by_dof[dof], curves[dof]) for dof in curves
        }
        extra = {
            dof: _Tables(
                reference._own[dof].angles,
                reference._own[dof].knots,
                own[dof].disp - reference._own[dof].disp,
                own[dof].comp - reference._own[dof].comp,
            )
            for dof in curves
        }
        return own, extra

    def with_reference(self, reference: KneeLaxityModel) -> KneeLaxityModel:
        """This injured knee's ratio-g extra laxity on another reference knee, g not refitted.

        Every curve becomes :func:`_extra_laxity_curve` of the new reference's curve with this
        knee's :attr:`extra_laxity_ratio` (so F <= 0 is the new reference bit for bit); profiles
        set by :meth:`with_extra_laxity_shapes` are dropped (apply them again). The injured data
        points are matched exactly only where the new reference equals the old one on that
        branch: a fast path for calibration loops (:mod:`kneebrace.calibration`); use
        :meth:`fit` for a final model.

        Raises
        ------
        ValueError
            If this knee has no reference or the new reference has other angles or knots.
        """
        if self.reference is None:
            raise ValueError("with_reference applies to an injured knee (fitted with reference)")
        curves: dict[str, tuple[MonotoneCurve, ...]] = {}
        for dof in ("ap", "ie"):
            if reference.flexion_deg_by_dof[dof] != self.flexion_deg_by_dof[dof] or any(
                not np.array_equal(new.knots_load, old.knots_load)
                for new, old in zip(reference.curves[dof], self.curves[dof], strict=True)
            ):
                raise ValueError("the new reference must have the same angles and load knots")
            curves[dof] = tuple(
                _extra_laxity_curve(base, g, self.min_stiffness.for_dof(dof))
                for base, g in zip(reference.curves[dof], self.extra_laxity_ratio[dof], strict=True)
            )
        own, extra = self._injured_tables(curves, reference)
        return replace(self, reference=reference, curves=curves, _own=own, _extra=extra)

    def with_curves(
        self,
        curves: Mapping[str, tuple[MonotoneCurve, ...]],
        *,
        reference: KneeLaxityModel | None = None,
    ) -> KneeLaxityModel:
        """This knee with other curves on the same angles and load knots (no refit).

        For an injured knee ``reference`` is its new healthy reference knee (default: the one it
        has); its extra laxity ratio is recomputed as the injured/reference displacement ratio
        between zero and the largest measured load of each angle. :attr:`data` stays the data the
        original curves were fitted to. Used by :mod:`kneebrace.laxity.scaling` (virtual
        patients scaled from the cadaver knees).

        Raises
        ------
        ValueError
            If a DoF, an angle or a curve's load knots differ from this knee's.
        """
        for dof in DOFS:
            new, old = curves[dof], self.curves[dof]
            if len(new) != len(old) or any(
                not np.array_equal(a.knots_load, b.knots_load)
                for a, b in zip(new, old, strict=True)
            ):
                raise ValueError(f"new {dof.upper()} curves need this knee's angles and load knots")
        frozen: dict[str, tuple[MonotoneCurve, ...]] = {dof: tuple(curves[dof]) for dof in DOFS}
        if self.reference is None:
            if reference is not None:
                raise ValueError("a reference applies to an injured knee only")
            own: dict[str, _Tables] = {
                dof: _Tables.from_curves(self.flexion_deg_by_dof[dof], frozen[dof]) for dof in DOFS
            }
            return replace(self, curves=frozen, _own=own)
        healthy = self.reference if reference is None else reference
        ratios: dict[str, tuple[float, ...]] = {}
        for dof in DOFS:
            top = self.measured_load_range(dof)[1]
            dof_ratios = []
            for curve, base in zip(frozen[dof], healthy.curves[dof], strict=True):
                zero = np.array([0.0, top])
                injured = curve.displacement_at(zero)
                healthy_x = base.displacement_at(zero)
                dof_ratios.append(float((injured[1] - injured[0]) / (healthy_x[1] - healthy_x[0])))
            ratios[dof] = tuple(dof_ratios)
        injured_own, extra = self._injured_tables(frozen, healthy)
        return replace(
            self,
            curves=frozen,
            reference=healthy,
            extra_laxity_ratio=ratios,
            _own=injured_own,
            _extra=extra,
        )

    @property
    def fitted_flexion_deg(self) -> tuple[float, ...]:
        """Sorted union of the fitted flexion angles of both DoFs (deg)."""
        return tuple(
            sorted(set(self.flexion_deg_by_dof["ap"]) | set(self.flexion_deg_by_dof["ie"]))
        )

    def with_interpolation(self, mode: Interpolation) -> KneeLaxityModel:
        """The same fitted knee with another interpolation across flexion (no refit)."""
        if mode not in INTERPOLATIONS:
            raise ValueError(f"interpolation must be one of {INTERPOLATIONS}, got {mode!r}")
        reference = None if self.reference is None else self.reference.with_interpolation(mode)
        return replace(self, interpolation=mode, reference=reference)

    def measured_load_range(self, dof: Dof) -> tuple[float, float]:
        """Lowest and highest load (N or N*mm) of the laxity data behind this knee's ``dof``
        curves, over all fitted angles: beyond them each curve is its end stiffness continued
        (:mod:`kneebrace.extrapolation`). An injured knee's posterior/external branch is its
        reference's curve, so its lower end is the reference's data."""
        loads = self.data.table(dof)[COLUMNS[dof][1]].to_numpy(dtype=float)  # all angles
        if self.reference is None:
            return float(loads.min()), float(loads.max())
        return self.reference.measured_load_range(dof)[0], float(loads.max())

    def displacement_tables(
        self, dof: Dof
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The knot tables ``"displacement"`` mode evaluates, as copies: fitted angles (deg),
        load knots (N or N*mm), and displacement (mm or deg) and compliance at the knots, one
        row per angle. What :mod:`kneebrace.kernel.pack` packs for the compiled kernel."""
        own = self._own[dof]
        return own.angles.copy(), own.knots.copy(), own.disp.copy(), own.comp.copy()

    # -- compliance direction -----------------------------------------------------------------
    def ap_displacement_mm(
        self, ap_force_n: npt.ArrayLike, flexion_deg: npt.ArrayLike
    ) -> np.ndarray:
        """AP tibial translation (mm, + anterior) under AP load ``ap_force_n`` (N, + anterior)."""
        return self._forward("ap", ap_force_n, flexion_deg)[0]

    def ie_rotation_deg(
        self, ie_torque_nmm: npt.ArrayLike, flexion_deg: npt.ArrayLike
    ) -> np.ndarray:
        """IE tibial rotation (deg, + internal) under IE torque ``ie_torque_nmm`` (N*mm)."""
        return self._forward("ie", ie_torque_nmm, flexion_deg)[0]

    def ap_compliance_mm_per_n(
        self, ap_force_n: npt.ArrayLike, flexion_deg: npt.ArrayLike
    ) -> np.ndarray:
        """d(AP displacement)/d(AP force) in mm/N; always <= 1 / min AP stiffness."""
        return self._forward("ap", ap_force_n, flexion_deg)[1]

    def ie_compliance_deg_per_nmm(
        self, ie_torque_nmm: npt.ArrayLike, flexion_deg: npt.ArrayLike
    ) -> np.ndarray:
        """d(IE rotation)/d(IE torque) in deg/(N*mm); always <= 1 / min IE stiffness."""
        return self._forward("ie", ie_torque_nmm, flexion_deg)[1]

    def displacement_and_compliance(
        self, dof: Dof, load: npt.ArrayLike, flexion_deg: npt.ArrayLike
    ) -> tuple[np.ndarray, np.ndarray]:
        """Displacement (mm or deg) and compliance (mm/N or deg/(N*mm)) in one evaluation."""
        return self._forward(dof, load, flexion_deg)

    # -- stiffness direction (inverse) --------------------------------------------------------
    def ap_force_n(
        self, ap_displacement_mm: npt.ArrayLike, flexion_deg: npt.ArrayLike
    ) -> np.ndarray:
        """AP load (N) that holds the tibia at ``ap_displacement_mm`` (mm)."""
        return self._inverse("ap", ap_displacement_mm, flexion_deg)

    def ie_torque_nmm(
        self, ie_rotation_deg: npt.ArrayLike, flexion_deg: npt.ArrayLike
    ) -> np.ndarray:
        """IE torque (N*mm) that holds the tibia at ``ie_rotation_deg`` (deg)."""
        return self._inverse("ie", ie_rotation_deg, flexion_deg)

    def ap_stiffness_n_per_mm(
        self, ap_displacement_mm: npt.ArrayLike, flexion_deg: npt.ArrayLike
    ) -> np.ndarray:
        """dF/dx (N/mm) at AP displacement ``ap_displacement_mm`` (mm)."""
        load = self.ap_force_n(ap_displacement_mm, flexion_deg)
        return 1.0 / self.ap_compliance_mm_per_n(load, flexion_deg)

    def ie_stiffness_nmm_per_deg(
        self, ie_rotation_deg: npt.ArrayLike, flexion_deg: npt.ArrayLike
    ) -> np.ndarray:
        """dT/dθ (N*mm/deg) at IE rotation ``ie_rotation_deg`` (deg)."""
        load = self.ie_torque_nmm(ie_rotation_deg, flexion_deg)
        return 1.0 / self.ie_compliance_deg_per_nmm(load, flexion_deg)

    def displacement_range(
        self, dof: Dof, flexion_deg: npt.ArrayLike
    ) -> tuple[np.ndarray, np.ndarray]:
        """Displacement (mm or deg) at the lower and upper operating load limit."""
        flex = _check_flexion(flexion_deg)
        limit = LOAD_LIMIT[dof]
        lo = self._forward(dof, np.full(flex.shape, -limit), flex)[0]
        hi = self._forward(dof, np.full(flex.shape, limit), flex)[0]
        return lo, hi

    # -- internals ----------------------------------------------------------------------------
    def _forward(
        self, dof: Dof, load: npt.ArrayLike, flexion_deg: npt.ArrayLike
    ) -> tuple[np.ndarray, np.ndarray]:
        limit = LOAD_LIMIT[dof]
        load_arr, flex = np.broadcast_arrays(
            np.asarray(load, dtype=float), _check_flexion(flexion_deg)
        )
        _within(load_arr, -limit, limit, what=f"{COLUMNS[dof][1]}")
        shape = load_arr.shape
        x, c = self._forward_flat(dof, load_arr.ravel(), flex.ravel())
        return x.reshape(shape), c.reshape(shape)

    def _forward_flat(
        self, dof: Dof, load: np.ndarray, flex: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        own = self._own[dof]
        a, b, w = own.weights(flex)
        if self.interpolation == "displacement":
            return own.disp_forward(load, a, b, w)
        if self.reference is None:
            return own.load_forward(load, a, b, w)
        x, c = self.reference._own[dof].load_forward(load, a, b, w)
        ex, ec = self._extra[dof].disp_forward(load, a, b, w)
        return x + ex, c + ec

    def _inverse(self, dof: Dof, disp: npt.ArrayLike, flexion_deg: npt.ArrayLike) -> np.ndarray:
        limit = LOAD_LIMIT[dof]
        disp_arr, flex = np.broadcast_arrays(
            np.asarray(disp, dtype=float), _check_flexion(flexion_deg)
        )
        shape = disp_arr.shape
        x, th = disp_arr.ravel(), flex.ravel()
        own = self._own[dof]
        a, b, w = own.weights(th)
        if self.interpolation == "displacement":
            lo, hi = own.disp_ends(a, b, w)
        else:
            lo = self._forward_flat(dof, np.full(x.shape, -limit), th)[0]
            hi = self._forward_flat(dof, np.full(x.shape, limit), th)[0]
        # Round-off slack: the range ends come from a separate (possibly iterative) evaluation.
        slack = 1e-9 * (hi - lo)
        bad = ~(np.isfinite(x) & (x >= lo - slack) & (x <= hi + slack))
        if np.any(bad):
            i = int(np.flatnonzero(bad)[0])
            raise OperatingRangeError(
                f"{COLUMNS[dof][2]} {x[i]:g} at flexion {th[i]:g} deg is outside "
                f"[{lo[i]:g}, {hi[i]:g}], the range of loads +-{limit:g} "
                f"({int(np.count_nonzero(bad))} value(s))"
            )
        if self.interpolation == "displacement":
            load = own.disp_inverse(x, a, b, w)
        elif self.reference is None:
            load = own.load_inverse(x, a, b, w)[0]
        else:
            load = self._deficient_load_mode_inverse(dof, x, th, a, b, w)
        return np.clip(load, -limit, limit).reshape(shape)

    def _deficient_load_mode_inverse(
        self,
        dof: Dof,
        x: np.ndarray,
        flex: np.ndarray,
        a: np.ndarray,
        b: np.ndarray,
        w: np.ndarray,
    ) -> np.ndarray:
        base = self.reference._own[dof]  # type: ignore[union-attr]
        extra = self._extra[dof]
        limit = LOAD_LIMIT[dof]
        base_load = base.load_inverse(x, a, b, w)[0]
        # For F <= 0 the extra laxity is zero, so the base inverse is exact there.
        positive = np.flatnonzero(base_load > 0)
        load = base_load.copy()
        if positive.size:

            def fun(f: np.ndarray, sel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
                s = positive[sel]
                xb, cb = base.load_forward(f, a[s], b[s], w[s])
                xe, ce = extra.disp_forward(f, a[s], b[s], w[s])
                return xb + xe, cb + ce

            upper = np.minimum(base_load[positive], limit)
            load[positive] = _solve_increasing(
                fun, x[positive], np.zeros(positive.size), upper, 0.5 * upper
            )
        return load


def _frozen_offsets(data: LaxityData, offsets: DataOffsets) -> DataOffsets:
    """Validated read-only copy of ``offsets`` (see :meth:`KneeLaxityModel.fit`)."""
    out: dict[str, Mapping[float, Mapping[float, float]]] = {}
    for key, per_angle in offsets.items():
        dof = as_dof(key)
        angles = data.flexion_angles_deg(dof)
        dof_out: dict[float, Mapping[float, float]] = {}
        for angle, per_load in per_angle.items():
            if angle not in angles:
                raise ValueError(f"no {dof.upper()} data at {angle:g} deg for a data offset")
            loads = data.block(dof, angle)[0]
            for load, offset in per_load.items():
                if not np.any(loads == load):
                    raise ValueError(
                        f"no {dof.upper()} data at load {load:g} and {angle:g} deg for an offset"
                    )
                if not np.isfinite(offset):
                    raise ValueError(f"data offset must be finite, got {offset!r}")
            dof_out[float(angle)] = MappingProxyType(
                {float(k): float(v) for k, v in per_load.items()}
            )
        out[dof] = MappingProxyType(dof_out)
    return MappingProxyType(out)


def _offset_block(
    block: tuple[np.ndarray, np.ndarray, np.ndarray], offsets: Mapping[float, float]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    loads, disps, rows = block
    if not offsets:
        return block
    shifted = disps.copy()
    for load, offset in offsets.items():
        shifted[loads == load] += offset
    return loads, shifted, rows


def _check_flexion(flexion_deg: npt.ArrayLike) -> np.ndarray:
    return _within(flexion_deg, FLEXION_MIN_DEG, FLEXION_MAX_DEG, what="flexion_deg")
