"""Speed of the plant solver: the vectorized solve against a naive per-sample baseline.

The workload (issue 2, "Speed"): all three knees (intact, deficient, braced) for 12 s of the
default gait at 1 kHz, the brace driven by a given force profile. The naive baseline solves every
sample on its own with :func:`scipy.optimize.brentq` on the fitted stiffness curves (load as a
function of displacement), the braced knee by alternating AP and IE brentq solves until the pose
stops moving. Benchmarks measure; they are never timed assertions in tests.
"""

from __future__ import annotations

import time
import tracemalloc
from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq

from kneebrace.conventions import AP_LOAD_LIMIT_N, IE_TORQUE_LIMIT_NMM
from kneebrace.gait import normative_gait
from kneebrace.geometry import BraceGeometry, brace_loads
from kneebrace.plant import KneeBracePlant


@dataclass(frozen=True)
class BenchResult:
    gait_12s_1khz_s: float
    naive_baseline_s: float
    naive_samples_timed: int
    samples: int
    speedup: float
    peak_memory_mib: float
    max_abs_difference_mm: float

    def as_dict(self) -> dict[str, object]:
        return {
            "gait_12s_1khz_s": self.gait_12s_1khz_s,
            "naive_baseline_s": self.naive_baseline_s,
            "naive_samples_timed": self.naive_samples_timed,
            "samples": self.samples,
            "speedup": self.speedup,
            "peak_memory_mib": self.peak_memory_mib,
            "max_abs_difference_vs_naive": self.max_abs_difference_mm,
            "note": (
                "naive_baseline_s is the per-sample brentq time measured on "
                "naive_samples_timed evenly spaced samples, scaled to all samples"
            ),
        }


def brace_force_profile(ap_force_n: np.ndarray, rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """A smooth PAM force profile (N) that exercises both PAMs and their difference.

    The pull fades out towards the -400 N posterior gait peak, so the total load on the braced
    knee stays inside the operating range (the naive baseline has no extension beyond it).
    """
    t = np.arange(ap_force_n.size) / rate_hz
    phase = 2 * np.pi * t / 1.1
    fade = np.clip((ap_force_n + 400.0) / 500.0, 0.0, 1.0)
    medial = fade * (40.0 + 30.0 * np.sin(phase))
    lateral = fade * (40.0 + 30.0 * np.sin(phase + 1.3))
    return medial, lateral


def _naive_sample(
    plant: KneeBracePlant,
    geometry: BraceGeometry,
    theta: float,
    force: float,
    torque: float,
    medial: float,
    lateral: float,
) -> tuple[float, ...]:
    def knee(model, load: float, dof: str) -> float:
        # Bracket: the displacements at the ends of the operating load range.
        if dof == "ap":
            low, high = model.ap_displacement_mm(
                np.array([-1.0, 1.0]) * AP_LOAD_LIMIT_N * (1 - 1e-9), theta
            )
            return brentq(lambda x: float(model.ap_force_n(x, theta)) - load, low, high)
        low, high = model.ie_rotation_deg(
            np.array([-1.0, 1.0]) * IE_TORQUE_LIMIT_NMM * (1 - 1e-9), theta
        )
        return brentq(lambda q: float(model.ie_torque_nmm(q, theta)) - load, low, high)

    intact = (knee(plant.intact, force, "ap"), knee(plant.intact, torque, "ie"))
    deficient = (knee(plant.deficient, force, "ap"), knee(plant.deficient, torque, "ie"))
    x, q = deficient
    for _ in range(50):
        b_ap, b_ie = brace_loads(geometry, theta, x, q, medial, lateral)
        x_new = knee(plant.deficient, force + float(b_ap), "ap")
        b_ap, b_ie = brace_loads(geometry, theta, x_new, q, medial, lateral)
        q_new = knee(plant.deficient, torque + float(b_ie), "ie")
        done = abs(x_new - x) < 1e-7 and abs(q_new - q) < 1e-7
        x, q = x_new, q_new
        if done:
            break
    return (*intact, *deficient, x, q)


def run_benchmark(
    plant: KneeBracePlant,
    geometry: BraceGeometry,
    *,
    duration_s: float = 12.0,
    rate_hz: float = 1000.0,
    naive_samples: int = 240,
    repeats: int = 5,
) -> BenchResult:
    """Time the vectorized solve (best of ``repeats``) and the naive baseline on a subsample."""
    gait = normative_gait(duration_s=duration_s, rate_hz=rate_hz)
    n = gait.n_samples
    medial, lateral = brace_force_profile(np.asarray(gait.ap_force_n), rate_hz)
    args = (gait.flexion_deg, gait.ap_force_n, gait.ie_torque_nmm, medial, lateral)
    plant.solve(*args)  # warm-up (caches, imports)
    best = np.inf
    for _ in range(repeats):
        start = time.perf_counter()
        state = plant.solve(*args)
        best = min(best, time.perf_counter() - start)
    tracemalloc.start()
    plant.solve(*args)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()

    picks = np.linspace(0, n - 1, min(naive_samples, n)).astype(int)
    start = time.perf_counter()
    naive = [
        _naive_sample(
            plant,
            geometry,
            float(gait.flexion_deg[k]),
            float(gait.ap_force_n[k]),
            float(gait.ie_torque_nmm[k]),
            float(medial[k]),
            float(lateral[k]),
        )
        for k in picks
    ]
    naive_s = (time.perf_counter() - start) * n / len(picks)
    fast = np.column_stack(
        [
            state.intact_ap_mm[picks],
            state.intact_ie_deg[picks],
            state.deficient_ap_mm[picks],
            state.deficient_ie_deg[picks],
            state.braced_ap_mm[picks],
            state.braced_ie_deg[picks],
        ]
    )
    difference = float(np.max(np.abs(fast - np.array(naive))))
    return BenchResult(
        gait_12s_1khz_s=float(best),
        naive_baseline_s=float(naive_s),
        naive_samples_timed=len(picks),
        samples=n,
        speedup=float(naive_s / best),
        peak_memory_mib=peak / 2**20,
        max_abs_difference_mm=difference,
    )
