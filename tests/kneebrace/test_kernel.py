"""The compiled kernel against today's Python path, sample by sample.

The reference is :func:`kneebrace.simulation.simulate` (and :class:`ClosedLoop` where a sensor
model or a live operation is needed); the kernel must agree to 1e-9 (mm, deg, N) in every recorded
column and produce the same supervisor log. Its pieces are checked against the Python functions
they transcribe, with hypothesis where an input space is worth sweeping.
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

from kneebrace.actuators import DEFAULT_PAM_MODEL, PamActuators, PamLimits, _pam_output_one
from kneebrace.control.controller import ControllerSettings, ThesisController
from kneebrace.control.inverse_plant import InversePlantTables, identify_inverse_plant
from kneebrace.control.saturation import actuator_saturation_handler
from kneebrace.gait import GaitProfile, normative_gait
from kneebrace.geometry import BraceGeometry, brace_loads_with_derivatives, pam_lengths_mm
from kneebrace.kernel import (
    COLUMNS,
    KernelLoop,
    KernelSupervisor,
    LoopModel,
    RunConfig,
    batch_bytes_per_run,
    run_batch,
)
from kneebrace.kernel import _jit as jit
from kneebrace.kernel import brace as kbrace
from kneebrace.kernel import control as kcontrol
from kneebrace.kernel import laxity as klaxity
from kneebrace.kernel import pam as kpam
from kneebrace.kernel.events import KIND_NAMES
from kneebrace.kernel.pack import pack_models
from kneebrace.laxity import default_knee_models
from kneebrace.model import build_plant, default_plant
from kneebrace.plant import KneeBracePlant
from kneebrace.safety import Measurement, SafetyLimits, SafetySupervisor, SoftLimits
from kneebrace.simulation import ClosedLoop, simulate, simulation_safety_limits
from tests.kneebrace.test_safety import CI_SETTINGS, _random_stream
from tests.utils import assert_close

pytestmark = pytest.mark.xdist_group("kernel")  # one worker compiles the kernel, once

DT_S = 0.001
STRIDE = 1100  # samples per normative gait cycle (1.1 s at 1 kHz)
TOLERANCE = 1e-9  # mm, deg, N (the equivalence bound)
#: Columns compared with the reference, and the reference's name for the supervisor output.
MOTION_AND_FORCES = (
    "braced_ap_mm",
    "braced_ie_deg",
    "requested_medial_n",
    "requested_lateral_n",
    "medial_n",
    "lateral_n",
    "feedforward_ap_n",
    "feedforward_ie_n",
    "learned_ap_n",
    "learned_ie_n",
    "deficient_ap_mm",
    "deficient_ie_deg",
)
#: The kernel squares with ``y * y`` (as the numpy twin ``pam_output`` does), the scalar twin
#: ``_pam_output_one`` with C ``pow(y, 2)``: the two differ in the last bit now and then.
PRESSURE_TOLERANCE_KPA = 1e-9


@dataclasses.dataclass(frozen=True)
class Conditions:
    plant: KneeBracePlant
    geometry: BraceGeometry
    gait: GaitProfile
    flexion_deg: np.ndarray
    reference_ap_mm: np.ndarray
    reference_ie_deg: np.ndarray
    tables: InversePlantTables


def _conditions(flexion: float | str, *, f_max_n: float = 80.0) -> Conditions:
    plant, geometry = default_plant()
    gait = normative_gait(duration_s=12.0)
    if flexion == "gait":
        flexion_deg = np.asarray(gait.flexion_deg, dtype=float)
        grid = tuple(plant.deficient.fitted_flexion_deg)  # type: ignore[attr-defined]
    else:
        flexion_deg = np.full(gait.n_samples, float(flexion))
        grid = (float(flexion),)
    unbraced = plant.solve(flexion_deg, gait.ap_force_n, gait.ie_torque_nmm, 0.0, 0.0)
    return Conditions(
        plant=plant,
        geometry=geometry,
        gait=gait,
        flexion_deg=flexion_deg,
        reference_ap_mm=np.asarray(unbraced.intact_ap_mm),
        reference_ie_deg=np.asarray(unbraced.intact_ie_deg),
        tables=identify_inverse_plant(plant, flexion_deg=grid, f_max_n=f_max_n),
    )


@pytest.fixture(scope="module")
def gait_conditions() -> Conditions:
    return _conditions("gait")


@pytest.fixture(scope="module")
def fixed_conditions() -> Conditions:
    return _conditions(30.0)


def _model(c: Conditions) -> LoopModel:
    return LoopModel(plant=c.plant, geometry=c.geometry, tables=c.tables)


def _kernel(c: Conditions, config: RunConfig, **sensor: np.ndarray):
    return run_batch(
        [_model(c)],
        [config],
        flexion_deg=c.flexion_deg,
        ap_force_n=c.gait.ap_force_n,
        ie_torque_nmm=c.gait.ie_torque_nmm,
        reference_ap_mm=c.reference_ap_mm,
        reference_ie_deg=c.reference_ie_deg,
        dt_s=DT_S,
        **sensor,
    )


def _config(
    controller: ControllerSettings | None = None,
    *,
    safety: SafetyLimits | None = None,
    pam: PamLimits | None = None,
) -> RunConfig:
    controller = controller or ControllerSettings()
    return RunConfig(
        controller=controller,
        safety=safety or simulation_safety_limits(controller.f_max_n),
        pam_limits=pam or PamLimits(f_max_n=controller.f_max_n),
        period_samples=STRIDE,
    )


def _differences(kernel_columns: dict[str, np.ndarray], reference: pd.DataFrame) -> dict:
    """Max |kernel - reference| per compared column (NaN where exactly one side is NaN)."""
    out = {}
    for name in (*MOTION_AND_FORCES, "pressure_medial_kpa", "pressure_lateral_kpa"):
        k = np.asarray(kernel_columns[name], dtype=float)
        r = reference[name].to_numpy(dtype=float)
        both_nan = np.isnan(k) & np.isnan(r)
        out[name] = float(np.max(np.where(both_nan, 0.0, np.abs(k - r)), initial=0.0))
    return out


def _assert_equivalent(kernel_columns: dict[str, np.ndarray], reference: pd.DataFrame) -> None:
    diff = _differences(kernel_columns, reference)
    worst = {k: v for k, v in diff.items() if not v <= TOLERANCE and "pressure" not in k}
    assert not worst, f"kernel differs from the Python path: {worst}"
    for name in ("pressure_medial_kpa", "pressure_lateral_kpa"):
        assert diff[name] <= PRESSURE_TOLERANCE_KPA, (name, diff[name])
    states = reference["saturation_state"].to_numpy()
    np.testing.assert_array_equal(kernel_columns["saturation_state"], states)


# -- 12 s runs against simulate() --------------------------------------------------------------

SIMULATE_CASES = {
    "gait r=1": ("gait", ControllerSettings(priority_r=1.0), None, None),
    "gait r=0.5": ("gait", ControllerSettings(priority_r=0.5), None, None),
    "gait r=0": ("gait", ControllerSettings(priority_r=0.0), None, None),
    "30 deg": (30.0, ControllerSettings(), None, None),
    "inverse plant off": ("gait", ControllerSettings(inverse_plant=False), None, None),
    "anti-windup": ("gait", ControllerSettings(anti_windup=True, priority_r=0.0), None, None),
    "literal Eq. 4.1": (30.0, ControllerSettings(relaxation=1.0), None, None),
    "slew 2 N_max/s": (
        "gait",
        ControllerSettings(),
        PamLimits(rise_rate_nmax_per_s=2.0, fall_rate_nmax_per_s=2.0),
        None,
    ),
    "slew 16 N_max/s": (
        "gait",
        ControllerSettings(priority_r=0.5),
        PamLimits(rise_rate_nmax_per_s=16.0, fall_rate_nmax_per_s=16.0),
        None,
    ),
    "soft limits": (
        "gait",
        ControllerSettings(gamma_ap_n_per_mm=1.0),
        None,
        dataclasses.replace(
            simulation_safety_limits(80.0),
            soft_limits=SoftLimits.from_points([(0, 3.0, 2.0), (60, 5.0, 4.0)]),
        ),
    ),
    "f_max 50 N": ("gait", ControllerSettings(f_max_n=50.0, gamma_ie_n_per_deg=3.0), None, None),
}


@pytest.mark.parametrize("case", list(SIMULATE_CASES))
def test_kernel_reproduces_simulate(case, gait_conditions, fixed_conditions) -> None:
    flexion, controller, pam, safety = SIMULATE_CASES[case]
    c = gait_conditions if flexion == "gait" else fixed_conditions
    if controller.f_max_n != 80.0:
        c = dataclasses.replace(
            c,
            tables=identify_inverse_plant(
                c.plant, flexion_deg=tuple(c.tables.flexion_deg), f_max_n=controller.f_max_n
            ),
        )
    reference = simulate(
        plant=c.plant,
        geometry=c.geometry,
        gait=c.gait,
        flexion=flexion,
        settings=controller,
        pam_limits=pam,
        safety_limits=safety,
        tables=c.tables,
        with_oracle=False,
    )
    result = _kernel(c, _config(controller, safety=safety, pam=pam))
    columns = {name: values[0] for name, values in result.columns.items()}
    _assert_equivalent(columns, reference.series)
    assert result.fault_log(0) == reference.fault_log
    series = result.series(0, time_s=c.gait.time_s, cycle=reference.series["cycle"])
    pd.testing.assert_index_equal(series.columns, reference.series.columns)
    if case == "soft limits":  # the case exercises what it names
        assert {e["kind"] for e in reference.fault_log} >= {"soft_limit_ap", "soft_limit_ie"}
    if case.startswith("slew"):
        assert any(e["kind"] == "slew_limited" for e in reference.fault_log) or np.any(
            np.abs(np.diff(columns["medial_n"])) > 0
        )


# -- sensor faults and noise against ClosedLoop ------------------------------------------------


def _reference_loop(c: Conditions, config: RunConfig) -> ClosedLoop:
    return ClosedLoop(
        plant=c.plant,
        geometry=c.geometry,
        controller=ThesisController(
            c.tables, period_samples=config.period_samples, settings=config.controller
        ),
        supervisor=SafetySupervisor(config.safety, dt_s=DT_S),
        actuators=PamActuators(config.pam_limits),
        dt_s=DT_S,
    )


def _step_reference(loop: ClosedLoop, c: Conditions, samples: range) -> pd.DataFrame:
    rows = []
    for k in samples:
        out = loop.step(
            flexion_deg=float(c.flexion_deg[k]),
            ap_force_n=float(c.gait.ap_force_n[k]),
            ie_torque_nmm=float(c.gait.ie_torque_nmm[k]),
            reference_ap_mm=float(c.reference_ap_mm[k]),
            reference_ie_deg=float(c.reference_ie_deg[k]),
        )
        req = out.request
        rows.append(
            {
                "braced_ap_mm": out.braced_ap_mm,
                "braced_ie_deg": out.braced_ie_deg,
                "requested_medial_n": req.f_medial_n,
                "requested_lateral_n": req.f_lateral_n,
                "medial_n": out.delivered_medial_n,
                "lateral_n": out.delivered_lateral_n,
                "feedforward_ap_n": req.feedforward_ap_n,
                "feedforward_ie_n": req.feedforward_ie_n,
                "learned_ap_n": req.learned_ap_n,
                "learned_ie_n": req.learned_ie_n,
                "pressure_medial_kpa": out.pressure_medial_kpa,
                "pressure_lateral_kpa": out.pressure_lateral_kpa,
                "saturation_state": req.saturation_state,
                "commanded_medial_n": out.commanded_medial_n,
                "fault": out.fault,
            }
        )
    frame = pd.DataFrame(rows)
    unbraced = c.plant.solve(
        c.flexion_deg[samples.start : samples.stop],
        c.gait.ap_force_n[samples.start : samples.stop],
        c.gait.ie_torque_nmm[samples.start : samples.stop],
        0.0,
        0.0,
    )
    frame["deficient_ap_mm"] = unbraced.deficient_ap_mm
    frame["deficient_ie_deg"] = unbraced.deficient_ie_deg
    return frame


def _sensor(offset_ap: np.ndarray, offset_ie: np.ndarray, missing: np.ndarray):
    def sensor(k: int, ap: float, ie: float) -> tuple[float | None, float | None]:
        if missing[k]:
            return None, None
        return ap + float(offset_ap[k]), ie + float(offset_ie[k])

    return sensor


SENSOR_CASES = ("nan sample", "dropout", "noise")


@pytest.mark.parametrize("case", SENSOR_CASES)
def test_kernel_reproduces_the_sensor_fault_paths(case, gait_conditions) -> None:
    c = gait_conditions
    n = c.gait.n_samples
    rng = np.random.default_rng(7)
    offset_ap, offset_ie, missing = np.zeros(n), np.zeros(n), np.zeros(n, dtype=bool)
    if case == "nan sample":
        offset_ap[3000] = math.nan  # one garbage reading: fault latched, ramp to zero
    elif case == "dropout":
        missing[3000:3100] = True  # 100 ms without data: the 50-sample watchdog trips
    else:
        offset_ap[:] = rng.normal(0.0, 0.2, n)
        offset_ie[:] = rng.normal(0.0, 0.3, n)
    config = _config(ControllerSettings(priority_r=0.5))
    loop = _reference_loop(c, config)
    loop.sensor = _sensor(offset_ap, offset_ie, missing)
    reference = _step_reference(loop, c, range(n))
    result = _kernel(
        c,
        config,
        sensor_ap_offset_mm=offset_ap,
        sensor_ie_offset_deg=offset_ie,
        sensor_missing=missing,
    )
    columns = {name: values[0] for name, values in result.columns.items()}
    _assert_equivalent(columns, reference)
    assert result.fault_log(0) == loop.supervisor.fault_log()
    kinds = [None if f < 0 else KIND_NAMES[f] for f in columns["fault_kind"]]
    assert kinds == [f if isinstance(f, str) else None for f in reference["fault"]]
    if case != "noise":
        expected = "non_finite_measurement" if case == "nan sample" else "watchdog_missing"
        assert result.fault_kind(0) == expected == loop.supervisor.fault.kind  # type: ignore[union-attr]
        assert columns["medial_n"][-1] == 0.0 and columns["lateral_n"][-1] == 0.0


# -- many runs at once ---------------------------------------------------------------------------


def _second_patient(c: Conditions) -> LoopModel:
    """Another patient: the uncalibrated default geometry (its own plant and inverse plant)."""
    geometry = BraceGeometry()
    knees = default_knee_models()
    plant = build_plant(intact=knees["intact"], deficient=knees["deficient"], geometry=geometry)
    grid = tuple(plant.deficient.fitted_flexion_deg)  # type: ignore[attr-defined]
    return LoopModel(
        plant=plant, geometry=geometry, tables=identify_inverse_plant(plant, flexion_deg=grid)
    )


def test_a_batch_of_16_differing_runs_equals_16_single_runs(gait_conditions) -> None:
    c = gait_conditions
    models = [_model(c), _second_patient(c)]
    n = c.gait.n_samples
    rng = np.random.default_rng(3)
    configs, offsets, missing = [], np.zeros((16, n)), np.zeros((16, n), dtype=bool)
    for r in range(16):
        controller = ControllerSettings(
            priority_r=float(rng.choice([0.0, 0.5, 1.0])),
            gamma_ap_n_per_mm=float(rng.uniform(1.0, 8.0)),
            gamma_ie_n_per_deg=float(rng.uniform(0.5, 3.0)),
            inverse_plant=bool(r % 3),
            anti_windup=bool(r % 2),
        )
        slew = None if r % 4 == 0 else float(rng.choice([2.0, 8.0, 16.0]))
        configs.append(
            RunConfig(
                controller=controller,
                safety=simulation_safety_limits(80.0),
                pam_limits=PamLimits(rise_rate_nmax_per_s=slew, fall_rate_nmax_per_s=slew),
                period_samples=STRIDE if r % 5 else 1000,
                model=r % 2,
            )
        )
        if r == 6:
            offsets[r, 5000] = math.inf
        if r == 9:
            missing[r, 2000:2200] = True
    reference = np.vstack([c.reference_ap_mm] * 16)  # rows differ only in settings and patient
    common = {
        "flexion_deg": c.flexion_deg,
        "ap_force_n": c.gait.ap_force_n,
        "ie_torque_nmm": c.gait.ie_torque_nmm,
        "reference_ie_deg": c.reference_ie_deg,
        "dt_s": DT_S,
    }
    batch = run_batch(
        models,
        configs,
        reference_ap_mm=reference,
        sensor_ap_offset_mm=offsets,
        sensor_missing=missing,
        threads=2,
        **common,  # type: ignore[arg-type]
    )
    for r in range(16):
        single = run_batch(
            [models[configs[r].model]],
            [dataclasses.replace(configs[r], model=0)],
            reference_ap_mm=reference[r],
            sensor_ap_offset_mm=offsets[r],
            sensor_missing=missing[r],
            **common,  # type: ignore[arg-type]
        )
        for name in COLUMNS:
            np.testing.assert_array_equal(batch.columns[name][r], single.columns[name][0], name)
        assert batch.fault_log(r) == single.fault_log(0)
    assert batch.fault_kind(6) == "non_finite_measurement"
    assert batch.fault_kind(9) == "watchdog_missing"
    ap = batch.columns["braced_ap_mm"]
    assert len({ap[r].tobytes() for r in range(16)}) == 16  # the runs really differ


# -- one live run, stepped in chunks, with the dashboard's live operations ---------------------


def test_a_live_run_with_settings_changes_and_resets_matches_closed_loop(gait_conditions) -> None:
    """KernelLoop stepped in uneven chunks, with every live operation the dashboard uses,
    against ClosedLoop given the same operations at the same samples."""
    c = gait_conditions
    config = _config(ControllerSettings())
    safety = dataclasses.replace(config.safety, watchdog_samples=20)
    config = dataclasses.replace(config, safety=safety)
    python = _reference_loop(c, config)
    n = 9000
    offset = np.zeros(n)
    offset[7000] = math.nan  # a fault near the end, then a clinician reset
    python.sensor = _sensor(offset, np.zeros(n), np.zeros(n, dtype=bool))
    kernel = KernelLoop(
        _model(c),
        settings=config.controller,
        safety_limits=safety,
        pam_limits=config.pam_limits,
        period_samples=STRIDE,
        dt_s=DT_S,
    )
    new_settings = ControllerSettings(priority_r=0.0, gamma_ap_n_per_mm=6.0, anti_windup=True)
    slow = PamLimits(rise_rate_nmax_per_s=8.0, fall_rate_nmax_per_s=8.0)
    operations = {
        1500: ("update", new_settings),
        2600: ("update_limits", {"f_max_n": 40.0}),
        3300: ("update_pam_limits", slow),
        4100: ("reset_learning", None),
        5200: ("set_period", 1000),
        6000: ("update", ControllerSettings(inverse_plant=False, relaxation=1.0)),
        7500: ("reset_fault", None),
    }
    edges = sorted({0, n, *operations, *range(0, n, 777)})
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        if a in operations:
            kind, value = operations[a]
            if kind == "update":
                python.controller.update(value)
                kernel.update(value)
            elif kind == "update_limits":
                assert python.supervisor.update_limits(value) == kernel.update_limits(value)
            elif kind == "update_pam_limits":
                delivered = kernel.delivered_n
                python.actuators = PamActuators(value, initial_n=delivered)
                kernel.update_pam_limits(value)
            elif kind == "reset_learning":
                python.controller.reset_learning()
                kernel.reset_learning()
            elif kind == "set_period":
                python.controller.set_period(value)
                kernel.set_period(value)
            else:
                assert python.supervisor.reset() is kernel.reset_fault() is True
        reference = _step_reference(python, c, range(a, b))
        out = kernel.step(
            c.flexion_deg[a:b],
            c.gait.ap_force_n[a:b],
            c.gait.ie_torque_nmm[a:b],
            c.reference_ap_mm[a:b],
            c.reference_ie_deg[a:b],
            sensor_ap_offset_mm=offset[a:b],
        )
        _assert_equivalent(out, reference)
    assert kernel.fault_log() == python.supervisor.fault_log()
    ap, ie = kernel.learned_signal_n()
    np.testing.assert_array_equal(ap, python.controller.ilc_ap.learned_signal)
    np.testing.assert_array_equal(ie, python.controller.ilc_ie.learned_signal)
    assert kernel.ilc_phase == python.controller.ilc_ap.phase


def test_a_live_run_has_a_fixed_memory_and_stops_on_a_plant_failure(fixed_conditions) -> None:
    c = fixed_conditions
    config = _config()
    loop = KernelLoop(
        _model(c),
        settings=config.controller,
        safety_limits=config.safety,
        pam_limits=config.pam_limits,
        period_samples=STRIDE,
        dt_s=DT_S,
        record=("braced_ap_mm",),
    )
    before = loop.state_bytes
    out = loop.step(
        c.flexion_deg[:500],
        c.gait.ap_force_n[:500],
        c.gait.ie_torque_nmm[:500],
        c.reference_ap_mm[:500],
        c.reference_ie_deg[:500],
    )
    assert set(out) == {"braced_ap_mm"} and out["braced_ap_mm"].shape == (500,)
    assert loop.state_bytes == before  # nothing grows while stepping
    # two ILC signals of one period plus two supervisor rings of 1000 events, and a little else
    assert before == pytest.approx(2 * STRIDE * 8 + 2 * 1000 * 12 * 8, rel=0.05)
    assert batch_bytes_per_run(STRIDE, log_size=16) < 25_000
    failing = KneeBracePlant(
        intact=c.plant.intact, deficient=c.plant.deficient, brace=c.plant.brace, max_iterations=1
    )
    with pytest.raises(RuntimeError, match="did not converge"):
        loop.set_model(LoopModel(plant=failing, geometry=c.geometry, tables=c.tables))
        loop.step([30.0], [300.0], [5000.0], [1.0], [0.0])


# -- the pieces against the functions they transcribe -------------------------------------------


@pytest.fixture(scope="module")
def packed(gait_conditions):
    return pack_models([_model(gait_conditions)])


@settings(max_examples=300, **CI_SETTINGS)
@given(
    flexion=st.floats(0.0, 90.0),
    ap=st.floats(-15.0, 25.0),
    ie=st.floats(-30.0, 30.0),
    medial=st.floats(0.0, 80.0),
    lateral=st.floats(0.0, 80.0),
)
def test_brace_loads_and_lengths_are_the_geometry_module_s(
    packed, gait_conditions, flexion, ap, ie, medial, lateral
) -> None:
    geometry = gait_conditions.geometry
    expected = brace_loads_with_derivatives(geometry, flexion, ap, ie, medial, lateral)
    c, s = kbrace.cos_sin_deg(flexion)
    got = kbrace.brace_loads_with_derivatives(packed.brace, 0, c, s, ap, ie, medial, lateral)
    fields = (
        "ap_force_n",
        "ie_torque_nmm",
        "dap_dap_n_per_mm",
        "dap_die_n_per_deg",
        "die_dap_nmm_per_mm",
        "die_die_nmm_per_deg",
    )
    assert got == tuple(float(getattr(expected, f)) for f in fields)
    lengths = pam_lengths_mm(geometry, flexion, ap, ie)
    assert kbrace.pam_lengths_mm(packed.brace, 0, c, s, ap, ie) == tuple(map(float, lengths))


@settings(max_examples=300, **CI_SETTINGS)
@given(
    dof=st.sampled_from(["ap", "ie"]),
    flexion=st.floats(0.0, 90.0),
    fraction=st.floats(-1.3, 1.3),
)
def test_laxity_curves_and_inverse_are_the_fitted_knee_s(
    packed, gait_conditions, dof, flexion, fraction
) -> None:
    knee = gait_conditions.plant.deficient
    limit = float(packed.deficient.load_limit[0 if dof == "ap" else 1])
    d = 0 if dof == "ap" else 1
    load = fraction * limit
    a, w = klaxity.weights(packed.deficient, 0, d, flexion)
    x, c, outside = klaxity.extended_forward(packed.deficient, 0, d, load, a, w)
    assert outside == (abs(load) > limit)
    inside = min(max(load, -limit), limit)
    expected = knee.displacement_and_compliance_scalar(dof, inside, flexion)
    if not outside:
        assert (x, c) == expected
        vector = knee.displacement_and_compliance(dof, np.array([load]), np.array([flexion]))
        assert_close([x, c], [vector[0][0], vector[1][0]], atol=0.0, rtol=1e-15)
        inverse = knee.ap_force_n(x, flexion) if dof == "ap" else knee.ie_torque_nmm(x, flexion)
        assert klaxity.disp_inverse(packed.deficient, 0, d, x, flexion) == float(inverse)
        assert_close(float(inverse), load, atol=1e-6 * limit)
    else:
        assert_close(x, expected[0] + expected[1] * (load - inside), atol=0.0, rtol=1e-15)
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
    force, pressure, eps, reachable = kpam.pam_output_one(packed.pam, 0, command, length)
    ref = _pam_output_one(command, length, DEFAULT_PAM_MODEL)
    assert (eps, reachable) == (ref[2], ref[3])
    assert_close([force, pressure], [ref[0], ref[1]], atol=0.0, rtol=1e-15)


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
    got = kcontrol.force_difference(packed.inverse, 0, dof, reference, measured, flexion)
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
