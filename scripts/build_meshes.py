"""Build the dashboard's bone meshes procedurally: femur, tibia, fibula and patella.

Procedural shapes (surfaces of revolution and ellipsoids from trimesh primitives), written for
this project: no third-party anatomy data, so the output is under the project's licence (see
``assets/meshes/LICENSE.md``). The shapes follow adult knee proportions, sized around the
knee frame of :mod:`kneebrace.geometry` (``docs/dashboard.md``, the ``body`` frame for a right
knee): origin at the joint centre on the flexion axis, +x anterior, +y medial (towards the
subject's left for a right knee), +z proximal. The femur (with its two condyles, the
intercondylar notch between them posteriorly and the trochlea anteriorly) and the patella lie
above the origin; the tibia (plateau with its two compartments and the intercondylar eminence,
the tuberosity anterior below the plateau) and the fibula (lateral, -y, posterior) below it.
The femur, tibia and patella are symmetric in y; the fibula is the one lateral part (the
dashboard mirrors it for a left knee). The PAM anchor points and the cuffs through them are
drawn from the session's :class:`kneebrace.geometry.BraceGeometry` at run time
(``app/dashboard/scene.py``), not stored here.

Run ``python scripts/build_meshes.py`` to rewrite ``assets/meshes/*.stl`` (binary STL, mm); the
output is deterministic, so the committed files change only when this script changes.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import trimesh

MESH_DIR = Path(__file__).resolve().parent.parent / "assets" / "meshes"

#: Gap between the femoral condyles and the tibial plateau at zero load, mm (cartilage).
JOINT_GAP_MM = 4.0
#: Mesh resolution: icosphere subdivisions of the ellipsoids (320 faces each) and sections of the
#: surfaces of revolution. Smooth shading hides the facets at this size; in software WebGL (a
#: clinic PC without a GPU) the frame time grows with the triangle count, and subdivision 3 with
#: 40 sections (14 000 bone triangles instead of 4 100) halved the dashboard's frame rate
#: (docs/dashboard.md, "Rendering cost").
SPHERE_SUBDIVISIONS = 2
REVOLVE_SECTIONS = 28
#: Bone length drawn above and below the joint, mm.
FEMUR_LENGTH_MM = 260.0
TIBIA_LENGTH_MM = 280.0


def _ellipsoid(
    radii_mm: tuple[float, float, float], centre_mm: tuple[float, float, float]
) -> trimesh.Trimesh:
    mesh = trimesh.creation.icosphere(subdivisions=SPHERE_SUBDIVISIONS, radius=1.0)
    mesh.apply_scale(radii_mm)
    mesh.apply_translation(centre_mm)
    return mesh


def _revolved(
    profile_rz_mm: list[tuple[float, float]], *, scale_xy: tuple[float, float] = (1.0, 1.0)
) -> trimesh.Trimesh:
    """A closed surface of revolution about z from a (radius, height) profile, radius 0 at both
    ends; its cross-section scaled by ``scale_xy`` (an elliptic bone)."""
    mesh = trimesh.creation.revolve(
        np.asarray(profile_rz_mm, dtype=float), sections=REVOLVE_SECTIONS
    )
    mesh.apply_scale((scale_xy[0], scale_xy[1], 1.0))
    return mesh


def _concatenate(parts: list[trimesh.Trimesh]) -> trimesh.Trimesh:
    mesh = trimesh.util.concatenate(parts)
    assert isinstance(mesh, trimesh.Trimesh)
    return mesh


def build_femur() -> trimesh.Trimesh:
    """Shaft widening into the metaphysis, two condyles with the notch between them, and the
    trochlear groove's ridges in front."""
    base = JOINT_GAP_MM / 2
    shaft = _revolved(
        [(0.0, FEMUR_LENGTH_MM), (13.0, FEMUR_LENGTH_MM), (13.0, 110.0), (18.0, 80.0),
         (28.0, 55.0), (33.0, 40.0), (30.0, 30.0), (0.0, 30.0)],
        scale_xy=(0.9, 1.15),
    )  # fmt: skip
    parts = [shaft]
    for side in (-1.0, 1.0):  # medial and lateral condyle, 8 mm notch between them
        parts.append(_ellipsoid((27.0, 13.0, 19.0), (-6.0, side * 21.0, base + 19.0)))
        parts.append(_ellipsoid((16.0, 9.0, 16.0), (14.0, side * 14.0, base + 26.0)))  # trochlea
    return _concatenate(parts)


def build_patella() -> trimesh.Trimesh:
    """The kneecap: a flattened, slightly pointed ellipsoid in front of the trochlea."""
    patella = _ellipsoid((7.0, 20.0, 21.0), (36.0, 0.0, 38.0))
    tip = _ellipsoid((5.0, 9.0, 8.0), (34.0, 0.0, 20.0))  # the apex, towards the tendon
    return _concatenate([patella, tip])


def build_tibia() -> trimesh.Trimesh:
    """Plateau (wider medio-laterally), intercondylar eminence, tuberosity and shaft."""
    top = -JOINT_GAP_MM / 2
    body = _revolved(
        [(0.0, -TIBIA_LENGTH_MM), (11.0, -TIBIA_LENGTH_MM), (11.0, -120.0), (15.0, -80.0),
         (24.0, -45.0), (33.0, top - 14.0), (36.0, top - 4.0), (35.0, top), (0.0, top)],
        scale_xy=(0.72, 1.1),
    )  # fmt: skip
    eminence = [_ellipsoid((6.0, 3.0, 4.0), (0.0, side * 5.0, top)) for side in (-1.0, 1.0)]
    tuberosity = _ellipsoid((7.0, 9.0, 15.0), (20.0, 0.0, -38.0))
    return _concatenate([body, *eminence, tuberosity])


def build_fibula() -> trimesh.Trimesh:
    """Lateral (-y) and posterior of the tibia: the head below the plateau and a thin shaft."""
    head = _ellipsoid((9.0, 8.0, 10.0), (-14.0, -33.0, -30.0))
    shaft = _revolved(
        [(0.0, -TIBIA_LENGTH_MM + 20.0), (6.0, -TIBIA_LENGTH_MM + 20.0), (5.0, -120.0),
         (6.5, -38.0), (0.0, -32.0)],
    )  # fmt: skip
    shaft.apply_translation((-15.0, -31.0, 0.0))
    return _concatenate([head, shaft])


BUILDERS = {
    "femur": build_femur,
    "patella": build_patella,
    "tibia": build_tibia,
    "fibula": build_fibula,
}


def build_all(out_dir: Path = MESH_DIR) -> dict[str, Path]:
    """Write ``<name>.stl`` (binary STL, mm) for every bone to ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {}
    for name, build in BUILDERS.items():
        path = out_dir / f"{name}.stl"
        data = build().export(file_type="stl")
        path.write_bytes(data if isinstance(data, bytes) else np.asarray(data).tobytes())
        paths[name] = path
    return paths


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=MESH_DIR, help="output directory")
    args = parser.parse_args()
    for name, path in build_all(args.out).items():
        print(f"{name}: {path} ({path.stat().st_size} bytes)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
