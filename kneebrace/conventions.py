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

#: Side of the patient's knee (mirrors the brace drawing; picks a motion file's knee column).
KneeSide = Literal["left", "right"]

FLEXION_MIN_DEG: Final = 0.0
FLEXION_MAX_DEG: Final = 90.0

#: Operating load range of the knee model (thesis Sec. 3.7): AP force within +-400 N,
#: IE torque within +-12 500 N*mm. Queries outside it raise :class:`OperatingRangeError`.
AP_LOAD_LIMIT_N: Final = 400.0
IE_TORQUE_LIMIT_NMM: Final = 12_500.0

#: Maximum PAM force (thesis Sec. 2.6.1, Ganesh 2020b).
PAM_MAX_FORCE_N: Final = 80.0

#: Body weight of cadaver C926B_R (thesis Sec. 2.6.2), the default patient.
DEFAULT_BODY_WEIGHT_KG: Final = 87.5

GRAVITY_M_PER_S2: Final = 9.81

DOFS: Final = ("ap", "ie")
DISPLACEMENT_UNIT: Final = {"ap": "mm", "ie": "deg"}
LOAD_UNIT: Final = {"ap": "N", "ie": "N*mm"}
LOAD_LIMIT: Final = {"ap": AP_LOAD_LIMIT_N, "ie": IE_TORQUE_LIMIT_NMM}
