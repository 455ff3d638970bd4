"""Compile (or load from the cache) every compiled entry point of the kernel once.

``python -m kneebrace.kernel`` runs :func:`compile_kernel` on the default model and says where
the machine code is cached; ``make test`` does so before the tests start (so that the test
workers load it instead of compiling it side by side) and the Docker image at build time.

The kernel has few entry points, each compiled for one set of argument types: the loop's
:func:`~kneebrace.kernel.loop.run_span` (a live loop and a batch call it alike) and the
supervisor's four (:mod:`kneebrace.kernel.supervision`).
"""

from __future__ import annotations

import contextlib
import time

import numpy as np

from kneebrace.actuators import PamLimits
from kneebrace.kernel.batch import run_batch
from kneebrace.kernel.io import loop_inputs
from kneebrace.kernel.pack import LoopModel, RunConfig
from kneebrace.kernel.supervision import KernelSupervisor
from kneebrace.safety import Measurement, SafetyLimits
from kneebrace.settings import BraceSettings

__all__ = [
    "compile_kernel",
]


def compile_kernel(model: LoopModel) -> float:
    """Call each compiled entry point once (a batch of one run, the supervisor adapter) on a
    few samples of an unloaded knee at 30 deg; returns the seconds it took."""
    start = time.perf_counter()
    n = 10
    zeros = np.zeros(n)
    inputs = loop_inputs(
        1,
        flexion_deg=np.full(n, 30.0),
        ap_force_n=zeros,
        ie_torque_nmm=zeros,
        reference_ap_mm=zeros,
        reference_ie_deg=zeros,
    )
    limits = SafetyLimits()
    config = RunConfig(
        settings=BraceSettings(), safety=limits, pam_limits=PamLimits(), period_samples=n
    )
    run_batch([model], [config], inputs, n_samples=n, dt_s=0.001)
    supervisor = KernelSupervisor(limits, dt_s=0.001)
    supervisor.step(1.0, 1.0, Measurement(0, 0.0, 30.0, 1.0, 1.0))
    supervisor.reset()
    supervisor.update_limits({"f_max_n": 60.0})
    with contextlib.suppress(ValueError):  # refused and latched: the latch entry point
        supervisor.update_limits({"f_max_n": float("nan")})
    return time.perf_counter() - start
