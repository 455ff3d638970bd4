"""The default knee-and-brace model in one call: fitted cadaver knees + calibrated brace.

>>> plant, geometry = default_plant()
>>> round(float(plant.solve(30.0, 50.0, 0.0, 0.0, 0.0).deficient_ap_mm), 2) > 0
True
"""

from __future__ import annotations

from functools import cache
from pathlib import Path

from kneebrace.calibration import default_brace_geometry
from kneebrace.datasets import LaxityData, read_laxity_data
from kneebrace.errors import DataProblem, KneebraceDataError
from kneebrace.geometry import BraceGeometry, as_brace_model
from kneebrace.laxity import Interpolation, KneeLaxityModel, default_knee_models
from kneebrace.plant import KneeBracePlant

__all__ = [
    "LAXITY_FILES",
    "build_plant",
    "default_geometry",
    "default_plant",
    "fit_knee_pair",
    "read_laxity_folder",
]


def default_geometry() -> BraceGeometry:
    """The default brace placement, calibrated against thesis App. J (``docs/calibration.md``)."""
    return default_brace_geometry()


def build_plant(
    *, intact: KneeLaxityModel, deficient: KneeLaxityModel, geometry: BraceGeometry
) -> KneeBracePlant:
    """A plant from fitted knees and a brace geometry."""
    return KneeBracePlant(intact=intact, deficient=deficient, brace=as_brace_model(geometry))


@cache
def default_plant(
    interpolation: Interpolation = "displacement",
) -> tuple[KneeBracePlant, BraceGeometry]:
    """The cadaver C926B_R knees (thesis data) with the default brace, and that brace."""
    models = default_knee_models(interpolation=interpolation)
    geometry = default_geometry()
    plant = build_plant(intact=models["intact"], deficient=models["deficient"], geometry=geometry)
    return plant, geometry


#: File names of a laxity dataset folder (the same names as the shipped default data).
LAXITY_FILES = {
    ("intact", "ap"): "acl_intact_ap.csv",
    ("intact", "ie"): "acl_intact_ie.csv",
    ("deficient", "ap"): "acl_deficient_ap.csv",
    ("deficient", "ie"): "acl_deficient_ie.csv",
}


def fit_knee_pair(
    intact: LaxityData, deficient: LaxityData, *, interpolation: Interpolation = "displacement"
) -> dict[str, KneeLaxityModel]:
    """Fit a patient's healthy (ACL intact) and injured (ACL deficient) knee.

    The injured knee is fitted with the healthy one as its reference, so its posterior and
    external branches coincide with the healthy knee's (the ACL restrains anterior translation
    and internal rotation only; thesis Sec. 3.3.5.1, 3.3.6.1).
    """
    healthy = KneeLaxityModel.fit_intact(intact, interpolation=interpolation)
    injured = KneeLaxityModel.fit_deficient(
        deficient, interpolation=interpolation, reference=healthy
    )
    return {"intact": healthy, "deficient": injured}


def read_laxity_folder(
    folder: str | Path, *, interpolation: Interpolation = "displacement"
) -> dict[str, KneeLaxityModel]:
    """Fit the knees of a dataset folder holding the four files of :data:`LAXITY_FILES`.

    Raises
    ------
    KneebraceDataError
        Naming the file, row and column of every problem (missing files included).
    """
    root = Path(folder)
    missing = [name for name in LAXITY_FILES.values() if not (root / name).is_file()]
    if missing:
        raise KneebraceDataError(
            [DataProblem(f"missing laxity file (expected {name})", file=name) for name in missing]
        )
    data = {
        knee: read_laxity_data(
            f"{root.name} ({knee})",
            root / LAXITY_FILES[(knee, "ap")],
            root / LAXITY_FILES[(knee, "ie")],
            ap_file_name=LAXITY_FILES[(knee, "ap")],
            ie_file_name=LAXITY_FILES[(knee, "ie")],
        )
        for knee in ("intact", "deficient")
    }
    return fit_knee_pair(data["intact"], data["deficient"], interpolation=interpolation)
