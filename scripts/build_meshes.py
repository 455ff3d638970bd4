"""Build the femur and tibia meshes of the dashboard from trimesh primitives.

The meshes are schematic bones, not anatomy: a shaft plus condyles (femur) or plateau (tibia),
sized like an adult knee. Coordinates are millimetres in the knee frame of the dashboard
(``docs/dashboard.md``, the ``body`` frame of ``kneebrace.geometry``): origin at the joint centre,
+x anterior, +y towards the subject's left, +z superior. Both bones are symmetric in y, so one
pair serves a left and a right knee. The femur lies above the origin, the tibia below.

Run ``python scripts/build_meshes.py`` to rewrite ``assets/meshes/{femur,tibia}.stl``; the output
is deterministic, so the committed files only change when this script changes.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import trimesh

MESH_DIR = Path(__file__).resolve().parent.parent / "assets" / "meshes"

#: Shaft radius and length of both bones, mm.
SHAFT_RADIUS_MM = 14.0
SHAFT_LENGTH_MM = 220.0
#: Gap between the femoral condyles and the tibial plateau at zero load, mm.
JOINT_GAP_MM = 4.0


def _translated(mesh: trimesh.Trimesh, offset_mm: tuple[float, float, float]) -> trimesh.Trimesh:
    mesh = mesh.copy()
    mesh.apply_translation(offset_mm)
    return mesh


def _concatenate(parts: list[trimesh.Trimesh]) -> trimesh.Trimesh:
    mesh = trimesh.util.concatenate(parts)
    assert isinstance(mesh, trimesh.Trimesh)
    return mesh


def build_femur() -> trimesh.Trimesh:
    """Femur: shaft along +z, two spherical condyles touching the joint line."""
    condyle_radius_mm = 22.0
    shaft = trimesh.creation.cylinder(radius=SHAFT_RADIUS_MM, height=SHAFT_LENGTH_MM, sections=32)
    shaft = _translated(shaft, (0.0, 0.0, condyle_radius_mm + SHAFT_LENGTH_MM / 2))
    parts = [shaft]
    for side in (-1.0, 1.0):
        condyle = trimesh.creation.icosphere(subdivisions=2, radius=condyle_radius_mm)
        condyle.apply_scale((1.15, 0.9, 1.0))
        parts.append(
            _translated(condyle, (-4.0, side * 21.0, condyle_radius_mm + JOINT_GAP_MM / 2))
        )
    return _concatenate(parts)


def build_tibia() -> trimesh.Trimesh:
    """Tibia: a flat plateau just below the joint line and a shaft along -z."""
    plateau_height_mm = 18.0
    plateau = trimesh.creation.cylinder(radius=38.0, height=plateau_height_mm, sections=48)
    plateau.apply_scale((0.85, 1.0, 1.0))
    plateau = _translated(plateau, (0.0, 0.0, -JOINT_GAP_MM / 2 - plateau_height_mm / 2))
    shaft = trimesh.creation.cylinder(radius=SHAFT_RADIUS_MM, height=SHAFT_LENGTH_MM, sections=32)
    shaft = _translated(
        shaft, (0.0, 0.0, -JOINT_GAP_MM / 2 - plateau_height_mm - SHAFT_LENGTH_MM / 2)
    )
    return _concatenate([plateau, shaft])


def build_all(out_dir: Path = MESH_DIR) -> dict[str, Path]:
    """Write ``femur.stl`` and ``tibia.stl`` (binary STL, mm) to ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {}
    for name, mesh in (("femur", build_femur()), ("tibia", build_tibia())):
        path = out_dir / f"{name}.stl"
        data = mesh.export(file_type="stl")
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
