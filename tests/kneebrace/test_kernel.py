"""The compiled kernel against the reference loop, sample by sample, to the last bit.

Every run steps the kernel (:class:`kneebrace.loop.ClosedLoop`, :func:`kneebrace.kernel.run_batch`);
the oracle is :mod:`kneebrace.reference_loop` (the loop in plain Python on the reference controller,
supervisor, PAMs and a scalar Newton solve). Every recorded column must be bit-identical and the
supervisor log the same. The kernel's pieces are checked against the functions they transcribe,
with hypothesis where an input space is worth sweeping.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from kneebrace.actuators import DEFAULT_PAM_MODEL, pam_output
from kneebrace.control.inverse_plant import InversePlantTables
from kneebrace.control.saturation import actuator_saturation_handler
from kneebrace.gait import normative_gait
from kneebrace.geometry import BraceGeometry, brace_loads_with_derivatives, pam_lengths_mm
from kneebrace.kernel import (
    COLUMNS,
    KernelSupervisor,
    LoopInputs,
    LoopModel,
    batch_bytes_per_run,
    loop_inputs,
    run_batch,
    sensor_arrays,
)
from kneebrace.kernel import _jit as jit
from kneebrace.kernel import brace as kbrace
from kneebrace.kernel import control as kcontrol
from kneebrace.kernel import inverse_plant as kinverse
from kneebrace.kernel import laxity as klaxity
from kneebrace.kernel import pam as kpam
from kneebrace.kernel.events import KIND_NAMES
from kneebrace.kernel.pack import pack_models
from kneebrace.kernel.phase_learning import N_BINS
from kneebrace.laxity import default_knee_models
from kneebrace.loop import (
    ClosedLoop,
    SensorReadings,
    build_closed_loop,
    identify_patient_inverse_plant,
    run_config,
)
from kneebrace.model import build_plant, default_plant
from kneebrace.plant import KneeBracePlant
from kneebrace.reference_loop import ReferenceLoop, ReferencePlant, run_reference
from kneebrace.reference_supervisor import SafetySupervisor
from kneebrace.safety import Measurement, SafetyLimits, SoftLimits
from kneebrace.settings import BraceSettings
from tests.kneebrace.test_safety import CI_SETTINGS, _random_stream
from tests.utils import assert_close

DT_S = 0.001
STRIDE = 1100  # samples per normative gait cycle (1.1 s at 1 kHz)
#: The columns both loops record (the reference names the fault, the kernel codes it).
NUMERIC = tuple(c for c in COLUMNS if c != "fault_kind")

#: The kernel is held to the reference loop, which runs the thesis controller.
THESIS = BraceSettings(controller="thesis")


@dataclasses.dataclass(frozen=True)
class Conditions:
    plant: KneeBracePlant
    geometry: BraceGeometry
    tables: InversePlantTables
    inputs: dict[str, np.ndarray]

    @property
    def n(self) -> int:
        return len(self.inputs["flexion_deg"])

    def loop_inputs(self) -> LoopInputs:
        return ClosedLoop.inputs(**self.inputs)

    def kernel(self, settings: BraceSettings, **options: float) -> ClosedLoop:
        return build_closed_loop(
            plant=self.plant,
            geometry=self.geometry,
            settings=settings,
            period_samples=STRIDE,
            dt_s=DT_S,
            tables=self.tables,
            **options,  # type: ignore[arg-type]
        )

    def reference(self, settings: BraceSettings, relaxation: float = 0.5) -> ReferenceLoop:
        return ReferenceLoop(
            plant=self.plant,
            geometry=self.geometry,
            tables=self.tables,
            settings=settings,
            period_samples=STRIDE,
            dt_s=DT_S,
            relaxation=relaxation,
        )

    def span(self, a: int, b: int) -> dict[str, np.ndarray]:
        return {k: v[a:b] for k, v in self.inputs.items()}


def _conditions(
    flexion: float | str, *, duration_s: float = 6.0, body_weight_kg: float = 87.5
) -> Conditions:
    plant, geometry = default_plant()
    gait = normative_gait(duration_s=duration_s, body_weight_kg=body_weight_kg)
    if flexion == "gait":
        flexion_deg = np.asarray(gait.flexion_deg, dtype=float)
        grid = None
    else:
        flexion_deg = np.full(gait.n_samples, float(flexion))
        grid = (float(flexion),)
    unbraced = plant.solve(flexion_deg, gait.ap_force_n, gait.ie_torque_nmm, 0.0, 0.0)
    return Conditions(
        plant=plant,
        geometry=geometry,
        tables=identify_patient_inverse_plant(plant, flexion_deg=grid),
        inputs={
            "flexion_deg": flexion_deg,
            "ap_force_n": np.asarray(gait.ap_force_n, dtype=float),
            "ie_torque_nmm": np.asarray(gait.ie_torque_nmm, dtype=float),
            "reference_ap_mm": np.asarray(unbraced.intact_ap_mm),
            "reference_ie_deg": np.asarray(unbraced.intact_ie_deg),
        },
    )


@pytest.fixture(scope="module")
def gait_conditions() -> Conditions:
    return _conditions("gait")


@pytest.fixture(scope="module")
def fixed_conditions() -> Conditions:
    return _conditions(30.0)


def _assert_identical(kernel: dict[str, np.ndarray], reference: pd.DataFrame) -> None:
    """Every numeric column bit for bit (NaN where both are NaN), and the faults."""
    for name in NUMERIC:
        np.testing.assert_array_equal(kernel[name], reference[name].to_numpy(), err_msg=name)
    kinds = [None if f < 0 else KIND_NAMES[f] for f in kernel["fault_kind"]]
    assert kinds == [f if isinstance(f, str) else None for f in reference["fault"]]


# -- whole runs against the reference loop -----------------------------------------------------

RUN_CASES = {
    "gait r=1": ("gait", THESIS.replace(priority_r=1.0), {}),
    "gait r=0.5": ("gait", THESIS.replace(priority_r=0.5), {}),
    "gait r=0, 12 s": ("gait", THESIS.replace(priority_r=0.0), {"duration_s": 12.0}),
    "30 deg": (30.0, THESIS, {}),
    "inverse plant off": ("gait", THESIS.replace(inverse_plant=False), {}),
    "no anti-windup": ("gait", THESIS.replace(anti_windup=False, priority_r=0.0), {}),
    "literal Eq. 4.1": (30.0, THESIS, {"relaxation": 1.0}),
    "slew 2 N_max/s": ("gait", THESIS.replace(slew_rate_n_per_s=160.0), {}),
    "ideal 5120 N/s": ("gait", THESIS.replace(slew_rate_n_per_s=5120.0, priority_r=0.5), {}),
    "soft limits": (
        "gait",
        THESIS.replace(
            gamma_ap_n_per_mm=1.0,
            soft_limits=SoftLimits.from_points([(0, 3.0, 2.0), (60, 5.0, 4.0)]),
        ),
        {},
    ),
    "f_max 50 N": ("gait", THESIS.replace(f_max_n=50.0, gamma_ie_n_per_deg=3.0), {}),
    "130 kg, extrapolated": ("gait", THESIS, {"body_weight_kg": 130.0}),
}


@pytest.mark.parametrize("case", list(RUN_CASES))
def test_kernel_is_the_reference_loop_bit_for_bit(case, gait_conditions, fixed_conditions) -> None:
    flexion, brace_settings, options = RUN_CASES[case]
    if "duration_s" in options or "body_weight_kg" in options:
        c = _conditions(
            flexion,
            duration_s=options.get("duration_s", 6.0),
            body_weight_kg=options.get("body_weight_kg", 87.5),
        )
    else:
        c = gait_conditions if flexion == "gait" else fixed_conditions
    relaxation = options.get("relaxation", 0.5)
    loop = c.kernel(brace_settings, inverse_plant_relaxation=relaxation)
    kernel = loop.step(c.loop_inputs(), c.n)
    reference = c.reference(brace_settings, relaxation)
    _assert_identical(kernel, run_reference(reference, **c.inputs))
    assert loop.fault_log() == reference.supervisor.fault_log()
    if case == "soft limits":  # the case exercises what it names
        kinds = {e["kind"] for e in reference.supervisor.fault_log()}
        assert kinds >= {"soft_limit_ap", "soft_limit_ie"}
    if case.startswith("slew"):
        assert any(e["kind"] == "slew_limited" for e in loop.fault_log())
    # Every run counts the samples the knee model extrapolated, as the column records them.
    assert loop.extrapolated_samples == int(np.count_nonzero(kernel["extrapolated"]))
    if case.startswith("130 kg"):  # loads beyond +-400 N and the measured range both occur
        assert np.abs(c.inputs["ap_force_n"]).max() > 400.0
        assert 0 < loop.extrapolated_samples < c.n


# -- sensor faults and noise -------------------------------------------------------------------


def _trace(
    offset_ap: np.ndarray,
    offset_ie: np.ndarray,
    missing: np.ndarray,
    offset_flexion: np.ndarray | None = None,
):
    """A recorded sensor model: per-sample offsets and dropouts from sample 0 on."""

    def sensor(first: int, n: int) -> SensorReadings:
        at = slice(first, first + n)
        flexion = 0.0 if offset_flexion is None else offset_flexion[at]
        return SensorReadings(offset_ap[at], offset_ie[at], missing[at], flexion)

    return sensor


@pytest.mark.parametrize(
    "case", ["nan sample", "dropout", "noise", "flexion noise", "nan flexion sample"]
)
def test_the_sensor_model_is_the_reference_s(case, gait_conditions) -> None:
    c = gait_conditions
    n = c.n
    rng = np.random.default_rng(7)
    offset_ap, offset_ie, missing = np.zeros(n), np.zeros(n), np.zeros(n, dtype=bool)
    offset_flexion = np.zeros(n)
    if case == "flexion noise":  # the controller and supervisor read it, the knee does not
        offset_flexion[:] = rng.normal(0.0, 0.3, n)
    elif case == "nan flexion sample":
        offset_flexion[3000] = math.nan
    elif case == "nan sample":
        offset_ap[3000] = math.nan  # one garbage reading: fault latched, ramp to zero
    elif case == "dropout":
        missing[3000:3100] = True  # 100 ms without data: the 50-sample watchdog trips
    else:
        offset_ap[:] = rng.normal(0.0, 0.2, n)
        offset_ie[:] = rng.normal(0.0, 0.3, n)
    settings_ = THESIS.replace(priority_r=0.5)
    sensor = _trace(offset_ap, offset_ie, missing, offset_flexion)
    reference = c.reference(settings_)
    reference.sensor = sensor
    expected = run_reference(reference, **c.inputs)
    loop = c.kernel(settings_)
    loop.sensor = sensor
    inputs = c.loop_inputs()
    chunks = [loop.step(inputs, b - a, start=a) for a, b in ((0, 2999), (2999, 3050), (3050, n))]
    kernel = {k: np.concatenate([chunk[k] for chunk in chunks]) for k in COLUMNS}
    _assert_identical(kernel, expected)
    assert loop.fault_log() == reference.supervisor.fault_log()
    if case == "flexion noise":
        perfect = c.kernel(settings_).step(inputs, n)
        assert not np.array_equal(perfect["requested_medial_n"], kernel["requested_medial_n"])
    if "noise" not in case:
        kind = "watchdog_missing" if case == "dropout" else "non_finite_measurement"
        assert loop.fault is not None and loop.fault.kind == kind
        assert kernel["medial_n"][-1] == 0.0 and kernel["lateral_n"][-1] == 0.0


# -- many runs at once ---------------------------------------------------------------------------


def _second_patient() -> LoopModel:
    """Another patient: the uncalibrated default geometry (its own plant and inverse plant)."""
    geometry = BraceGeometry()
    knees = default_knee_models()
    plant = build_plant(intact=knees["intact"], deficient=knees["deficient"], geometry=geometry)
    return LoopModel(plant=plant, geometry=geometry, tables=identify_patient_inverse_plant(plant))


def test_a_batch_of_16_differing_runs_is_16_single_loops(gait_conditions) -> None:
    c = gait_conditions
    models = [LoopModel(plant=c.plant, geometry=c.geometry, tables=c.tables), _second_patient()]
    n = 4000
    rng = np.random.default_rng(3)
    configs, offsets, missing = [], np.zeros((16, n)), np.zeros((16, n), dtype=bool)
    for r in range(16):
        brace_settings = THESIS.replace(
            priority_r=float(rng.choice([0.0, 0.5, 1.0])),
            gamma_ap_n_per_mm=float(rng.uniform(1.0, 8.0)),
            gamma_ie_n_per_deg=float(rng.uniform(0.5, 3.0)),
            inverse_plant=bool(r % 3),
            anti_windup=bool(r % 2),
            slew_rate_n_per_s=float(rng.choice([160.0, 640.0, 1280.0, 5120.0])),
        )
        period = STRIDE if r % 5 else 1000
        configs.append(run_config(brace_settings, period_samples=period, model=r % 2))
    offsets[6, 2500] = math.inf
    missing[9, 2000:2200] = True
    reference_ap = np.vstack([c.inputs["reference_ap_mm"][:n] + 0.01 * r for r in range(16)])
    shared = {k: v[:n] for k, v in c.inputs.items() if k != "reference_ap_mm"}
    batch = run_batch(
        models,
        configs,
        loop_inputs(16, reference_ap_mm=reference_ap, **shared),
        n_samples=n,
        dt_s=DT_S,
        sensor=sensor_arrays(16, n, ap_offset_mm=offsets, missing=missing),
        error_window_samples=1000,
        threads=2,
    )
    for r in range(16):
        model = models[configs[r].model]
        loop = ClosedLoop(
            plant=model.plant,
            geometry=model.geometry,
            tables=model.tables,
            settings=configs[r].settings,
            period_samples=configs[r].period_samples,
            dt_s=DT_S,
        )
        loop.sensor = _trace(offsets[r], np.zeros(n), missing[r])
        single = loop.step(ClosedLoop.inputs(reference_ap_mm=reference_ap[r], **shared), n)
        for name in COLUMNS:
            np.testing.assert_array_equal(batch.columns[name][r], single[name], name)
        assert batch.fault_log(r) == loop.fault_log()
        window = slice(n - 1000, n)
        errors = [
            np.abs(single["braced_ap_mm"][window] - reference_ap[r][window]).mean(),
            np.abs(single["braced_ie_deg"][window] - shared["reference_ie_deg"][window]).mean(),
        ]
        assert_close(batch.mean_abs_error[r], errors, atol=1e-12, rtol=1e-12)
    assert batch.fault_kind(6) == "non_finite_measurement"
    assert batch.fault_kind(9) == "watchdog_missing"
    ap = batch.columns["braced_ap_mm"]
    assert len({ap[r].tobytes() for r in range(16)}) == 16  # the runs really differ


def test_one_gait_cycle_read_cyclically_is_the_repeated_gait(gait_conditions) -> None:
    c = gait_conditions
    cycle = {k: v[:STRIDE] for k, v in c.inputs.items()}
    loop_a = c.kernel(THESIS)
    loop_b = c.kernel(THESIS)
    tiled = {k: np.tile(v, 3) for k, v in cycle.items()}
    repeated = loop_a.step(ClosedLoop.inputs(**tiled), 3 * STRIDE)
    cyclic = loop_b.step(ClosedLoop.inputs(**cycle), 3 * STRIDE, start=0)
    for name in COLUMNS:
        np.testing.assert_array_equal(repeated[name], cyclic[name], name)


# -- one live loop, stepped in chunks, with the dashboard's live operations --------------------


def test_a_live_loop_with_every_live_operation_is_the_reference(gait_conditions) -> None:
    """ClosedLoop stepped in uneven chunks, with every operation a LiveRun uses, against the
    reference loop given the same operations at the same samples."""
    c = gait_conditions
    first = THESIS
    python = c.reference(first)
    kernel = c.kernel(first)
    n = c.n
    offset = np.zeros(n)
    offset[5000] = math.nan  # a fault near the end, then a clinician reset
    python.sensor = kernel.sensor = _trace(offset, np.zeros(n), np.zeros(n, dtype=bool))
    other = _second_patient()
    operations = {
        1500: ("settings", first.replace(priority_r=0.0, gamma_ap_n_per_mm=6.0)),
        2200: ("settings", first.replace(f_max_n=40.0, slew_rate_n_per_s=640.0)),
        2900: ("reset_learning", 2900 % STRIDE),
        3500: ("set_period", 1000),
        4100: ("knee", other),
        4600: ("settings", first.replace(inverse_plant=False, anti_windup=False)),
        5500: ("reset_fault", None),
    }
    edges = sorted({0, n, *operations, *range(0, n, 777)})
    inputs = c.loop_inputs()
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        if a in operations:
            kind, value = operations[a]
            if kind == "settings":
                python.apply_settings(value)
                kernel.apply_settings(value)
            elif kind == "reset_learning":
                python.controller.reset_learning()
                for ilc in (python.controller.ilc_ap, python.controller.ilc_ie):
                    while ilc.phase != value:
                        ilc.step(None)
                kernel.reset_learning()
                kernel.play_back_to_phase(value)
            elif kind == "set_period":
                python.controller.set_period(value)
                kernel.set_period(value)
            elif kind == "knee":
                python.set_plant(value.plant, value.geometry, value.tables)
                kernel.set_plant(value.plant, value.geometry, value.tables)
            else:
                assert python.supervisor.reset() is kernel.reset_fault() is True
        expected = run_reference(python, **c.span(a, b))
        _assert_identical(kernel.step(inputs, b - a, start=a), expected)
        # Read between chunks as a dashboard does: the log rendered from records seen before
        # (KernelSupervisor caches them) is the reference's at every point.
        assert kernel.fault_log() == python.supervisor.fault_log()
    ap, ie = kernel.learned_signal_n()
    np.testing.assert_array_equal(ap, python.controller.ilc_ap.learned_signal)
    np.testing.assert_array_equal(ie, python.controller.ilc_ie.learned_signal)
    assert kernel.ilc_phase == python.controller.ilc_ap.phase


def test_a_stride_hook_sees_every_stride_and_what_it_changes_is_learned_on(
    gait_conditions,
) -> None:
    """The second-controller seam: stepping stops at each stride boundary and Python may
    rewrite the controller's memory there. Halving the learned AP signal at every boundary
    equals the reference loop with the same change at the same samples."""
    c = gait_conditions
    python, kernel = c.reference(THESIS), c.kernel(THESIS)
    boundaries: list[int] = []

    def halve(loop: ClosedLoop) -> None:
        boundaries.append(loop.sample_count)
        loop.controller_state.ilc_signal[0, 0] *= 0.5

    kernel.stride_hook = halve
    inputs = c.loop_inputs()
    parts = [kernel.step(inputs, b - a, start=a) for a, b in ((0, 1700), (1700, 4000))]
    assert boundaries == [1100, 2200, 3300]
    frames = []
    for a, b in ((0, 1100), (1100, 2200), (2200, 3300), (3300, 4000)):
        frames.append(run_reference(python, **c.span(a, b)))
        python.controller.ilc_ap._signal *= 0.5
    got = {k: np.concatenate([p[k] for p in parts]) for k in COLUMNS}
    _assert_identical(got, pd.concat(frames, ignore_index=True))


def test_a_loop_has_a_fixed_memory_and_stops_on_a_plant_failure(fixed_conditions) -> None:
    c = fixed_conditions
    loop = c.kernel(THESIS)
    before = loop.state_bytes
    out = loop.step(c.loop_inputs(), 500, record=("braced_ap_mm",))
    assert set(out) == {"braced_ap_mm"} and out["braced_ap_mm"].shape == (500,)
    assert loop.state_bytes == before  # nothing grows while stepping
    # two ILC signals of one period, the phase-learning memory (two forces and the flexion
    # template per phase bin), two supervisor rings of 1000 events, and a little else
    phase_learning = 3 * N_BINS * 8
    assert before == pytest.approx(2 * STRIDE * 8 + phase_learning + 2 * 1000 * 12 * 8, rel=0.05)
    assert batch_bytes_per_run(STRIDE, log_size=16) < 25_000 + phase_learning
    failing = KneeBracePlant(
        intact=c.plant.intact, deficient=c.plant.deficient, brace=c.plant.brace, max_iterations=1
    )
    loop.set_plant(failing, c.geometry, c.tables)
    hard = ClosedLoop.inputs(
        flexion_deg=[30.0],
        ap_force_n=[300.0],
        ie_torque_nmm=[5000.0],
        reference_ap_mm=[1.0],
        reference_ie_deg=[0.0],
    )
    with pytest.raises(RuntimeError, match="did not converge"):
        loop.step(hard, 1)
    with pytest.raises(RuntimeError, match="did not converge"):
        loop.step(hard, 1)  # a failed loop does not step again


# -- the pieces against the functions they transcribe -------------------------------------------


@pytest.fixture(scope="module")
def packed(gait_conditions):
    c = gait_conditions
    return pack_models([LoopModel(plant=c.plant, geometry=c.geometry, tables=c.tables)])


@pytest.fixture(scope="module")
def reference_plant(gait_conditions) -> ReferencePlant:
    return ReferencePlant(gait_conditions.plant, gait_conditions.geometry)


@settings(max_examples=300, **CI_SETTINGS)
@given(
    flexion=st.floats(0.0, 90.0),
    ap=st.floats(-15.0, 25.0),
    ie=st.floats(-30.0, 30.0),
    medial=st.floats(0.0, 80.0),
    lateral=st.floats(0.0, 80.0),
)
def test_brace_loads_and_lengths_are_the_geometry_s(
    packed, gait_conditions, reference_plant, flexion, ap, ie, medial, lateral
) -> None:
    c, s = kbrace.cos_sin_deg(flexion)
    got = kbrace.brace_loads_with_derivatives(packed.brace, 0, c, s, ap, ie, medial, lateral)
    assert list(got) == reference_plant.loads_with_derivatives(flexion, ap, ie, medial, lateral)
    lengths = kbrace.pam_lengths_mm(packed.brace, 0, c, s, ap, ie)
    assert lengths == reference_plant.pam_lengths_mm(flexion, ap, ie)
    # ... and the vectorised geometry module's, to rounding (it uses a half-angle tangent)
    vector = brace_loads_with_derivatives(
        gait_conditions.geometry, flexion, ap, ie, medial, lateral
    )
    expected = [float(getattr(vector, f.name)) for f in dataclasses.fields(vector)]
    assert_close(got, expected, atol=1e-9, rtol=1e-12)
    assert_close(lengths, pam_lengths_mm(gait_conditions.geometry, flexion, ap, ie), rtol=1e-14)


@settings(max_examples=300, **CI_SETTINGS)
@given(
    dof=st.sampled_from(["ap", "ie"]), flexion=st.floats(0.0, 90.0), fraction=st.floats(-1.3, 1.3)
)
def test_laxity_curves_and_inverse_are_the_fitted_knee_s(
    packed, gait_conditions, reference_plant, dof, flexion, fraction
) -> None:
    knee = gait_conditions.plant.deficient
    d = 0 if dof == "ap" else 1
    limit = float(packed.deficient.load_limit[d])
    load = fraction * limit
    a, w = klaxity.weights(packed.deficient, 0, d, flexion)
    got = klaxity.extended_forward(packed.deficient, 0, d, load, a, w)
    assert got == reference_plant.curve(dof, load, flexion)
    assert got[2] == (abs(load) > limit)
    if not got[2]:
        vector = knee.displacement_and_compliance(dof, np.array([load]), np.array([flexion]))
        assert_close(got[:2], [vector[0][0], vector[1][0]], atol=0.0, rtol=1e-15)
        inverse = (
            knee.ap_force_n(got[0], flexion) if dof == "ap" else knee.ie_torque_nmm(got[0], flexion)
        )
        assert klaxity.disp_inverse(packed.deficient, 0, d, got[0], flexion) == float(inverse)
        assert_close(float(inverse), load, atol=1e-6 * limit)
    lo, hi = klaxity.displacement_range(packed.deficient, 0, d, flexion)
    assert_close([lo, hi], [v.item() for v in knee.displacement_range(dof, flexion)], atol=0.0)


@settings(max_examples=500, **CI_SETTINGS)
@given(
    medial=st.floats(-200.0, 300.0),
    lateral=st.floats(-200.0, 300.0),
    r=st.sampled_from([0.0, 0.25, 0.5, 1.0]) | st.floats(0.0, 1.0),
    f_max=st.floats(1.0, 80.0),
)
def test_saturation_handler_is_appendix_e(medial, lateral, r, f_max) -> None:
    expected = actuator_saturation_handler(medial, lateral, r, 0.0, f_max)
    assert kcontrol.saturation_handler(medial, lateral, r, 0.0, f_max) == expected


@settings(max_examples=300, **CI_SETTINGS)
@given(command=st.floats(0.0, 80.0), length=st.floats(40.0, 160.0))
def test_pam_output_is_daerden_lefeber(packed, command, length) -> None:
    got = kpam.pam_output_one(packed.pam, 0, command, length)
    ref = pam_output(command, length, DEFAULT_PAM_MODEL)
    expected = (ref.force_n, ref.pressure_kpa, ref.contraction, ref.reachable)
    assert got == tuple(v.item() for v in expected)


@settings(max_examples=300, **CI_SETTINGS)
@given(
    dof=st.sampled_from([0, 1]),
    flexion=st.floats(0.0, 90.0),
    reference=st.floats(-20.0, 20.0),
    measured=st.floats(-20.0, 20.0),
)
def test_inverse_plant_is_eq_4_1_and_4_2(
    packed, gait_conditions, dof, flexion, reference, measured
):
    tables = gait_conditions.tables
    got = kinverse.force_difference(packed.inverse, 0, dof, reference, measured, flexion)
    name = "ap" if dof == 0 else "ie"
    assert got == tables.force_differences_scalar(name, reference, measured, flexion)


# -- the supervisor, event for event ------------------------------------------------------------


@settings(max_examples=400, **CI_SETTINGS)
@given(
    seed=st.integers(0, 2**32 - 1),
    p=st.tuples(*[st.sampled_from([0.0, 0.01, 0.1]) for _ in range(4)]),
    watchdog=st.integers(1, 30),
    soft=st.booleans(),
    actions=st.lists(st.tuples(st.integers(0, 79), st.integers(0, 3)), max_size=4),
)
def test_the_kernel_supervisor_reproduces_the_reference_event_for_event(
    seed, p, watchdog, soft, actions
) -> None:
    rng = np.random.default_rng(seed)
    soft_limits = SoftLimits.from_points([(0, 4.0, 5.0), (90, 13.0, 20.0)]) if soft else None
    limits = SafetyLimits(soft_limits=soft_limits, watchdog_samples=watchdog)
    reference, kernel = (SafetySupervisor(limits, dt_s=DT_S), KernelSupervisor(limits, dt_s=DT_S))
    changes = [{"f_max_n": 30.0}, {"rise_rate_n_per_s": math.nan}, {"soft_limits": None}]
    at = dict(actions)
    for k, (medial, lateral, m) in enumerate(_random_stream(rng, 80, p)):
        a = reference.step(medial, lateral, m)
        b = kernel.step(medial, lateral, m)
        assert (a.medial_n, a.lateral_n, a.fault, a.sample_index) == (
            b.medial_n,
            b.lateral_n,
            b.fault,
            b.sample_index,
        )
        assert a.events == b.events
        action = at.get(k)
        if action == 0:
            assert reference.reset() == kernel.reset()
        elif action is not None:
            outcomes = []
            for sup in (reference, kernel):
                try:
                    outcomes.append(sup.update_limits(changes[action - 1]))
                except ValueError as exc:
                    outcomes.append(str(exc))
            assert outcomes[0] == outcomes[1]
    assert reference.fault_log() == kernel.fault_log()
    assert reference.status() == kernel.status()


def test_the_kernel_supervisor_renders_python_objects_as_the_reference() -> None:
    limits = SafetyLimits(watchdog_samples=2)
    sups = (SafetySupervisor(limits, dt_s=DT_S), KernelSupervisor(limits, dt_s=DT_S))
    inputs = [
        (10.0, 10.0, Measurement(0, 0.0, 30.0, 1.0, 1.0)),
        ("40", 10.0, Measurement(1, 0.001, 30.0, 1.1, 1.0)),
        (10**400, 10.0, Measurement(2, 0.002, 30.0, "2.0", 1.0)),  # type: ignore[arg-type]
        (10.0, 10.0, "not a measurement"),
        (10.0, 10.0, object()),
        (10.0, 10.0, Measurement(1.5, 0.003, 30.0, 1.2, 1.0)),  # type: ignore[arg-type]
        (10.0, 10.0, Measurement(7, 0.004, 30.0, None, 1.0)),
    ]
    for medial, lateral, m in inputs:
        outs = [sup.step(medial, lateral, m) for sup in sups]  # type: ignore[arg-type]
        assert outs[0].events == outs[1].events
    assert sups[0].fault_log() == sups[1].fault_log()
    for bad in ({"f_max_n": math.inf}, {"watchdog_samples": 0}):
        errors = []
        for sup in sups:
            with pytest.raises(ValueError) as info:
                sup.update_limits(bad)
            errors.append(str(info.value))
        assert errors[0] == errors[1]
    assert sups[0].fault_log() == sups[1].fault_log()
    assert sups[0].status() == sups[1].status()


def test_the_log_read_while_it_wraps_is_the_references() -> None:
    """fault_log read at every sample of a chattering command, a fault and a reset, while the
    four-event rings wrap: what KernelSupervisor renders from records seen before is the
    reference's log at every read."""
    sups = [t(SafetyLimits(), dt_s=DT_S, log_size=4) for t in (SafetySupervisor, KernelSupervisor)]
    for k in range(200):
        command = (math.nan if k == 90 else 0.0 if k % 3 else 1e3, 0.0)
        for sup in sups:
            if k == 120:
                sup.reset()
            sup.step(*command, Measurement(k, k * DT_S, 30.0, 0.0, 0.0))
        assert sups[0].fault_log() == sups[1].fault_log()


# -- the compile cache ------------------------------------------------------------------------


def test_the_cache_directory_is_named_after_every_kernel_source(tmp_path, monkeypatch) -> None:
    """Numba keys its cache on a function's own file only; the kernel's directory name changes
    when any kernel module does, so no stale machine code of a changed callee is ever loaded."""
    assert jit.CACHE_DIR is not None and jit.CACHE_DIR.name == f"kernel-{jit._source_hash()}"
    for source in Path(jit.__file__).parent.glob("*.py"):
        (tmp_path / source.name).write_bytes(source.read_bytes())
    monkeypatch.setattr(jit, "_KERNEL_DIR", tmp_path)
    before = jit._source_hash()
    plant_py = tmp_path / "plant.py"
    plant_py.write_text(plant_py.read_text() + "\n# a change in a callee\n")
    assert jit._source_hash() != before
