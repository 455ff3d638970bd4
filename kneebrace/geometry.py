"""Brace geometry: the two PAM lines of action and the loads they put on the tibia.

One module of about 650 lines on purpose: the frames defined below are used by the loads, their
derivatives and the drawing's poses alike, through the same private trigonometry; split, the
frame conventions would be stated in two places.

The brace has one pneumatic artificial muscle (PAM) on the medial and one on the lateral side of
the knee (thesis Sec. 2.6.1, 3.4). Each PAM is a straight line of action between an attachment
point on the femur cuff and one on the tibia cuff, rigidly fixed to the bones (Sec. 3.4.1-3.4.2:
an ideal force-controlled prismatic joint between the two attachment points; skin and cuff
compliance are not modelled). :class:`BraceGeometry` is the single source of truth for the
physics (:func:`brace_loads`) and for the 3D drawing (:func:`pam_endpoints_mm`,
:func:`tibia_pose`).

Frames (side-agnostic; ``docs/brace.md`` has the drawing)
---------------------------------------------------------
*Knee frame* = femur frame. Origin at the knee joint centre on the flexion axis, ``x`` anterior,
``y`` medial, ``z = x cross y`` proximal. Physics never needs to know whether this is a left or a
right knee; :attr:`BraceGeometry.knee_side` only mirrors the drawing into the *body frame*
(``x`` anterior, ``y`` towards the subject's left, ``z`` proximal).

*Tibia frame*. Built from the knee frame by, in this order,

1. flexion ``theta`` about ``+y`` (medial): the tibia's distal end swings posteriorly
   (Sec. 3.3.1: 1-DoF revolute knee joint);
2. AP translation ``ap_displacement_mm`` along the flexed tibia's anterior axis (positive
   anterior);
3. IE rotation ``psi`` about the tibia's long axis ``+z`` (proximal) through its origin: positive
   internal, the anterior surface turning towards medial, so the medial side of the tibia moves
   posteriorly (Sec. 3.3.3).

A point ``p`` fixed in the tibia frame sits at ``R_y(theta) (ap e_x + R_z(psi) p)`` in the knee
frame. At zero flexion, displacement and rotation the two frames coincide.

Loads
-----
The brace load on the tibia is the pair of generalised forces conjugate to the two free
coordinates (virtual work), which is what the laxity model balances:

* ``ap_force_n`` is the component of the PAM pulls along the tibia's AP translation axis
  (the flexed tibia's anterior axis), negative (posterior) when the PAMs pull;
* ``ie_torque_nmm`` is the moment of the pulls about the tibia's long axis, positive (internal)
  when the medial PAM pulls harder; equal pulls on the mirror-symmetric brace give none.

Equivalently, a PAM of tension ``f`` and length ``l`` contributes ``-f dl/dq`` to the generalised
force of coordinate ``q``; the tests check exactly that against :func:`pam_lengths_mm`.

Departure from the thesis: the Simulink model moves the tibia in AP by pivoting it about the ankle
(Sec. 3.3.3) and measures AP displacement at frame F3, about 100 mm below the joint (Sec. 3.5).
Here AP motion is a rigid translation, so a force anywhere on the tibia counts fully at F3. In
the pivot model a force applied ``h`` mm below the joint would count ``(L - h) / (L - 100)`` times
at F3 (``L`` about 350 mm, Table 3.1), 0.92 for the default ``h = 120`` mm; the calibration
against App. J (``kneebrace.calibration``) absorbs that factor into the attachment points.

Examples
--------
>>> g = BraceGeometry()
>>> ap, ie = brace_loads(g, 30.0, 0.0, 0.0, 40.0, 40.0)
>>> bool(ap < 0), abs(float(ie)) < 1e-9
(True, True)
>>> _, ie = brace_loads(g, 30.0, 0.0, 0.0, 60.0, 20.0)
>>> bool(ie > 0)
True
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import ClassVar, Literal

import numpy as np
import numpy.typing as npt

from kneebrace.conventions import FLEXION_MAX_DEG, FLEXION_MIN_DEG, KneeSide
from kneebrace.errors import OperatingRangeError

ArrayLike = npt.ArrayLike
Array = npt.NDArray[np.float64]
Frame = Literal["knee", "body"]

#: Shortest PAM line (mm) a geometry may have anywhere in 0-90 deg flexion at zero displacement.
MIN_PAM_LINE_LENGTH_MM = 40.0

_DEG = np.pi / 180.0


@dataclass(frozen=True, kw_only=True)
class BraceGeometry:
    """Mirror-symmetric placement of the medial and lateral PAM attachment points.

    The medial PAM runs from femur point ``(femur_anterior_mm, +femur_half_width_mm,
    femur_proximal_mm)`` (knee frame) to tibia point ``(tibia_anterior_mm, +tibia_half_width_mm,
    -tibia_distal_mm)`` (tibia frame); the lateral PAM is its mirror image in ``y``. Each field is
    a calibration parameter with the bounds in :attr:`BOUNDS`.

    The defaults are a plausible, uncalibrated placement in the spirit of Ganesh (2020a)'s
    "PAM 4, parallel configuration" chosen by the thesis for continuous flexion (Sec. 3.4.2): on
    each side of the knee, from a femur-cuff point just posterior-proximal of the brace hinge to
    a tibia-cuff point anterior-distal of it (a line like the ACL's, which pulls the tibia
    posteriorly). Keeping the femur point near the hinge keeps the PAM length within about 16 %
    over 0-90 deg, inside one PAM's contraction range (Sec. 2.5: 25-40 %).

    Attributes
    ----------
    femur_anterior_mm:
        Femur attachment, anterior (+) / posterior (-) of the flexion axis, mm, in [-80, 40].
    femur_proximal_mm:
        Femur attachment height above the flexion axis, mm, in [0, 150].
    femur_half_width_mm:
        Femur attachment distance from the sagittal plane of the joint centre, mm, in [30, 100].
    tibia_anterior_mm:
        Tibia attachment, anterior (+) / posterior (-) of the tibia long axis, mm, in [-60, 80].
    tibia_distal_mm:
        Tibia attachment depth below the joint centre along the tibia, mm, in [40, 250].
    tibia_half_width_mm:
        Tibia attachment distance from the tibia long axis, medial-lateral, mm, in [30, 100].
        This is the IE lever arm of a purely AP pull.
    knee_side:
        ``"right"`` (default; cadaver C926B_R, Sec. 2.6.2) or ``"left"``. Drawing only: it mirrors
        the knee frame into the body frame; the physics is the same for both.
    """

    femur_anterior_mm: float = -15.0
    femur_proximal_mm: float = 15.0
    femur_half_width_mm: float = 60.0
    tibia_anterior_mm: float = 60.0
    tibia_distal_mm: float = 120.0
    tibia_half_width_mm: float = 55.0
    knee_side: KneeSide = field(default="right")

    #: Calibration bounds (mm) per parameter, in :meth:`parameters` order (read-only).
    BOUNDS: ClassVar[Mapping[str, tuple[float, float]]] = MappingProxyType(
        {
            "femur_anterior_mm": (-80.0, 40.0),
            "femur_proximal_mm": (0.0, 150.0),
            "femur_half_width_mm": (30.0, 100.0),
            "tibia_anterior_mm": (-60.0, 80.0),
            "tibia_distal_mm": (40.0, 250.0),
            "tibia_half_width_mm": (30.0, 100.0),
        }
    )

    def __post_init__(self) -> None:
        if self.knee_side not in ("left", "right"):
            raise ValueError(f"knee_side must be 'left' or 'right', got {self.knee_side!r}")
        for name, (low, high) in self.BOUNDS.items():
            value = getattr(self, name)
            if not isinstance(value, int | float) or not np.isfinite(value):
                raise ValueError(f"{name} must be a finite number, got {value!r}")
            if not low <= value <= high:
                raise ValueError(f"{name} = {value} mm is outside its bounds [{low}, {high}] mm")
        flexion = np.linspace(FLEXION_MIN_DEG, FLEXION_MAX_DEG, 91)
        medial, _ = pam_lengths_mm(self, flexion, 0.0, 0.0)
        shortest = float(medial.min())
        if shortest < MIN_PAM_LINE_LENGTH_MM:
            raise ValueError(
                f"PAM line shrinks to {shortest:.1f} mm at "
                f"{flexion[int(medial.argmin())]:g} deg flexion; "
                f"need >= {MIN_PAM_LINE_LENGTH_MM} mm"
            )

    @classmethod
    def parameter_names(cls) -> tuple[str, ...]:
        """Names of the calibration parameters, in vector order."""
        return tuple(cls.BOUNDS)

    @classmethod
    def parameter_bounds(cls) -> tuple[Array, Array]:
        """Lower and upper bounds (mm) of the parameter vector, for an optimiser."""
        bounds = np.array(list(cls.BOUNDS.values()), dtype=float)
        return bounds[:, 0].copy(), bounds[:, 1].copy()

    def parameters(self) -> Array:
        """The calibration parameters as a vector (mm), in :meth:`parameter_names` order."""
        return np.array([getattr(self, name) for name in self.BOUNDS], dtype=float)

    @classmethod
    def from_parameters(cls, vector: ArrayLike, *, knee_side: KneeSide = "right") -> BraceGeometry:
        """Build a geometry from a parameter vector (mm), inverse of :meth:`parameters`.

        Raises
        ------
        ValueError
            If the vector has the wrong length, a value is out of bounds, or the lines get too
            short.
        """
        values = np.asarray(vector, dtype=float).ravel()
        names = cls.parameter_names()
        if values.shape != (len(names),):
            raise ValueError(f"expected {len(names)} parameters {names}, got {values.size}")
        kwargs = {name: float(v) for name, v in zip(names, values, strict=True)}
        return cls(**kwargs, knee_side=knee_side)

    def femur_attachments_mm(self) -> tuple[Array, Array]:
        """Medial and lateral femur attachment points in the knee frame, mm."""
        medial = np.array(
            [self.femur_anterior_mm, self.femur_half_width_mm, self.femur_proximal_mm]
        )
        return medial, medial * np.array([1.0, -1.0, 1.0])

    def tibia_attachments_mm(self) -> tuple[Array, Array]:
        """Medial and lateral tibia attachment points in the tibia frame, mm."""
        medial = np.array([self.tibia_anterior_mm, self.tibia_half_width_mm, -self.tibia_distal_mm])
        return medial, medial * np.array([1.0, -1.0, 1.0])


def _prepare(
    flexion_deg: ArrayLike,
    ap_displacement_mm: ArrayLike,
    ie_rotation_deg: ArrayLike,
    *forces_n: ArrayLike,
) -> tuple[tuple[int, ...], list[Array]]:
    """Broadcast and check the inputs; return the common shape and flat float64 copies."""
    names = ("flexion_deg", "ap_displacement_mm", "ie_rotation_deg", "f_medial_n", "f_lateral_n")
    raw = [
        np.asarray(v, dtype=float)
        for v in (flexion_deg, ap_displacement_mm, ie_rotation_deg, *forces_n)
    ]
    shape = np.broadcast_shapes(*(a.shape for a in raw))
    flat = [np.broadcast_to(a, shape).reshape(-1) for a in raw]
    for name, values in zip(names, flat, strict=False):
        if not np.isfinite(values).all():
            raise ValueError(f"{name} contains non-finite values")
    for name, values in zip(names[3:], flat[3:], strict=False):
        if values.min(initial=0.0) < 0.0:
            raise ValueError(f"{name} must be >= 0: a PAM can only pull")
    flexion = flat[0]
    if flexion.min(initial=FLEXION_MIN_DEG) < FLEXION_MIN_DEG or (
        flexion.max(initial=FLEXION_MAX_DEG) > FLEXION_MAX_DEG
    ):
        raise OperatingRangeError(
            f"flexion_deg must lie in [{FLEXION_MIN_DEG:g}, {FLEXION_MAX_DEG:g}] deg"
        )
    return shape, flat


def _cos_sin_deg(angle_deg: Array, cos_out: Array, sin_out: Array, scratch: Array) -> None:
    # Tangent half-angle form: one np.tan instead of np.cos + np.sin (several times cheaper on
    # 12 000 samples), exact for |angle| < 180 deg up to rounding.
    np.multiply(angle_deg, 0.5 * _DEG, out=sin_out)
    np.tan(sin_out, out=sin_out)
    np.multiply(sin_out, sin_out, out=cos_out)
    np.add(cos_out, 1.0, out=scratch)
    np.divide(1.0, scratch, out=scratch)
    np.subtract(1.0, cos_out, out=cos_out)
    cos_out *= scratch
    sin_out *= scratch
    sin_out *= 2.0


@dataclass(frozen=True)
class _Line:
    """One PAM line in the flexed, untranslated tibia frame B (see module doc).

    ``ux, uy``: unit pull on the tibia; ``length_mm``; ``wx, wy``: velocity of the tibia
    attachment per radian of IE rotation (``e_z x r``, ``r`` the attachment relative to the long
    axis). ``u_z`` and ``w_z`` are not needed by any load. All are rows of one workspace.
    """

    ux: Array
    uy: Array
    length_mm: Array
    wx: Array
    wy: Array


_WORK_ROWS = 18


def _lines(
    geometry: BraceGeometry, flexion: Array, ap: Array, ie: Array
) -> tuple[_Line, _Line, Array]:
    """Both lines, plus a free scratch row, all in one workspace allocation.

    Working in frame B = R_y(theta)^T (knee frame) keeps the AP axis at e_x and the long axis at
    e_z, so every load is a plain component; only the femur points need rotating. Everything is
    computed in place in a single ``(18, n)`` block: on a busy machine, allocating and freeing
    dozens of 100 kB temporaries costs more than the arithmetic itself.
    """
    work = np.empty((_WORK_ROWS, flexion.size))
    c, s, cp, sp, tmp, femur_bx, dz2 = work[:7]
    _cos_sin_deg(flexion, c, s, tmp)
    _cos_sin_deg(ie, cp, sp, tmp)
    xf, zf = geometry.femur_anterior_mm, geometry.femur_proximal_mm
    xt, zt = geometry.tibia_anterior_mm, -geometry.tibia_distal_mm
    np.multiply(c, xf, out=femur_bx)
    np.multiply(s, zf, out=tmp)
    femur_bx -= tmp
    femur_bx -= ap  # femur point relative to the translated long axis
    np.multiply(s, xf, out=dz2)
    np.multiply(c, zf, out=tmp)
    dz2 += tmp
    dz2 -= zt
    dz2 *= dz2
    lines = []
    for side, sign in enumerate((1.0, -1.0)):
        yf, yt = sign * geometry.femur_half_width_mm, sign * geometry.tibia_half_width_mm
        ux, uy, length, wx, wy = work[7 + 5 * side : 12 + 5 * side]
        np.multiply(cp, xt, out=wy)  # r_x: tibia point relative to the long axis
        np.multiply(sp, yt, out=tmp)
        wy -= tmp
        np.multiply(sp, xt, out=wx)  # r_y
        np.multiply(cp, yt, out=tmp)
        wx += tmp
        np.subtract(femur_bx, wy, out=ux)
        np.subtract(yf, wx, out=uy)
        np.multiply(ux, ux, out=length)
        np.multiply(uy, uy, out=tmp)
        length += tmp
        length += dz2
        np.sqrt(length, out=length)
        if length.size and length.min() < 1e-6:
            raise OperatingRangeError("a PAM line has zero length at this pose")
        ux /= length
        uy /= length
        np.negative(wx, out=wx)  # w = e_z x r = (-r_y, r_x)
        lines.append(_Line(ux=ux, uy=uy, length_mm=length, wx=wx, wy=wy))
    return lines[0], lines[1], work[17]


def pam_lengths_mm(
    geometry: BraceGeometry,
    flexion_deg: ArrayLike,
    ap_displacement_mm: ArrayLike,
    ie_rotation_deg: ArrayLike,
) -> tuple[Array, Array]:
    """Length of the medial and lateral PAM lines (attachment to attachment).

    Parameters
    ----------
    geometry:
        Attachment points.
    flexion_deg:
        Knee flexion, deg, in [0, 90].
    ap_displacement_mm:
        Tibial AP translation, mm, positive anterior.
    ie_rotation_deg:
        Tibial IE rotation, deg, positive internal.

    Returns
    -------
    medial_mm, lateral_mm:
        Line lengths in mm, broadcast shape of the inputs.

    Raises
    ------
    ValueError
        On non-finite inputs.
    OperatingRangeError
        If flexion is outside 0-90 deg.
    """
    shape, (flexion, ap, ie) = _prepare(flexion_deg, ap_displacement_mm, ie_rotation_deg)
    medial, lateral, _ = _lines(geometry, flexion, ap, ie)
    return medial.length_mm.reshape(shape).copy(), lateral.length_mm.reshape(shape).copy()


def brace_loads(
    geometry: BraceGeometry,
    flexion_deg: ArrayLike,
    ap_displacement_mm: ArrayLike,
    ie_rotation_deg: ArrayLike,
    f_medial_n: ArrayLike,
    f_lateral_n: ArrayLike,
) -> tuple[Array, Array]:
    """AP force and IE torque that the PAM pulls put on the tibia (thesis Sec. 3.4.2).

    All arguments broadcast against each other; the pose arguments, their units and the errors
    are those of :func:`pam_lengths_mm`, and ``f_medial_n``, ``f_lateral_n`` are the PAM
    tensions, N, >= 0 (ValueError if negative).

    Returns
    -------
    ap_force_n:
        Load along the tibia's AP translation axis, N; negative (posterior) when the PAMs pull.
    ie_torque_nmm:
        Moment about the tibia's long axis, N*mm; positive (internal) when the medial PAM pulls
        harder than the lateral one.
    """
    shape, (flexion, ap, ie, medial, lateral) = _prepare(
        flexion_deg, ap_displacement_mm, ie_rotation_deg, f_medial_n, f_lateral_n
    )
    line_m, line_l, tmp = _lines(geometry, flexion, ap, ie)
    ap_force = medial * line_m.ux
    np.multiply(lateral, line_l.ux, out=tmp)
    ap_force += tmp
    ie_torque = np.zeros(flexion.shape)
    for line, force in ((line_m, medial), (line_l, lateral)):
        moment = line.wx  # the workspace row is free to overwrite now
        moment *= line.ux
        np.multiply(line.wy, line.uy, out=tmp)
        moment += tmp
        moment *= force
        ie_torque += moment
    return ap_force.reshape(shape), ie_torque.reshape(shape)


@dataclass(frozen=True)
class BraceLoadDerivatives:
    """Brace loads and their partial derivatives with respect to the tibia pose.

    Attributes
    ----------
    ap_force_n, ie_torque_nmm:
        As returned by :func:`brace_loads`.
    dap_dap_n_per_mm:
        d(ap_force_n) / d(ap_displacement_mm), N/mm.
    dap_die_n_per_deg:
        d(ap_force_n) / d(ie_rotation_deg), N/deg.
    die_dap_nmm_per_mm:
        d(ie_torque_nmm) / d(ap_displacement_mm), N*mm/mm.
    die_die_nmm_per_deg:
        d(ie_torque_nmm) / d(ie_rotation_deg), N*mm/deg.
    """

    ap_force_n: Array
    ie_torque_nmm: Array
    dap_dap_n_per_mm: Array
    dap_die_n_per_deg: Array
    die_dap_nmm_per_mm: Array
    die_die_nmm_per_deg: Array


def brace_loads_with_derivatives(
    geometry: BraceGeometry,
    flexion_deg: ArrayLike,
    ap_displacement_mm: ArrayLike,
    ie_rotation_deg: ArrayLike,
    f_medial_n: ArrayLike,
    f_lateral_n: ArrayLike,
) -> BraceLoadDerivatives:
    """:func:`brace_loads` plus analytic partial derivatives in AP and IE, for a Newton solve.

    With ``u`` the unit pull, ``l`` the length and ``w = dp/dpsi`` the velocity of the tibia
    attachment per radian of IE rotation, each PAM of tension ``f`` contributes
    ``dF/dap = -f (1 - u_x^2) / l``, ``dF/dpsi = dT/dap = -f (w_x - u_x u.w) / l`` and
    ``dT/dpsi = -f (|w|^2 - (u.w)^2) / l + f u.(e_z x w)`` (frame B, see module doc). The
    Jacobian is symmetric because the loads derive from the potential ``f_m l_m + f_l l_l``.
    Arguments, units and errors as :func:`brace_loads`.
    """
    shape, (flexion, ap, ie, medial, lateral) = _prepare(
        flexion_deg, ap_displacement_mm, ie_rotation_deg, f_medial_n, f_lateral_n
    )
    line_m, line_l, _ = _lines(geometry, flexion, ap, ie)
    total = np.zeros((6, flexion.size))
    uw, f_over_l, t1, t2 = np.empty((4, flexion.size))
    for line, force in ((line_m, medial), (line_l, lateral)):
        ux, uy, wx, wy = line.ux, line.uy, line.wx, line.wy
        np.multiply(ux, wx, out=uw)
        np.multiply(uy, wy, out=t1)
        uw += t1
        np.divide(force, line.length_mm, out=f_over_l)
        np.multiply(force, ux, out=t1)
        total[0] += t1
        np.multiply(force, uw, out=t1)
        total[1] += t1
        np.multiply(ux, ux, out=t1)  # dF/dap = -f (1 - ux^2) / l
        np.subtract(1.0, t1, out=t1)
        t1 *= f_over_l
        total[2] -= t1
        np.multiply(ux, uw, out=t1)  # dF/dpsi = dT/dap = -f (wx - ux u.w) / l
        np.subtract(wx, t1, out=t1)
        t1 *= f_over_l
        total[4] -= t1
        t1 *= _DEG
        total[3] -= t1
        np.multiply(wx, wx, out=t1)  # dT/dpsi = -f (|w|^2 - (u.w)^2) / l + f u.(e_z x w)
        np.multiply(wy, wy, out=t2)
        t1 += t2
        np.multiply(uw, uw, out=t2)
        t1 -= t2
        t1 *= f_over_l
        total[5] -= t1
        np.multiply(uy, wx, out=t2)
        np.multiply(ux, wy, out=t1)
        t2 -= t1
        t2 *= force
        total[5] += t2
    total[5] *= _DEG
    rows = total.reshape(6, *shape)
    return BraceLoadDerivatives(
        ap_force_n=rows[0],
        ie_torque_nmm=rows[1],
        dap_dap_n_per_mm=rows[2],
        dap_die_n_per_deg=rows[3],
        die_dap_nmm_per_mm=rows[4],
        die_die_nmm_per_deg=rows[5],
    )


@dataclass(frozen=True)
class GeometricBrace:
    """A :class:`BraceGeometry` as the plant's ``BraceModel`` (see :mod:`kneebrace.plant`)."""

    geometry: BraceGeometry

    def loads(
        self,
        flexion_deg: ArrayLike,
        ap_displacement_mm: ArrayLike,
        ie_rotation_deg: ArrayLike,
        f_medial_n: ArrayLike,
        f_lateral_n: ArrayLike,
    ) -> tuple[Array, Array]:
        """:func:`brace_loads` for this geometry."""
        return brace_loads(
            self.geometry, flexion_deg, ap_displacement_mm, ie_rotation_deg, f_medial_n, f_lateral_n
        )

    def loads_with_derivatives(
        self,
        flexion_deg: ArrayLike,
        ap_displacement_mm: ArrayLike,
        ie_rotation_deg: ArrayLike,
        f_medial_n: ArrayLike,
        f_lateral_n: ArrayLike,
    ) -> BraceLoadDerivatives:
        """:func:`brace_loads_with_derivatives` for this geometry."""
        return brace_loads_with_derivatives(
            self.geometry, flexion_deg, ap_displacement_mm, ie_rotation_deg, f_medial_n, f_lateral_n
        )


def as_brace_model(geometry: BraceGeometry) -> GeometricBrace:
    """Wrap a geometry for :class:`kneebrace.plant.KneeBracePlant`."""
    return GeometricBrace(geometry)


@dataclass(frozen=True)
class TibiaPose:
    """Pose of the tibia frame: ``p_frame = rotation @ p_tibia + origin_mm``.

    Attributes
    ----------
    rotation:
        Rotation matrices, shape ``(..., 3, 3)``, columns = tibia axes (anterior, medial,
        proximal; mirrored to body axes in the body frame).
    origin_mm:
        Tibia frame origin, mm, shape ``(..., 3)``.
    """

    rotation: Array
    origin_mm: Array


@dataclass(frozen=True)
class PamEndpoints:
    """3D end points of both PAM lines, mm, each of shape ``(..., 3)``."""

    medial_femur_mm: Array
    medial_tibia_mm: Array
    lateral_femur_mm: Array
    lateral_tibia_mm: Array


def _mirror(geometry: BraceGeometry, frame: Frame) -> Array:
    if frame not in ("knee", "body"):
        raise ValueError(f"frame must be 'knee' or 'body', got {frame!r}")
    # Body frame y points to the subject's left: medial for a right knee, lateral for a left one.
    flip = frame == "body" and geometry.knee_side == "left"
    return np.array([1.0, -1.0 if flip else 1.0, 1.0])


def tibia_pose(
    geometry: BraceGeometry,
    flexion_deg: ArrayLike,
    ap_displacement_mm: ArrayLike,
    ie_rotation_deg: ArrayLike,
    *,
    frame: Frame = "knee",
) -> TibiaPose:
    """Tibia frame pose in the knee frame (or the body frame, mirrored for a left knee).

    Parameters
    ----------
    geometry:
        Used only for :attr:`BraceGeometry.knee_side` when ``frame="body"``.
    flexion_deg, ap_displacement_mm, ie_rotation_deg:
        Tibia pose (deg, mm, deg), broadcast together; flexion in [0, 90].
    frame:
        ``"knee"`` (x anterior, y medial, z proximal) or ``"body"`` (y to the subject's left).
    """
    shape, (flexion, ap, ie) = _prepare(flexion_deg, ap_displacement_mm, ie_rotation_deg)
    c, s, cp, sp, tmp = np.empty((5, flexion.size))
    _cos_sin_deg(flexion, c, s, tmp)
    _cos_sin_deg(ie, cp, sp, tmp)
    # R = M (F T) M: flexion F = [[c, 0, s], [0, 1, 0], [-s, 0, c]] about the medio-lateral axis
    # after the twist T = [[cp, -sp, 0], [sp, cp, 0], [0, 0, 1]] about the tibia's long axis, in
    # the frame mirrored by M = diag(1, y, 1); written out (a dashboard draws one pose per push,
    # where the stacked 3x3 products cost more than the arithmetic).
    y = _mirror(geometry, frame)[1]
    rotation = np.empty((flexion.size, 3, 3))
    rotation[:, 0, 0] = c * cp
    rotation[:, 0, 1] = -c * sp * y
    rotation[:, 0, 2] = s
    rotation[:, 1, 0] = sp * y
    rotation[:, 1, 1] = cp
    rotation[:, 1, 2] = 0.0
    rotation[:, 2, 0] = -s * cp
    rotation[:, 2, 1] = s * sp * y
    rotation[:, 2, 2] = c
    origin = np.zeros((flexion.size, 3))
    origin[:, 0] = c * ap
    origin[:, 2] = -s * ap
    return TibiaPose(rotation=rotation.reshape(*shape, 3, 3), origin_mm=origin.reshape(*shape, 3))


def pam_endpoints_mm(
    geometry: BraceGeometry,
    flexion_deg: ArrayLike,
    ap_displacement_mm: ArrayLike,
    ie_rotation_deg: ArrayLike,
    *,
    frame: Frame = "knee",
) -> PamEndpoints:
    """End points of the medial and lateral PAM lines, for drawing the brace.

    Parameters as :func:`tibia_pose`. The femur ends are fixed in the knee frame; the tibia ends
    move with the tibia pose.
    """
    pose = tibia_pose(geometry, flexion_deg, ap_displacement_mm, ie_rotation_deg, frame=frame)
    return pam_endpoints_on(geometry, pose, frame=frame)


def pam_endpoints_on(
    geometry: BraceGeometry, pose: TibiaPose, *, frame: Frame = "knee"
) -> PamEndpoints:
    """:func:`pam_endpoints_mm` at a :class:`TibiaPose` already computed in ``frame`` (a
    drawing that needs the pose too computes it once)."""
    mirror = _mirror(geometry, frame)
    shape = pose.origin_mm.shape
    femur_m, femur_l = geometry.femur_attachments_mm()
    tibia_m, tibia_l = geometry.tibia_attachments_mm()

    def on_tibia(point: Array) -> Array:
        return np.asarray(pose.rotation @ (point * mirror) + pose.origin_mm, dtype=float)

    return PamEndpoints(
        medial_femur_mm=np.broadcast_to(femur_m * mirror, shape).copy(),
        medial_tibia_mm=on_tibia(tibia_m),
        lateral_femur_mm=np.broadcast_to(femur_l * mirror, shape).copy(),
        lateral_tibia_mm=on_tibia(tibia_l),
    )


__all__ = [
    "MIN_PAM_LINE_LENGTH_MM",
    "BraceGeometry",
    "BraceLoadDerivatives",
    "GeometricBrace",
    "PamEndpoints",
    "TibiaPose",
    "as_brace_model",
    "brace_loads",
    "brace_loads_with_derivatives",
    "pam_endpoints_mm",
    "pam_endpoints_on",
    "pam_lengths_mm",
    "tibia_pose",
]
