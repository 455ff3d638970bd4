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

A mismatched controller model (the other deficient-knee fit and the uncalibrated brace
geometry) is :func:`kneebrace.conditions.mismatched_controller_model`.
"""

from __future__ import annotations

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
]
