"""The phase-learning controller: recovery against the oracle, safety, live switching, its
allocation step, the controller model and batch runs."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from kneebrace.conditions import mismatched_controller_model
from kneebrace.control.phase_learning import MARGIN_N
from kneebrace.gait import normative_gait
from kneebrace.kernel import LoopModel, loop_inputs, run_batch
from kneebrace.kernel.phase_learning import target_step
from kneebrace.loop import (
    SensorReadings,
    build_closed_loop,
    identify_patient_inverse_plant,
    run_config,
)
from kneebrace.metrics import recovery_pct
from kneebrace.model import default_plant
from kneebrace.oracle import oracle_forces
from kneebrace.patient import Patient
from kneebrace.settings import BraceSettings
from kneebrace.simulation import simulate

pytestmark = pytest.mark.xdist_group("kernel")

STRIDE = 1100
IDEAL = BraceSettings(slew_rate_n_per_s=5120.0)  # the oracle's actuators (the supervisor's cap)


@pytest.fixture(scope="module")
def setup():  # type: ignore[no-untyped-def]
    plant, geometry = default_plant()
    gait = normative_gait(duration_s=5 * 1.1, body_weight_kg=87.5)
    return plant, geometry, gait


def _last_stride_pct_of_oracle(plant, gait, settings: BraceSettings, series) -> dict[str, float]:  # type: ignore[no-untyped-def]
    """Recovery of the last complete stride as % of the oracle's (a true bound at r = 1 and
    r = 0 for ideal PAMs)."""
    starts = gait.stride_indices()
    window = series.iloc[starts[-2] : starts[-1]]
    scale = {
        dof: float(np.mean(np.abs(window[f"deficient_{dof}"] - window[f"intact_{dof}"])))
        for dof in ("ap_mm", "ie_deg")
    }
    best = oracle_forces(
        plant,
        flexion_deg=window["flexion_deg"],
        ap_force_n=window["ap_force_n"],
        ie_torque_nmm=window["ie_torque_nmm"],
        reference_ap_mm=window["intact_ap_mm"],
        reference_ie_deg=window["intact_ie_deg"],
        ap_scale_mm=scale["ap_mm"],
        ie_scale_deg=scale["ie_deg"],
        priority_r=settings.priority_r,
    )
    out = {}
    for dof, oracle in (("ap_mm", best.braced_ap_mm), ("ie_deg", best.braced_ie_deg)):
        args = (window[f"intact_{dof}"], window[f"deficient_{dof}"])
        ours = recovery_pct(window[f"braced_{dof}"], *args)
        out[dof] = 100.0 * ours / recovery_pct(oracle, *args)
    return out


@pytest.mark.parametrize(
    ("priority_r", "dof", "at_least"), [(1.0, "ap_mm", 98.0), (0.0, "ie_deg", 85.0)]
)
def test_the_default_controller_reaches_the_oracle_in_the_prioritised_dof(
    setup, priority_r: float, dof: str, at_least: float
) -> None:  # type: ignore[no-untyped-def]
    plant, geometry, gait = setup
    settings = IDEAL.replace(priority_r=priority_r)
    assert settings.controller == "phase_learning"  # the default
    result = simulate(
        plant=plant, geometry=geometry, gait=gait, settings=settings, with_oracle=False
    )
    pct = _last_stride_pct_of_oracle(plant, gait, settings, result.series)
    # Stride 5 of 5 (measured: AP 99 % at r = 1, IE 88 % at r = 0); never above the bound.
    assert at_least <= pct[dof] <= 100.0 + 1e-6
    # The thesis controller on the same run, for scale: clearly below.
    thesis = simulate(
        plant=plant,
        geometry=geometry,
        gait=gait,
        settings=settings.replace(controller="thesis"),
        with_oracle=False,
    )
    assert _last_stride_pct_of_oracle(plant, gait, settings, thesis.series)[dof] < pct[dof]


def test_forces_do_not_alternate_and_stay_in_range(setup) -> None:  # type: ignore[no-untyped-def]
    plant, geometry, gait = setup
    series = simulate(
        plant=plant, geometry=geometry, gait=gait, settings=IDEAL, with_oracle=False
    ).series
    for side in ("medial", "lateral"):
        requested = series[f"requested_{side}_n"].to_numpy()
        assert np.all(np.isfinite(requested))
        assert requested.min() >= 0.0 and requested.max() <= IDEAL.f_max_n
        step = np.diff(series[f"{side}_n"].to_numpy())
        flips = (step[1:] * step[:-1] < 0) & (np.abs(step[1:]) > 0.5) & (np.abs(step[:-1]) > 0.5)
        assert int(flips.sum()) <= 2  # no sample-to-sample bang-bang (measured: 0 and 1)


@settings(
    max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    priority_r=st.floats(0.0, 1.0),
    learning_speed=st.floats(0.0, 1.0),
    f_max_n=st.floats(1.0, 80.0),
    slew=st.floats(80.0, 5120.0),
    noise_mm=st.floats(0.0, 2.0),
    seed=st.integers(0, 2**16),
)
def test_every_request_is_finite_in_range_and_supervised(
    setup, priority_r, learning_speed, f_max_n, slew, noise_mm, seed
) -> None:  # type: ignore[no-untyped-def]
    plant, geometry, gait = setup
    settings_ = BraceSettings(
        priority_r=priority_r,
        learning_speed=learning_speed,
        f_max_n=f_max_n,
        slew_rate_n_per_s=slew,
    )
    loop = build_closed_loop(
        plant=plant, geometry=geometry, settings=settings_, period_samples=STRIDE, dt_s=0.001,
        tables=_tables(plant),
    )  # fmt: skip
    rng = np.random.default_rng(seed)
    loop.sensor = lambda first, n: SensorReadings(
        ap_offset_mm=rng.normal(0.0, noise_mm, n), ie_offset_deg=rng.normal(0.0, 1.5 * noise_mm, n)
    )
    inputs = loop.inputs(**_signals(plant, gait))
    out = loop.step(inputs, 1300)
    for side in ("medial", "lateral"):
        requested = out[f"requested_{side}_n"]
        commanded = out[f"commanded_{side}_n"]
        assert np.all(np.isfinite(requested)) and np.all(np.isfinite(commanded))
        assert requested.min() >= 0.0 and requested.max() <= f_max_n
        assert commanded.min() >= 0.0 and commanded.max() <= f_max_n + 1e-9
        assert np.max(np.abs(np.diff(commanded))) <= slew * 0.001 + 1e-9
    memory = loop.controller_state.phase_memory[0]
    assert memory.min() >= -MARGIN_N and memory.max() <= f_max_n + MARGIN_N
    assert loop.fault is None


_TABLES: dict[int, object] = {}


def _signals(plant, gait) -> dict[str, np.ndarray]:  # type: ignore[no-untyped-def]
    """The gait's inputs of a loop, with the intact knee's motion as the reference."""
    unbraced = plant.solve(gait.flexion_deg, gait.ap_force_n, gait.ie_torque_nmm, 0.0, 0.0)
    return dict(
        flexion_deg=gait.flexion_deg,
        ap_force_n=gait.ap_force_n,
        ie_torque_nmm=gait.ie_torque_nmm,
        reference_ap_mm=unbraced.intact_ap_mm,
        reference_ie_deg=unbraced.intact_ie_deg,
    )


def _tables(plant):  # type: ignore[no-untyped-def]
    if id(plant) not in _TABLES:
        _TABLES[id(plant)] = identify_patient_inverse_plant(plant)
    return _TABLES[id(plant)]


def test_switching_controllers_live_starts_learning_afresh(setup) -> None:  # type: ignore[no-untyped-def]
    plant, geometry, gait = setup
    loop = build_closed_loop(
        plant=plant, geometry=geometry, settings=IDEAL.replace(controller="thesis"),
        period_samples=STRIDE, dt_s=0.001, tables=_tables(plant),
    )  # fmt: skip
    inputs = loop.inputs(**_signals(plant, gait))
    loop.step(inputs, STRIDE)
    assert np.any(loop.learned_signal_n()[0] != 0.0)  # the thesis ILC learned
    with pytest.raises(ValueError, match="restart_controller"):
        loop.apply_settings(IDEAL)
    loop.restart_controller(IDEAL)
    assert loop.settings.controller == "phase_learning"
    assert np.all(loop.controller_state.phase_memory[0] == 0.0)
    assert np.all(loop.controller_state.ilc_signal[0] == 0.0)
    out = loop.step(inputs, 2 * STRIDE, start=STRIDE)
    assert np.all(out["feedforward_ap_n"] == 0.0)  # no inverse plant in this controller
    assert loop.controller_state.phase_memory[0].max() > 10.0  # it learned the AP pull
    # Its AP and IE parts are the requested forces (Eq. 4.4-4.5 inverted).
    np.testing.assert_allclose(
        out["learned_ap_n"], 0.5 * (out["requested_medial_n"] + out["requested_lateral_n"])
    )
    np.testing.assert_allclose(
        out["learned_ie_n"], out["requested_medial_n"] - out["requested_lateral_n"]
    )
    # And back: the thesis controller starts afresh too.
    loop.restart_controller(IDEAL.replace(controller="thesis"))
    assert np.all(loop.controller_state.phase_memory[0] == 0.0)
    back = loop.step(inputs, 10, start=0)
    assert np.all(np.isfinite(back["requested_medial_n"]))


def _brute_force(w, e, j, box):  # type: ignore[no-untyped-def]
    grid = [np.linspace(lo, hi, 401) for lo, hi in box]
    d1, d2 = np.meshgrid(*grid, indexing="ij")
    cost = w[0] * np.abs(e[0] + j[0][0] * d1 + j[0][1] * d2) + w[1] * np.abs(
        e[1] + j[1][0] * d1 + j[1][1] * d2
    )
    return float(cost.min())


@pytest.mark.parametrize("case", range(40))
def test_the_allocation_step_is_the_box_constrained_l1_minimum(case: int) -> None:
    rng = np.random.default_rng(case)
    w = rng.uniform(1e-3, 2.0, 2)
    e = rng.normal(0.0, 2.0, 2)
    j = rng.normal(0.0, 0.05, (2, 2))
    cmd = rng.uniform(0.0, 80.0, 2)
    box = [(-cmd[0], 80.0 - cmd[0]), (-cmd[1], 80.0 - cmd[1])]
    d1, d2 = target_step(
        w[0], w[1], e[0], e[1], j[0, 0], j[0, 1], j[1, 0], j[1, 1], *box[0], *box[1]
    )
    assert box[0][0] <= d1 <= box[0][1] and box[1][0] <= d2 <= box[1][1]
    cost = w[0] * abs(e[0] + j[0, 0] * d1 + j[0, 1] * d2) + w[1] * abs(
        e[1] + j[1, 0] * d1 + j[1, 1] * d2
    )
    # Exact: never worse than the best point of a fine grid over the box.
    assert cost <= _brute_force(w, e, j, box) + 1e-9


def test_the_allocation_step_zeroes_both_errors_when_it_can() -> None:
    # J = diag(-0.05, 0.02): 1 mm anterior and 0.1 deg external need d = (20, -5).
    d1, d2 = target_step(1.0, 1.0, 1.0, 0.1, -0.05, 0.0, 0.0, 0.02, -40.0, 40.0, -40.0, 40.0)
    assert (d1, d2) == pytest.approx((20.0, -5.0))
    # r = 1 with a pull beyond the box: AP as far as the box allows, IE second.
    d1, d2 = target_step(1.0, 1e-3, 5.0, 0.0, -0.05, -0.05, 0.02, -0.02, 0.0, 10.0, 0.0, 10.0)
    assert (d1, d2) == pytest.approx((10.0, 10.0))


def test_the_controller_model_is_packed_on_its_own_and_used(setup) -> None:  # type: ignore[no-untyped-def]
    plant, geometry, gait = setup
    other_plant, other_geometry = mismatched_controller_model(Patient(knee_side=geometry.knee_side))
    with pytest.raises(ValueError, match="both"):
        LoopModel(
            plant=plant, geometry=geometry, tables=_tables(plant), controller_plant=other_plant
        )
    nominal = simulate(plant=plant, geometry=geometry, gait=gait, settings=IDEAL, with_oracle=False)
    mismatched = simulate(
        plant=plant, geometry=geometry, gait=gait, settings=IDEAL, with_oracle=False,
        controller_model=(other_plant, other_geometry),
    )  # fmt: skip
    a, b = (r.series["requested_medial_n"].to_numpy() for r in (nominal, mismatched))
    assert not np.array_equal(a, b)  # the Jacobian came from the other model
    # The unbraced knee is the patient's either way, and the mismatched controller still
    # recovers most of the AP motion by stride 5 (measured 99 % of the oracle over 16 strides).
    assert np.array_equal(nominal.series["deficient_ap_mm"], mismatched.series["deficient_ap_mm"])
    pct = _last_stride_pct_of_oracle(plant, gait, IDEAL, mismatched.series)
    assert pct["ap_mm"] >= 95.0


def test_a_batch_runs_the_controller_as_the_live_loop(setup) -> None:  # type: ignore[no-untyped-def]
    plant, geometry, gait = setup
    tables = _tables(plant)
    signals = _signals(plant, gait)
    runs = [
        IDEAL.replace(priority_r=r, learning_speed=s)
        for r, s in itertools.product((1.0, 0.0), (0.5, 1.0))
    ]
    n = 2 * STRIDE
    model = LoopModel(plant=plant, geometry=geometry, tables=tables)
    batch = run_batch(
        [model], [run_config(s, period_samples=STRIDE) for s in runs], loop_inputs(1, **signals),
        n_samples=n, dt_s=0.001,
    )  # fmt: skip
    for i, s in enumerate(runs):
        loop = build_closed_loop(
            plant=plant, geometry=geometry, settings=s, period_samples=STRIDE, dt_s=0.001,
            tables=tables,
        )  # fmt: skip
        out = loop.step(loop.inputs(**signals), n)
        np.testing.assert_array_equal(batch.columns["braced_ap_mm"][i], out["braced_ap_mm"])
        np.testing.assert_array_equal(batch.columns["medial_n"][i], out["medial_n"])


@pytest.mark.parametrize("priority_r", [1.0, 0.0])
def test_round_off_in_the_loads_does_not_move_the_recovery(setup, priority_r: float) -> None:  # type: ignore[no-untyped-def]
    plant, geometry, gait = setup
    settings_ = IDEAL.replace(priority_r=priority_r)
    nudge = 1.0 + np.random.default_rng(3).uniform(-1e-12, 1e-12, gait.n_samples)
    perturbed = dataclasses.replace(
        gait, ap_force_n=gait.ap_force_n * nudge, ie_torque_nmm=gait.ie_torque_nmm * nudge
    )
    recoveries = []
    for g in (gait, perturbed):
        s = simulate(plant=plant, geometry=geometry, gait=g, settings=settings_, with_oracle=False)
        window = s.series.iloc[gait.stride_indices()[-2] :]
        recoveries.append(
            [
                recovery_pct(window[f"braced_{d}"], window[f"intact_{d}"], window[f"deficient_{d}"])
                for d in ("ap_mm", "ie_deg")
            ]
        )
    # Measured over 16 strides: below 1e-11 percentage points at r = 1, 0.5 and 0.
    np.testing.assert_allclose(recoveries[0], recoveries[1], rtol=0, atol=1e-6)
