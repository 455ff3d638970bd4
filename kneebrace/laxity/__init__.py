"""Knee laxity: monotone curves per flexion angle, blended across flexion, for a healthy and an
injured knee.

Thesis Sec. 3.3.5-3.3.6 (AP and IE stiffness), Appendices F-I (the MATLAB fits) and Sec. 3.6.2
(interpolation across flexion). See ``docs/laxity.md`` for the method and every departure from
the thesis. One topic per module:

* :mod:`kneebrace.laxity.curve`: one fitted curve x(F) at one angle (:class:`MonotoneCurve`,
  :func:`fit_monotone_curve`);
* :mod:`kneebrace.laxity.interpolation`: a knee's curves blended across flexion and inverted;
* :mod:`kneebrace.laxity.knee`: one knee, :class:`KneeLaxityModel`, fitted with
  :meth:`~KneeLaxityModel.fit_intact` or :meth:`~KneeLaxityModel.fit_deficient`;
* :mod:`kneebrace.laxity.deficient`: the injured knee's extra laxity (ratio g or a shaped
  profile, :class:`ExtraLaxityShape`);
* :mod:`kneebrace.laxity.cadaver`: the built-in cadaver knees C926B_R
  (:func:`default_knee_models`).

The names below are importable from ``kneebrace.laxity`` directly.
"""

from kneebrace.laxity.cadaver import (
    DeficientFit,
    calibrated_data_offsets,
    calibrated_extra_laxity_shapes,
    default_knee_models,
)
from kneebrace.laxity.curve import (
    DEFAULT_SMOOTHING,
    KNOT_INTERVALS_PER_SIDE,
    MAX_STIFFNESS,
    MinStiffness,
    MonotoneCurve,
    default_load_knots,
    fit_monotone_curve,
)
from kneebrace.laxity.deficient import (
    EXTRA_LAXITY_MIN_COMPLIANCE_RATIO,
    ExtraLaxityShape,
    extra_laxity_compliance,
)
from kneebrace.laxity.knee import (
    INTERPOLATIONS,
    THESIS_LINEAR_FITS,
    DataOffsets,
    Interpolation,
    KneeLaxityModel,
)

__all__ = [
    "DEFAULT_SMOOTHING",
    "EXTRA_LAXITY_MIN_COMPLIANCE_RATIO",
    "INTERPOLATIONS",
    "KNOT_INTERVALS_PER_SIDE",
    "MAX_STIFFNESS",
    "THESIS_LINEAR_FITS",
    "DataOffsets",
    "DeficientFit",
    "ExtraLaxityShape",
    "Interpolation",
    "KneeLaxityModel",
    "MinStiffness",
    "MonotoneCurve",
    "calibrated_data_offsets",
    "calibrated_extra_laxity_shapes",
    "default_knee_models",
    "default_load_knots",
    "extra_laxity_compliance",
    "fit_monotone_curve",
]
