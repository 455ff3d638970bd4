"""The default knee-and-brace model in one call: fitted cadaver knees + calibrated brace.

>>> plant, geometry = default_plant()
>>> round(float(plant.solve(30.0, 50.0, 0.0, 0.0, 0.0).deficient_ap_mm), 2) > 0
True
"""

from __future__ import annotations

from functools import cache

from kneebrace.geometry import BraceGeometry, as_brace_model
from kneebrace.laxity import Interpolation, KneeLaxityModel, default_knee_models
from kneebrace.plant import KneeBracePlant


def default_geometry() -> BraceGeometry:
    """The default brace placement (see ``docs/calibration.md``)."""
    return BraceGeometry()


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
