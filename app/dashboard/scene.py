"""Shapes of the 3D view that come from the session's brace geometry: the two cuffs.

Each cuff is a band (a circular tube segment of wall :data:`CUFF_WALL_MM`) around the limb whose
outer surface passes through the PAM anchor points of :class:`kneebrace.geometry.BraceGeometry`
(the ones the physics uses): the thigh cuff through the femur points (fixed in the knee frame),
the shank cuff through the tibia points (in the tibia frame, so it moves with the tibia). The
PAM lines therefore start and end on the cuffs. Units: mm in, mm out.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from kneebrace.geometry import BraceGeometry

#: Cuff wall thickness and how far the band reaches past the anchor, mm.
CUFF_WALL_MM = 6.0
#: Cuff radius as a multiple of the anchors' medio-lateral distance from the bone axis.
CUFF_RADIUS_FACTOR = 1.1
#: Band heights (mm) above/below the anchor: the thigh band reaches up the thigh, the shank band
#: down the shank (the PAMs run from near the hinge to below the knee).
THIGH_BAND_MM = (-12.0, 70.0)
SHANK_BAND_MM = (-70.0, 12.0)
SEGMENTS = 72


def cuff_circle(anchor_x_mm: float, anchor_y_mm: float) -> tuple[float, float]:
    """(centre x, radius) of the circle through (x, +-y) whose centre lies on the x axis, with
    radius :data:`CUFF_RADIUS_FACTOR` * |y| (the centre lies towards the bone axis from the
    anchors).

    >>> centre, radius = cuff_circle(60.0, 55.0)
    >>> round(math.hypot(60.0 - centre, 55.0) - radius, 9)
    0.0
    """
    radius = CUFF_RADIUS_FACTOR * abs(anchor_y_mm)
    offset = math.sqrt(radius**2 - anchor_y_mm**2)
    centre = anchor_x_mm - math.copysign(offset, anchor_x_mm) if anchor_x_mm else 0.0
    return centre, radius


def band_mesh(
    centre_x_mm: float, radius_mm: float, z_low_mm: float, z_high_mm: float
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.uint32]]:
    """Vertices (mm) and faces of a closed tube: outer radius ``radius_mm``, wall
    :data:`CUFF_WALL_MM`, from ``z_low_mm`` to ``z_high_mm``."""
    angle = np.linspace(0.0, 2 * np.pi, SEGMENTS, endpoint=False)
    rings = []
    for r, z in (
        (radius_mm, z_low_mm),
        (radius_mm, z_high_mm),
        (radius_mm - CUFF_WALL_MM, z_high_mm),
        (radius_mm - CUFF_WALL_MM, z_low_mm),
    ):
        rings.append(
            np.column_stack(
                [centre_x_mm + r * np.cos(angle), r * np.sin(angle), np.full_like(angle, z)]
            )
        )
    vertices = np.concatenate(rings)
    faces = []
    n = SEGMENTS
    for ring in range(4):  # outer wall, top, inner wall, bottom (each joins ring -> ring + 1)
        a, b = ring * n, ((ring + 1) % 4) * n
        for i in range(n):
            j = (i + 1) % n
            faces.append((a + i, a + j, b + j))
            faces.append((a + i, b + j, b + i))
    return vertices, np.asarray(faces, dtype=np.uint32)


def thigh_cuff(geometry: BraceGeometry) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.uint32]]:
    """The thigh cuff through the femur anchors (knee frame, mm)."""
    centre, radius = cuff_circle(geometry.femur_anterior_mm, geometry.femur_half_width_mm)
    z = geometry.femur_proximal_mm
    return band_mesh(centre, radius, z + THIGH_BAND_MM[0], z + THIGH_BAND_MM[1])


def shank_cuff(geometry: BraceGeometry) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.uint32]]:
    """The shank cuff through the tibia anchors (tibia frame, mm)."""
    centre, radius = cuff_circle(geometry.tibia_anterior_mm, geometry.tibia_half_width_mm)
    z = -geometry.tibia_distal_mm
    return band_mesh(centre, radius, z + SHANK_BAND_MM[0], z + SHANK_BAND_MM[1])
