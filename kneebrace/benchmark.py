"""Speed of the plant solver and of the closed loop (``kneebrace bench``).

Plant solver: the vectorized solve against a naive per-sample baseline.

The workload (issue 2, "Speed"): all three knees (intact, deficient, braced) for 12 s of the
default gait at 1 kHz, the brace driven by a given force profile. The naive baseline solves every
sample on its own with :func:`scipy.optimize.brentq` on the fitted stiffness curves (load as a
function of displacement), the braced knee by alternating AP and IE brentq solves until the pose
stops moving.

Closed loop (issue 12): the compiled kernel (:mod:`kneebrace.kernel`) against today's Python
path (:func:`kneebrace.simulation.simulate`) on the same 12 s gait run, batches of independent
runs, the kernel's first-call compile time (cold and cached) and its memory per run. Benchmarks
measure; they are never timed assertions in tests.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
import tracemalloc
from dataclasses import dataclass
from types import ModuleType
from typing import Any

import numpy as np
from scipy.optimize import brentq

from kneebrace.actuators import PamLimits
from kneebrace.control.controller import ControllerSettings
from kneebrace.control.inverse_plant import InversePlantTables, identify_inverse_plant
from kneebrace.conventions import AP_LOAD_LIMIT_N, IE_TORQUE_LIMIT_NMM
from kneebrace.gait import GaitProfile, normative_gait
from kneebrace.geometry import BraceGeometry, brace_loads
from kneebrace.model import default_plant
from kneebrace.plant import KneeBracePlant
from kneebrace.simulation import simulate, simulation_safety_limits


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


# -- the closed loop: compiled kernel against today's Python path (issue 12) ---------------------

#: A fresh process times the kernel's first call: the model is built first (the Python path
#: needs it too), then the kernel is imported and each compiled entry point called once.
_FIRST_CALL_SCRIPT = """
import time
from kneebrace.benchmark import closed_loop_case
case = closed_loop_case(duration_s=0.2)
start = time.perf_counter()
from kneebrace.kernel.warm import compile_kernel
compile_kernel(case.model())
print(time.perf_counter() - start)
"""


def _kernel() -> ModuleType:
    """:mod:`kneebrace.kernel`, imported at first use so that a fresh process can time it."""
    import kneebrace.kernel

    return kneebrace.kernel


@dataclass(frozen=True)
class ClosedLoopCase:
    """One patient walking: the default plant, normative gait at 1 kHz, gait flexion."""

    plant: KneeBracePlant
    geometry: BraceGeometry
    tables: InversePlantTables
    gait: GaitProfile
    reference_ap_mm: np.ndarray
    reference_ie_deg: np.ndarray

    def inputs(self) -> dict[str, np.ndarray]:
        g = self.gait
        return {
            "flexion_deg": np.asarray(g.flexion_deg),
            "ap_force_n": np.asarray(g.ap_force_n),
            "ie_torque_nmm": np.asarray(g.ie_torque_nmm),
            "reference_ap_mm": self.reference_ap_mm,
            "reference_ie_deg": self.reference_ie_deg,
        }

    def model(self) -> Any:
        return _kernel().LoopModel(plant=self.plant, geometry=self.geometry, tables=self.tables)

    def configs(self, runs: int) -> list[Any]:
        """``runs`` differing settings: r cycles through 1, 0.5, 0; the gains vary."""
        rng = np.random.default_rng(12)
        out = []
        for r in range(runs):
            settings = ControllerSettings(
                priority_r=(1.0, 0.5, 0.0)[r % 3],
                gamma_ap_n_per_mm=4.0 if r == 0 else float(rng.uniform(2.0, 6.0)),
                gamma_ie_n_per_deg=1.0 if r == 0 else float(rng.uniform(0.5, 2.0)),
            )
            out.append(
                _kernel().RunConfig(
                    controller=settings,
                    safety=simulation_safety_limits(settings.f_max_n),
                    pam_limits=PamLimits(f_max_n=settings.f_max_n),
                    period_samples=1100,
                )
            )
        return out

    def run_kernel(self, runs: int, **options: Any) -> Any:
        """``runs`` complete runs through :func:`kneebrace.kernel.run_batch`."""
        return _kernel().run_batch(
            [self.model()], self.configs(runs), dt_s=0.001, **self.inputs(), **options
        )

    def live_loop(self) -> Any:
        """A :class:`kneebrace.kernel.KernelLoop` for the first configuration."""
        config = self.configs(1)[0]
        return _kernel().KernelLoop(
            self.model(),
            settings=config.controller,
            safety_limits=config.safety,
            pam_limits=config.pam_limits,
            period_samples=config.period_samples,
            dt_s=0.001,
        )


def closed_loop_case(*, duration_s: float = 12.0) -> ClosedLoopCase:
    """The default plant through ``duration_s`` of normative gait at 1 kHz (gait flexion)."""
    plant, geometry = default_plant()
    gait = normative_gait(duration_s=duration_s, rate_hz=1000.0)
    unbraced = plant.solve(gait.flexion_deg, gait.ap_force_n, gait.ie_torque_nmm, 0.0, 0.0)
    grid = tuple(plant.deficient.fitted_flexion_deg)  # type: ignore[attr-defined]
    return ClosedLoopCase(
        plant=plant,
        geometry=geometry,
        tables=identify_inverse_plant(plant, flexion_deg=grid),
        gait=gait,
        reference_ap_mm=np.asarray(unbraced.intact_ap_mm),
        reference_ie_deg=np.asarray(unbraced.intact_ie_deg),
    )


@dataclass(frozen=True)
class ClosedLoopBench:
    """Closed-loop speed: kernel and Python path on the same run, batches, compile, memory."""

    closed_loop_us_per_sample: float
    closed_loop_python_us_per_sample: float
    max_abs_difference: dict[str, float]
    batch_runs_per_s: dict[str, float]
    batch_seconds: dict[str, float]
    batch_cpu_seconds: dict[str, float]
    threads: int
    load_average: float
    first_call_s: dict[str, float]
    bytes_per_live_run: int
    bytes_per_batch_run: int
    samples: int

    def as_dict(self) -> dict[str, object]:
        return {
            "closed_loop_us_per_sample": self.closed_loop_us_per_sample,
            "closed_loop_python_us_per_sample": self.closed_loop_python_us_per_sample,
            "closed_loop_speedup": self.closed_loop_python_us_per_sample
            / self.closed_loop_us_per_sample,
            "closed_loop_max_abs_difference": self.max_abs_difference,
            "batch_runs_per_s": self.batch_runs_per_s,
            "batch_seconds": self.batch_seconds,
            "batch_cpu_seconds": self.batch_cpu_seconds,
            "batch_threads": self.threads,
            "load_average_1min": self.load_average,
            "first_call_s": self.first_call_s,
            "bytes_per_live_run": self.bytes_per_live_run,
            "bytes_per_batch_run": self.bytes_per_batch_run,
            "closed_loop_samples": self.samples,
            "closed_loop_note": (
                "one 12 s normative-gait run at 1 kHz with gait flexion and default settings; "
                "kernel = run_batch with one run, Python path = simulate(with_oracle=False) on "
                "the same run (best of the repeats, interleaved); batches record braced AP/IE "
                "with 16 log events per ring, in chunks of at most 512 runs (batch_cpu_seconds: "
                "CPU time of all threads, what a batch costs whatever else loads the machine); "
                "first_call_s = "
                "import + first call of every compiled entry point in a fresh process, with an "
                "empty cache (cold) and with the cache the cold process wrote (cached); "
                "bytes_per_live_run = a KernelLoop's state (1100-sample ILC, 1000-event logs), "
                "bytes_per_batch_run = state plus the two recorded 12 s columns"
            ),
        }


def _first_call_seconds(cache_dir: str) -> float:
    env = {**os.environ, "NUMBA_CACHE_DIR": cache_dir}
    out = subprocess.run(
        [sys.executable, "-c", _FIRST_CALL_SCRIPT],
        env=env,
        check=True,
        capture_output=True,
        text=True,
    )
    return float(out.stdout.strip().splitlines()[-1])


def run_closed_loop_benchmark(
    *,
    repeats: int = 3,
    batch_sizes: tuple[int, ...] = (1, 16, 256, 4096),
    first_call: bool = True,
    threads: int | None = None,
) -> ClosedLoopBench:
    """Time the compiled closed loop against :func:`kneebrace.simulation.simulate`."""
    case = closed_loop_case()
    n = case.gait.n_samples
    case.run_kernel(1)  # compile or load before timing
    kernel_best = python_best = np.inf
    python = kernel = None
    for _ in range(repeats):  # interleaved, so that load from other work hits both alike
        start = time.perf_counter()
        kernel = case.run_kernel(1, threads=1)
        kernel_best = min(kernel_best, time.perf_counter() - start)
        start = time.perf_counter()
        python = simulate(
            plant=case.plant,
            geometry=case.geometry,
            gait=case.gait,
            flexion="gait",
            tables=case.tables,
            with_oracle=False,
        )
        python_best = min(python_best, time.perf_counter() - start)
    assert kernel is not None and python is not None
    difference = {
        name: float(np.max(np.abs(kernel.columns[name][0] - python.series[name].to_numpy())))
        for name in ("braced_ap_mm", "braced_ie_deg", "medial_n", "lateral_n")
    }

    n_threads = threads or os.cpu_count() or 1
    runs_per_s, seconds = {}, {}
    record = ("braced_ap_mm", "braced_ie_deg")
    cpu_seconds = {}
    for size in batch_sizes:
        start, cpu_start = time.perf_counter(), time.process_time()
        for first in range(0, size, 512):
            case.run_kernel(min(512, size - first), record=record, log_size=16, threads=n_threads)
        seconds[str(size)] = time.perf_counter() - start
        cpu_seconds[str(size)] = time.process_time() - cpu_start
        runs_per_s[str(size)] = size / seconds[str(size)]

    first_call_s: dict[str, float] = {}
    if first_call:
        with tempfile.TemporaryDirectory() as cache_dir:
            first_call_s["cold"] = _first_call_seconds(cache_dir)
            first_call_s["cached"] = _first_call_seconds(cache_dir)

    return ClosedLoopBench(
        closed_loop_us_per_sample=kernel_best / n * 1e6,
        closed_loop_python_us_per_sample=python_best / n * 1e6,
        max_abs_difference=difference,
        batch_runs_per_s=runs_per_s,
        batch_seconds=seconds,
        batch_cpu_seconds=cpu_seconds,
        threads=n_threads,
        load_average=os.getloadavg()[0],
        first_call_s=first_call_s,
        bytes_per_live_run=case.live_loop().state_bytes,
        bytes_per_batch_run=_kernel().batch_bytes_per_run(1100, log_size=16) + 2 * n * 8,
        samples=n,
    )
