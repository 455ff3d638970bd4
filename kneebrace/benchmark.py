"""Speed of the plant solver and of the closed loop (``kneebrace bench``).

Plant solver: the vectorized solve against a naive per-sample baseline.

The workload (issue 2, "Speed"): all three knees (intact, deficient, braced) for 12 s of the
default gait at 1 kHz, the brace driven by a given force profile. The naive baseline solves every
sample on its own with :func:`scipy.optimize.brentq` on the fitted stiffness curves (load as a
function of displacement), the braced knee by alternating AP and IE brentq solves until the pose
stops moving.

Closed loop (issue 12): the compiled kernel (:mod:`kneebrace.kernel`, what every run steps)
against the reference loop (:mod:`kneebrace.reference_loop`) on the same 12 s gait run, batches of
independent runs, the first call in a fresh process (cold and cached compile) and the memory of
a live run. Benchmarks measure; they are never timed assertions in tests.
"""

from __future__ import annotations

import dataclasses
import math
import os
import subprocess
import sys
import tempfile
import time
import tracemalloc
from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq

from kneebrace.control.inverse_plant import InversePlantTables
from kneebrace.conventions import AP_LOAD_LIMIT_N, IE_TORQUE_LIMIT_NMM
from kneebrace.gait import normative_gait
from kneebrace.geometry import BraceGeometry, brace_loads
from kneebrace.kernel import LoopModel, RunConfig, loop_inputs, run_batch
from kneebrace.live import LiveRun
from kneebrace.loop import ClosedLoop, build_closed_loop, identify_patient_inverse_plant, run_config
from kneebrace.model import default_plant
from kneebrace.patient import Patient
from kneebrace.plant import KneeBracePlant
from kneebrace.reference_loop import ReferenceLoop, run_reference
from kneebrace.settings import BraceSettings
from kneebrace.simulation import simulate

__all__ = [
    "BenchResult",
    "ClosedLoopBench",
    "ClosedLoopCase",
    "brace_force_profile",
    "closed_loop_case",
    "run_benchmark",
    "run_closed_loop_benchmark",
]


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


# -- the closed loop: the compiled kernel against the reference loop (issue 12) ------------------

#: The reference loop runs the thesis controller only: the kernel is timed and compared on it.
REFERENCE_SETTINGS = BraceSettings(controller="thesis")

#: A fresh process's first closed loop (imports included), printed as seconds: ``kernel`` is
#: the import of the kernel and the first call of each compiled entry point on a prebuilt model;
#: ``simulation`` a whole first 1 s ``simulate_patient`` of the default patient from a cold start.
_FIRST_CALL_SCRIPTS = {
    "kernel": """
import time
from kneebrace.control.inverse_plant import identify_inverse_plant
from kneebrace.model import default_plant
plant, geometry = default_plant()
tables = identify_inverse_plant(plant, flexion_deg=(30.0,))
start = time.perf_counter()
from kneebrace.kernel.pack import LoopModel
from kneebrace.kernel.warm import compile_kernel
compile_kernel(LoopModel(plant=plant, geometry=geometry, tables=tables))
print(time.perf_counter() - start)
""",
    "simulation": """
import time
start = time.perf_counter()
from kneebrace.patient import Patient
from kneebrace.settings import BraceSettings
from kneebrace.simulation import simulate_patient
simulate_patient(Patient(), BraceSettings(), duration_s=1.0, with_oracle=False)
print(time.perf_counter() - start)
""",
}


@dataclass(frozen=True)
class ClosedLoopCase:
    """One patient walking: the default plant, 12 s of normative gait at 1 kHz, gait flexion,
    default settings; the loop's inputs and the reference loop's."""

    plant: KneeBracePlant
    geometry: BraceGeometry
    tables: InversePlantTables
    inputs: dict[str, np.ndarray]
    stride_samples: int

    def loop(self, settings: BraceSettings | None = None) -> ClosedLoop:
        return build_closed_loop(
            plant=self.plant,
            geometry=self.geometry,
            settings=settings or REFERENCE_SETTINGS,
            period_samples=self.stride_samples,
            dt_s=0.001,
            tables=self.tables,
        )

    def reference_loop(self) -> ReferenceLoop:
        return ReferenceLoop(
            plant=self.plant,
            geometry=self.geometry,
            tables=self.tables,
            settings=REFERENCE_SETTINGS,
            period_samples=self.stride_samples,
            dt_s=0.001,
        )

    def configs(self, runs: int) -> list[RunConfig]:
        """``runs`` differing settings: r cycles through 1, 0.5, 0; the gains vary."""
        rng = np.random.default_rng(12)
        out = []
        for r in range(runs):
            settings = REFERENCE_SETTINGS.replace(
                priority_r=(1.0, 0.5, 0.0)[r % 3],
                gamma_ap_n_per_mm=4.0 if r == 0 else float(rng.uniform(2.0, 6.0)),
                gamma_ie_n_per_deg=1.0 if r == 0 else float(rng.uniform(0.5, 2.0)),
            )
            out.append(run_config(settings, period_samples=self.stride_samples))
        return out


def closed_loop_case(*, duration_s: float = 12.0) -> ClosedLoopCase:
    """The default plant through ``duration_s`` of normative gait at 1 kHz (gait flexion)."""
    plant, geometry = default_plant()
    gait = normative_gait(duration_s=duration_s, rate_hz=1000.0)
    unbraced = plant.solve(gait.flexion_deg, gait.ap_force_n, gait.ie_torque_nmm, 0.0, 0.0)
    return ClosedLoopCase(
        plant=plant,
        geometry=geometry,
        tables=identify_patient_inverse_plant(plant),
        inputs={
            "flexion_deg": np.asarray(gait.flexion_deg),
            "ap_force_n": np.asarray(gait.ap_force_n),
            "ie_torque_nmm": np.asarray(gait.ie_torque_nmm),
            "reference_ap_mm": np.asarray(unbraced.intact_ap_mm),
            "reference_ie_deg": np.asarray(unbraced.intact_ie_deg),
        },
        stride_samples=int(round(float(gait.stride_time_s or 1.1) * 1000.0)),
    )


@dataclass(frozen=True)
class ClosedLoopBench:
    """Closed-loop speed: kernel and reference on the same run, batches, compile, memory."""

    closed_loop_us_per_sample: float
    closed_loop_python_us_per_sample: float
    max_abs_difference: dict[str, float]
    simulate_s: float
    batch_runs_per_s: dict[str, float]
    batch_seconds: dict[str, float]
    batch_cpu_seconds: dict[str, float]
    threads: int
    load_average: list[float]
    first_call_s: dict[str, float]
    first_simulation_s: dict[str, float]
    bytes_per_live_run: dict[str, int]
    samples: int

    def as_dict(self) -> dict[str, object]:
        out: dict[str, object] = dataclasses.asdict(self)
        out["closed_loop_speedup"] = (
            self.closed_loop_python_us_per_sample / self.closed_loop_us_per_sample
        )
        out["load_average_1min"] = out.pop("load_average")
        out["batch_threads"] = out.pop("threads")
        out["closed_loop_samples"] = out.pop("samples")
        out["closed_loop_note"] = (
            "one 12 s normative-gait run at 1 kHz, gait flexion, default settings: kernel = "
            "ClosedLoop.step over the run (best of the repeats), reference = "
            "kneebrace.reference_loop.ReferenceLoop on the same run, interleaved; simulate_s = the "
            "whole simulate() call (identification, reference knee, loop, summary, no oracle); "
            "batches: 12 s runs of differing settings on one gait cycle read cyclically, "
            "nothing recorded but the last 2 s mean errors, in run_batch calls of <= 1024 runs "
            "(batch_cpu_seconds = CPU time of the process's threads, what a batch costs "
            "whatever else loads the machine); first_call_s = a fresh process importing the "
            "kernel and calling each compiled entry point (prebuilt model), first_simulation_s "
            "= a fresh process's first 1 s simulate_patient including every import, each with "
            "an empty cache (cold) and with the cache the cold process wrote (cached); "
            "bytes_per_live_run = a LiveRun's kernel state and its history ring (fixed sizes)"
        )
        return out


def _first_call_seconds(script: str, cache_dir: str) -> float:
    env = {**os.environ, "NUMBA_CACHE_DIR": cache_dir}
    out = subprocess.run(
        [sys.executable, "-c", script], env=env, check=True, capture_output=True, text=True
    )
    return float(out.stdout.strip().splitlines()[-1])


def run_closed_loop_benchmark(
    *,
    repeats: int = 3,
    batch_sizes: tuple[int, ...] = (1, 16, 256, 4096),
    first_call: bool = True,
    threads: int | None = None,
) -> ClosedLoopBench:
    """Time the compiled closed loop against the reference loop (:mod:`kneebrace.reference_loop`).

    The same 12 s gait run through both, interleaved."""
    case = closed_loop_case()
    n = len(case.inputs["flexion_deg"])
    inputs = ClosedLoop.inputs(**case.inputs)
    case.loop().step(inputs, 10)  # compile or load before timing
    kernel_best = python_best = math.inf
    kernel: dict[str, np.ndarray] = {}
    python = None
    for i in range(repeats):  # interleaved, so that load from other work hits both alike
        start = time.perf_counter()
        kernel = case.loop().step(inputs, n)
        kernel_best = min(kernel_best, time.perf_counter() - start)
        if i < 2:  # the reference takes seconds: two repeats
            start = time.perf_counter()
            python = run_reference(case.reference_loop(), **case.inputs)
            python_best = min(python_best, time.perf_counter() - start)
    assert python is not None
    difference = {
        name: float(np.max(np.abs(kernel[name] - python[name].to_numpy())))
        for name in ("braced_ap_mm", "braced_ie_deg", "medial_n", "lateral_n")
    }
    gait = normative_gait(duration_s=12.0)
    start = time.perf_counter()
    simulate(plant=case.plant, geometry=case.geometry, gait=gait, with_oracle=False)
    simulate_s = time.perf_counter() - start

    n_threads = threads or os.cpu_count() or 1
    cycle = {k: v[: case.stride_samples] for k, v in case.inputs.items()}
    cycle_inputs = loop_inputs(1, **cycle)
    model = LoopModel(plant=case.plant, geometry=case.geometry, tables=case.tables)
    runs_per_s, seconds, cpu_seconds = {}, {}, {}
    for size in batch_sizes:
        configs = case.configs(size)
        start, cpu_start = time.perf_counter(), time.process_time()
        for first in range(0, size, 1024):
            run_batch(
                [model],
                configs[first : first + 1024],
                cycle_inputs,
                n_samples=n,
                dt_s=0.001,
                record=(),
                error_window_samples=2000,
                log_size=16,
                threads=n_threads,
            )
        seconds[str(size)] = time.perf_counter() - start
        cpu_seconds[str(size)] = time.process_time() - cpu_start
        runs_per_s[str(size)] = size / seconds[str(size)]

    first_call_s: dict[str, float] = {}
    first_simulation_s: dict[str, float] = {}
    if first_call:
        for name, target in (("kernel", first_call_s), ("simulation", first_simulation_s)):
            with tempfile.TemporaryDirectory() as cache_dir:
                target["cold"] = _first_call_seconds(_FIRST_CALL_SCRIPTS[name], cache_dir)
                target["cached"] = _first_call_seconds(_FIRST_CALL_SCRIPTS[name], cache_dir)
    live = LiveRun(Patient(), BraceSettings())
    return ClosedLoopBench(
        closed_loop_us_per_sample=kernel_best / n * 1e6,
        closed_loop_python_us_per_sample=python_best / n * 1e6,
        max_abs_difference=difference,
        simulate_s=simulate_s,
        batch_runs_per_s=runs_per_s,
        batch_seconds=seconds,
        batch_cpu_seconds=cpu_seconds,
        threads=n_threads,
        load_average=[round(v, 2) for v in os.getloadavg()],
        first_call_s=first_call_s,
        first_simulation_s=first_simulation_s,
        bytes_per_live_run=live.memory_bytes(),
        samples=n,
    )
