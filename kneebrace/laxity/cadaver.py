"""The built-in knees: cadaver C926B_R (thesis data), fitted with the calibration of
``kneebrace/data/calibration/C926B_R.json`` (``docs/calibration.md``), cached.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from types import MappingProxyType
from typing import Literal

from kneebrace.calibration_data import read_calibration
from kneebrace.datasets import load_default_laxity
from kneebrace.laxity.deficient import ExtraLaxityShape
from kneebrace.laxity.knee import DataOffsets, Interpolation, KneeLaxityModel, _frozen_offsets

__all__ = [
    "DeficientFit",
    "calibrated_data_offsets",
    "calibrated_extra_laxity_shapes",
    "default_knee_models",
]


def calibrated_extra_laxity_shapes() -> Mapping[str, Mapping[float, ExtraLaxityShape]]:
    """Calibrated extra-laxity profiles of the cadaver C926B_R deficient knee (IE at 30/60/90
    deg), read from ``kneebrace/data/calibration/C926B_R.json``: the result of
    :func:`kneebrace.calibration_joint.calibrate` (joint with the brace geometry, against the
    thesis's App. J sweeps; see ``docs/calibration.md``). Other DoFs/angles keep the ratio g."""
    shapes = read_calibration().extra_laxity_shapes
    return MappingProxyType(
        {
            dof: MappingProxyType(
                {angle: ExtraLaxityShape(**fields) for angle, fields in per_angle.items()}
            )
            for dof, per_angle in shapes.items()
        }
    )


def calibrated_data_offsets() -> DataOffsets:
    """Calibrated offsets (mm, deg) of the intact C926B_R data, within the data error (zero
    loads: inside the band of the two zero-load readings), read from
    ``kneebrace/data/calibration/C926B_R.json``: the result of
    :func:`kneebrace.calibration_joint.calibrate` jointly with the brace
    (``docs/calibration.md``)."""
    return _frozen_offsets(load_default_laxity("intact"), read_calibration().data_offsets)


DeficientFit = Literal["calibrated", "ratio"]


@functools.cache
def _default_models(deficient_fit: DeficientFit) -> tuple[KneeLaxityModel, KneeLaxityModel]:
    calibrated = deficient_fit == "calibrated"
    intact = KneeLaxityModel.fit_intact(
        load_default_laxity("intact"),
        data_offsets=calibrated_data_offsets() if calibrated else None,
    )
    shapes = calibrated_extra_laxity_shapes() if calibrated else None
    deficient = KneeLaxityModel.fit_deficient(
        load_default_laxity("deficient"), reference=intact, extra_laxity_shapes=shapes
    )
    return intact, deficient


def default_knee_models(
    *, interpolation: Interpolation = "displacement", deficient_fit: DeficientFit = "calibrated"
) -> dict[str, KneeLaxityModel]:
    """The cadaver C926B_R knees, ``{"intact": ..., "deficient": ...}`` (fitted once, cached).

    Parameters
    ----------
    interpolation:
        Across flexion, see :class:`KneeLaxityModel`.
    deficient_fit:
        ``"calibrated"`` (default): the intact knee is fitted with the data offsets
        :func:`calibrated_data_offsets` (every curve within its data error: zero load between
        the two zero-load readings) and the deficient internal branch at 30/60/90 deg has the
        extra-laxity profile :func:`calibrated_extra_laxity_shapes`, both calibrated jointly
        with the brace against App. J (``docs/calibration.md``); ``"ratio"``: the intact knee
        fitted to the measured data and the ratio-g fit at every angle (``docs/laxity.md``,
        closest to the thesis). Both pass through every FE point and have deficient == intact
        for F <= 0.

    Examples
    --------
    >>> models = default_knee_models()
    >>> float(models["deficient"].ap_displacement_mm(-100.0, 30.0)) == float(
    ...     models["intact"].ap_displacement_mm(-100.0, 30.0))
    True
    """
    if deficient_fit not in ("calibrated", "ratio"):
        raise ValueError(f"deficient_fit must be 'calibrated' or 'ratio', got {deficient_fit!r}")
    intact, deficient = _default_models(deficient_fit)
    if interpolation != "displacement":
        intact, deficient = (
            intact.with_interpolation(interpolation),
            deficient.with_interpolation(interpolation),
        )
    return {"intact": intact, "deficient": deficient}
