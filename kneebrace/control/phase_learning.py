"""The phase-learning controller (not in the thesis): what it is, its constants, its model.

The default controller (``BraceSettings(controller="phase_learning")``). Its per-sample work is
compiled in :mod:`kneebrace.kernel.phase_learning` (so it runs the same in a live loop and in
:func:`kneebrace.kernel.run_batch`); nothing is done per stride in Python. In short:

* **Gait phase from flexion only** (the measured knee angle a real brace has; no load or
  reference signal is used for the phase): a phase-locked loop on a flexion template learned over
  the first stride, at the loop's nominal period.
* **Phase-indexed memory** of the two PAM forces, :data:`N_BINS` bins over a stride.
* **Constrained allocation weighted by r**: per sample, the box-constrained minimum of the
  r-weighted absolute errors (Eq. 5.1's weights) of the knee model linearised at the measured pose
  (the Jacobian of the *controller's* model, :class:`kneebrace.kernel.LoopModel`'s
  ``controller_plant``); no state machine.
* **Learning filter and gain schedule**: each correction is spread over the neighbouring phase
  bins (triangular, :data:`HALF_WIDTH_BINS`) and its gain decays after
  :data:`DECAY_START_STRIDES` strides (``docs/controller.md``, "The phase-learning controller").
* **Anti-windup inside the actuator range**: the memory lives in ``[-margin, f_max + margin]``
  (:data:`MARGIN_N`), the output in ``[0, f_max]``, and every request goes through the safety
  supervisor.

:func:`uncalibrated_controller_model` is a controller model that differs from the default plant
(model mismatch): the other deficient-knee fit and the uncalibrated brace geometry.
"""

from __future__ import annotations

from kneebrace.conventions import KneeSide
from kneebrace.geometry import BraceGeometry
from kneebrace.kernel.phase_learning import (
    DECAY_START_STRIDES,
    DECAY_STRIDES,
    GAIN_FLOOR,
    HALF_WIDTH_BINS,
    LEARNING_SCALE,
    MARGIN_N,
    N_BINS,
    PHASE_GAIN,
    WEIGHT_FLOOR,
)
from kneebrace.laxity import default_knee_models
from kneebrace.model import build_plant
from kneebrace.plant import KneeBracePlant

__all__ = [
    "DECAY_START_STRIDES",
    "DECAY_STRIDES",
    "GAIN_FLOOR",
    "HALF_WIDTH_BINS",
    "LEARNING_SCALE",
    "MARGIN_N",
    "N_BINS",
    "PHASE_GAIN",
    "WEIGHT_FLOOR",
    "uncalibrated_controller_model",
]


def uncalibrated_controller_model(
    knee_side: KneeSide = "right",
) -> tuple[KneeBracePlant, BraceGeometry]:
    """A controller model that is not the default plant: the cadaver knees with the ratio-g
    deficient fit (``default_knee_models(deficient_fit="ratio")``, not the calibrated one) and
    the uncalibrated brace geometry (:class:`~kneebrace.geometry.BraceGeometry`'s own defaults,
    before the App. J calibration), as ``(plant, geometry)`` for ``controller_model=``."""
    models = default_knee_models(deficient_fit="ratio")
    geometry = BraceGeometry(knee_side=knee_side)
    plant = build_plant(intact=models["intact"], deficient=models["deficient"], geometry=geometry)
    return plant, geometry
