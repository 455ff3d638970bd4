"""Compile (or load from the cache) every compiled entry point of the kernel once.

``python -m kneebrace.kernel`` runs :func:`compile_kernel` on the default model and says where
the machine code is cached; the Docker image does so at build time, so that a container's first
closed-loop sample does not wait for the compiler.
"""

from __future__ import annotations

import time

import numpy as np

from kneebrace.actuators import PamLimits
from kneebrace.control.controller import ControllerSettings
from kneebrace.kernel.batch import run_batch
from kneebrace.kernel.live import KernelLoop
from kneebrace.kernel.pack import LoopModel, RunConfig
from kneebrace.kernel.supervision import KernelSupervisor
from kneebrace.safety import Measurement, SafetyLimits


def compile_kernel(model: LoopModel) -> float:
    """Call each compiled entry point once (a batch, a live loop, the supervisor adapter) on a
    few samples of an unloaded knee at 30 deg; returns the seconds it took."""
    start = time.perf_counter()
    n = 10
    inputs = {
        "flexion_deg": np.full(n, 30.0),
        "ap_force_n": np.zeros(n),
        "ie_torque_nmm": np.zeros(n),
        "reference_ap_mm": np.zeros(n),
        "reference_ie_deg": np.zeros(n),
    }
    limits = SafetyLimits()
    config = RunConfig(safety=limits, pam_limits=PamLimits(), period_samples=n)
    run_batch([model], [config], dt_s=0.001, **inputs)  # type: ignore[arg-type]
    loop = KernelLoop(
        model,
        settings=ControllerSettings(),
        safety_limits=limits,
        pam_limits=PamLimits(),
        period_samples=n,
        dt_s=0.001,
    )
    loop.step(*inputs.values())
    supervisor = KernelSupervisor(limits, dt_s=0.001)
    supervisor.step(1.0, 1.0, Measurement(0, 0.0, 30.0, 1.0, 1.0))
    supervisor.reset()
    supervisor.update_limits({"f_max_n": 60.0})
    return time.perf_counter() - start
