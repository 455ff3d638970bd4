"""Units, sign conventions and operating ranges, stated once for the whole package.

Every quantity in :mod:`kneebrace` carries its unit in its name and follows these conventions
(thesis Sec. 3.3.4-3.3.6 and 3.7; ``shared/data/README.md``):

* flexion angle ``flexion_deg`` in degrees, 0 (full extension) to 90;
* AP translation of the tibia ``ap_displacement_mm`` in mm, **positive anterior**;
* external AP load ``ap_force_n`` in N, positive anterior;
* IE rotation of the tibia ``ie_rotation_deg`` in degrees, **positive internal**;
* external IE torque ``ie_torque_nmm`` in N*mm, positive internal;
* PAM forces ``f_medial_n`` / ``f_lateral_n`` in N, always pulling (>= 0).

The brace pulls the tibia posteriorly (negative AP load) and, when the medial PAM pulls harder
than the lateral one, applies an internal (positive) torque.
"""

from __future__ import annotations

from typing import Final, Literal

__all__ = [
    "AP_LOAD_HARD_LIMIT_N",
    "AP_LOAD_LIMIT_N",
    "DEFAULT_BODY_WEIGHT_KG",
    "DISPLACEMENT_UNIT",
    "DOFS",
    "FLEXION_MAX_DEG",
    "FLEXION_MIN_DEG",
    "GRAVITY_M_PER_S2",
    "IE_TORQUE_LIMIT_NMM",
    "IE_TORQUE_HARD_LIMIT_NMM",
    "KNEES",
    "LOAD_HARD_LIMIT",
    "LOAD_LIMIT",
    "LOAD_UNIT",
    "PAM_MAX_FORCE_N",
    "Dof",
    "Knee",
    "KneeSide",
    "as_dof",
]

#: Side of the patient's knee (mirrors the brace drawing; picks a motion file's knee column).
KneeSide = Literal["left", "right"]

#: Degree of freedom of the knee model: anterior-posterior translation or internal-external
#: rotation of the tibia.
Dof = Literal["ap", "ie"]

#: Which knee of the model: the healthy (ACL intact) or the injured (ACL deficient) one.
Knee = Literal["intact", "deficient"]

FLEXION_MIN_DEG: Final = 0.0
FLEXION_MAX_DEG: Final = 90.0

#: The thesis's operating load range (Sec. 3.6.2, 3.7): AP force within +-400 N, IE torque
#: within +-12 500 N*mm. The thesis checked its extrapolation of the cadaver data (measured to
#: +-99.8 N and +-5 159.7 N*mm) up to these loads and allowed no more. Here they span the laxity
#: curves' knot tables; loads beyond them are extrapolated further, up to the hard limit below.
AP_LOAD_LIMIT_N: Final = 400.0
IE_TORQUE_LIMIT_NMM: Final = 12_500.0

#: Hard limit of the knee model (our choice, ``docs/model.md``): twice the thesis's operating
#: range. External loads beyond it raise :class:`~kneebrace.errors.OperatingRangeError`. Up to
#: it every laxity curve is continued with its end stiffness; there the implied displacements
#: are already about twice those at the thesis's limits (e.g. -31 mm posterior at -800 N,
#: 30 deg flexion), and beyond it a linear knee stops meaning anything (the ligaments stiffen
#: and then fail, thesis Sec. 3.7). The normative gait reaches it at 175 kg.
AP_LOAD_HARD_LIMIT_N: Final = 800.0
IE_TORQUE_HARD_LIMIT_NMM: Final = 25_000.0

#: Maximum PAM force (thesis Sec. 2.6.1, Ganesh 2020b).
PAM_MAX_FORCE_N: Final = 80.0

#: Body weight of cadaver C926B_R (thesis Sec. 2.6.2), the default patient.
DEFAULT_BODY_WEIGHT_KG: Final = 87.5

GRAVITY_M_PER_S2: Final = 9.81

DOFS: Final[tuple[Dof, ...]] = ("ap", "ie")
KNEES: Final[tuple[Knee, ...]] = ("intact", "deficient")
DISPLACEMENT_UNIT: Final[dict[str, str]] = {"ap": "mm", "ie": "deg"}
LOAD_UNIT: Final[dict[str, str]] = {"ap": "N", "ie": "N*mm"}
LOAD_LIMIT: Final[dict[str, float]] = {"ap": AP_LOAD_LIMIT_N, "ie": IE_TORQUE_LIMIT_NMM}
LOAD_HARD_LIMIT: Final[dict[str, float]] = {
    "ap": AP_LOAD_HARD_LIMIT_N,
    "ie": IE_TORQUE_HARD_LIMIT_NMM,
}


def as_dof(value: str) -> Dof:
    """``value`` as a :data:`Dof`, or ValueError naming the two choices.

    >>> as_dof("ap")
    'ap'
    """
    if value == "ap":
        return "ap"
    if value == "ie":
        return "ie"
    raise ValueError(f"dof must be 'ap' or 'ie', got {value!r}")
