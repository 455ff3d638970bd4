"""Any patient, any weight: the knee model beyond its measured range (kneebrace.extrapolation).

The laxity data end at AP +-99.764 N and IE +-5 159.7 N*mm; the normative gait scales with body
weight (-400 N posterior at 87.5 kg, about -686 N at 150 kg). Runs of 50-150 kg must finish with
safe forces, the extrapolated samples counted, the curves monotone across the end of the data
and their slope beyond it the end stiffness; beyond the hard limit the model refuses.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from kneebrace.conventions import AP_LOAD_HARD_LIMIT_N, IE_TORQUE_HARD_LIMIT_NMM, LOAD_HARD_LIMIT
from kneebrace.errors import OperatingRangeError
from kneebrace.extrapolation import ExtrapolationCount, beyond_thesis_range
from kneebrace.gait import normative_gait
from kneebrace.live import LiveRun
from kneebrace.loop import ClosedLoop, build_closed_loop, identify_patient_inverse_plant
from kneebrace.model import default_plant
from kneebrace.patient import Patient
from kneebrace.plant import check_operating_range
from kneebrace.settings import BraceSettings
from tests.utils import assert_close

DT_S = 0.001
STRIDE = 1100
WEIGHTS_KG = (50.0, 70.0, 87.5, 95.0, 110.0, 130.0, 150.0)


@pytest.fixture(scope="module")
def setup():
    plant, geometry = default_plant()
    return plant, geometry, identify_patient_inverse_plant(plant)


def _run(setup, body_weight_kg: float, settings: BraceSettings, strides: int = 3):
    """``strides`` normative gait cycles at ``body_weight_kg``: (inputs, columns, loop)."""
    plant, geometry, tables = setup
    gait = normative_gait(body_weight_kg=body_weight_kg, duration_s=1.1 * strides - DT_S)
    unbraced = plant.solve(gait.flexion_deg, gait.ap_force_n, gait.ie_torque_nmm, 0.0, 0.0)
    inputs = {
        "flexion_deg": np.asarray(gait.flexion_deg),
        "ap_force_n": np.asarray(gait.ap_force_n),
        "ie_torque_nmm": np.asarray(gait.ie_torque_nmm),
        "reference_ap_mm": np.asarray(unbraced.intact_ap_mm),
        "reference_ie_deg": np.asarray(unbraced.intact_ie_deg),
    }
    loop = build_closed_loop(
        plant=plant,
        geometry=geometry,
        settings=settings,
        period_samples=STRIDE,
        dt_s=DT_S,
        tables=tables,
    )
    columns = loop.step(ClosedLoop.inputs(**inputs), gait.n_samples)
    return inputs, columns, loop, unbraced


def _assert_safe(columns, settings: BraceSettings) -> None:
    for side in ("medial_n", "lateral_n", "commanded_medial_n", "commanded_lateral_n"):
        force = np.asarray(columns[side], dtype=float)
        assert np.all(np.isfinite(force)), side
        assert force.min() >= 0.0 and force.max() <= settings.f_max_n + 1e-9, side
        step = settings.slew_rate_n_per_s * DT_S
        assert np.max(np.abs(np.diff(force))) <= step + 1e-9, side


def test_50_to_150_kg_run_safely_and_extrapolation_grows_with_weight(setup) -> None:
    brace = BraceSettings()
    measured, thesis = [], []
    for weight in WEIGHTS_KG:
        inputs, columns, loop, unbraced = _run(setup, weight, brace)
        _assert_safe(columns, brace)
        for name in ("braced_ap_mm", "braced_ie_deg"):
            assert np.all(np.isfinite(np.asarray(columns[name], dtype=float))), (weight, name)
        flags = np.asarray(columns["extrapolated"])
        assert loop.extrapolated_samples == int(np.count_nonzero(flags))
        # The unbraced knees' part of the flag is the vectorized plant's, sample for sample.
        assert np.all(flags[np.asarray(unbraced.outside_measured_range)])
        count = ExtrapolationCount.from_flags(flags, inputs["ap_force_n"], inputs["ie_torque_nmm"])
        measured.append(count.extrapolated_pct)
        thesis.append(count.beyond_thesis_range_pct)
    # The cadaver was measured to +-99.8 N: even the lightest patient's gait leaves that range.
    assert min(measured) > 0.0
    assert np.all(np.diff(measured) > 0.0), measured
    # The thesis's +-400 N / +-12 500 N*mm range holds up to 87.5 kg and no further.
    light = [p for w, p in zip(WEIGHTS_KG, thesis, strict=True) if w <= 87.5]
    heavy = [p for w, p in zip(WEIGHTS_KG, thesis, strict=True) if w > 87.5]
    assert light == [0.0] * len(light)
    assert heavy[0] > 0.0 and np.all(np.diff(heavy) > 0.0), thesis


@settings(max_examples=6, deadline=None)
@given(weight=st.floats(50.0, 150.0), priority=st.sampled_from([1.0, 0.5]))
def test_any_weight_in_50_to_150_kg_runs_with_safe_forces(setup, weight, priority) -> None:
    brace = BraceSettings(priority_r=priority)
    inputs, columns, loop, _ = _run(setup, weight, brace, strides=2)
    _assert_safe(columns, brace)
    assert loop.extrapolated_samples == int(np.count_nonzero(columns["extrapolated"]))
    beyond = beyond_thesis_range(inputs["ap_force_n"], inputs["ie_torque_nmm"])
    assert beyond.any() == (weight > 87.52)


@settings(max_examples=25, deadline=None)
@given(flexion=st.floats(0.0, 90.0), knee=st.sampled_from(["intact", "deficient"]))
def test_displacement_is_monotone_across_the_measured_end_and_continues_its_stiffness(
    setup, flexion, knee
) -> None:
    plant = setup[0]
    model = getattr(plant, knee)
    for dof in ("ap", "ie"):
        low, high = plant.measured_load_range(dof)
        hard = LOAD_HARD_LIMIT[dof]
        loads = np.linspace(-hard, hard, 801)
        assert np.any(loads < low) and np.any(loads > high)
        zeros = np.zeros_like(loads)
        ap, ie = (loads, zeros) if dof == "ap" else (zeros, loads)
        state = plant.solve(np.full(loads.shape, flexion), ap, ie, 0.0, 0.0)
        x = np.asarray(getattr(state, f"{knee}_{'ap_mm' if dof == 'ap' else 'ie_deg'}"))
        assert np.all(np.diff(x) > 0.0), (knee, dof, flexion)
        assert np.array_equal(state.outside_measured_range, (loads < low) | (loads > high))
        # Beyond each end of the data the slope is the compliance at that end (analytic).
        for end, far in ((high, hard), (low, -hard)):
            x_end, c_end = model.displacement_and_compliance(dof, end, flexion)
            far_state = plant.solve(flexion, *((far, 0.0) if dof == "ap" else (0.0, far)), 0, 0)
            x_far = getattr(far_state, f"{knee}_{'ap_mm' if dof == 'ap' else 'ie_deg'}")
            assert_close(x_far, x_end + c_end * (far - end), rtol=1e-9, atol=1e-9)


def test_loads_beyond_the_hard_limit_are_refused_naming_it() -> None:
    check_operating_range(np.array([30.0]), np.array([-AP_LOAD_HARD_LIMIT_N]), np.array([0.0]))
    with pytest.raises(OperatingRangeError, match=r"\[-800, 800\] N.*hard limit"):
        check_operating_range(np.array([30.0]), np.array([-801.0]), np.array([0.0]))
    with pytest.raises(OperatingRangeError, match=r"\[-25000, 25000\] N\*mm.*hard limit"):
        check_operating_range(
            np.array([30.0]), np.array([0.0]), np.array([IE_TORQUE_HARD_LIMIT_NMM + 1.0])
        )
    with pytest.raises(OperatingRangeError, match="hard limit"):
        LiveRun(Patient(body_weight_kg=200.0), BraceSettings())


def test_a_live_run_counts_its_extrapolated_samples() -> None:
    run = LiveRun(Patient(body_weight_kg=110.0), BraceSettings())
    batch = run.step(2 * STRIDE)
    whole = run.extrapolation()
    assert whole.samples == 2 * STRIDE
    assert whole.extrapolated_samples == int(np.count_nonzero(batch.extrapolated))
    assert whole.extrapolated_samples == run.loop.extrapolated_samples
    assert whole.beyond_thesis_range_samples > 0
    last = run.extrapolation(last_samples=STRIDE)
    assert last.samples == STRIDE and 0 < last.extrapolated_pct < 100
    assert last.notice().startswith("outside the measured cadaver range: ")
    assert last.notice().endswith("% beyond the loads the thesis simulated, ±400 N and ±12.5 N·m)")


def test_the_count_and_its_notice() -> None:
    none = ExtrapolationCount(samples=10, extrapolated_samples=0, beyond_thesis_range_samples=0)
    assert none.notice() == "" and none.extrapolated_pct == 0.0
    small = ExtrapolationCount(samples=1000, extrapolated_samples=3, beyond_thesis_range_samples=0)
    assert small.notice() == "outside the measured cadaver range: 0.3 % of samples, extrapolated"
    total = small + ExtrapolationCount(1000, 997, 500)
    assert (total.samples, total.extrapolated_samples, total.beyond_thesis_range_pct) == (
        2000,
        1000,
        25.0,
    )
    assert total.to_dict()["notice"] == total.notice()
    with pytest.raises(ValueError, match="extrapolated_samples"):
        ExtrapolationCount(samples=1, extrapolated_samples=2, beyond_thesis_range_samples=0)
