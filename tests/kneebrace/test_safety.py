"""Tests of the safety supervisor: every behaviour test runs against the reference
(kneebrace.reference_supervisor.SafetySupervisor) and the compiled kernel's
(kneebrace.kernel.KernelSupervisor),
through the ``supervisor_type`` fixture (tests/kneebrace/conftest.py)."""

from __future__ import annotations

import json
import math
import threading
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.optimize import brentq

from kneebrace.control.ilc import ArimotoILC
from kneebrace.conventions import PAM_MAX_FORCE_N
from kneebrace.model import default_plant
from kneebrace.reference_loop import ReferencePlant
from kneebrace.reference_supervisor import ActuatorPath, SafetySupervisor
from kneebrace.safety import (
    MAX_SLEW_RATE_N_PER_S,
    Measurement,
    SafetyLimits,
    SoftLimits,
    SupervisedCommand,
    UnsupervisedCommandError,
    forces_from_supervised,
    learned_signal_bounds,
    restraint_force_n,
)
from tests.utils import assert_close

DT_S = 0.001
EPS_N = 1e-9
#: Reproducible in CI (fixed examples, no example database). The too_slow health check is off
#: because the team's 2 shared cores are often loaded; it says nothing about correctness.
CI_SETTINGS: dict[str, Any] = {
    "derandomize": True,
    "database": None,
    "deadline": None,
    "suppress_health_check": [HealthCheck.too_slow],
}


def fresh(k: int, *, ap_mm: float = 2.0, ie_deg: float = 1.0, flexion_deg: float = 30.0):
    """A fresh reading: new sequence number and (tiny) new values each sample."""
    return Measurement(k, k * DT_S, flexion_deg, ap_mm + 1e-6 * k, ie_deg)


def check_step(prev: tuple[float, float], out: SupervisedCommand, limits: SafetyLimits) -> None:
    """The supervisor's invariants for one sample, given the limits in force at that sample."""
    rise = limits.rise_rate_n_per_s * DT_S
    fall = limits.fall_rate_n_per_s * DT_S
    for p, o in zip(prev, (out.medial_n, out.lateral_n), strict=True):
        assert isinstance(o, float) and math.isfinite(o)
        assert 0.0 <= o <= PAM_MAX_FORCE_N
        # within f_max, except while a lowered f_max is approached at the full fall rate
        assert o <= max(limits.f_max_n, p - fall) + EPS_N
        assert o - p <= rise + EPS_N
        assert p - o <= fall + EPS_N


def run_to_steady(sup: SafetySupervisor, medial: float, lateral: float, n: int, k0: int = 0):
    out = None
    for k in range(k0, k0 + n):
        out = sup.step(medial, lateral, fresh(k))
    assert out is not None
    return out


# --- settings ---------------------------------------------------------------------------------


def test_default_limits_match_thesis_hardware() -> None:
    lim = SafetyLimits()
    assert lim.f_max_n == PAM_MAX_FORCE_N
    assert lim.rise_rate_n_per_s == 16 * PAM_MAX_FORCE_N  # 16 N_max/s (thesis Sec. 5.5)
    assert_close(lim.watchdog_bound_s(DT_S), 0.050 + 80.0 / 1280.0)


@pytest.mark.parametrize(
    "field, value",
    [
        ("f_max_n", math.nan),
        ("f_max_n", math.inf),
        ("f_max_n", 0.0),
        ("f_max_n", -1.0),
        ("f_max_n", PAM_MAX_FORCE_N + 1e-6),
        ("f_max_n", "80"),
        ("rise_rate_n_per_s", math.nan),
        ("rise_rate_n_per_s", MAX_SLEW_RATE_N_PER_S * 1.01),
        ("rise_rate_n_per_s", 1.0),
        ("fall_rate_n_per_s", -math.inf),
        ("fault_ramp_rate_n_per_s", 2000.0),  # faster than the default fall rate
        ("watchdog_samples", 0),
        ("watchdog_samples", 2.5),
        ("watchdog_samples", True),
        ("watchdog_identical_values", 1),
        ("soft_limits", {"flexion_deg": (90,)}),
    ],
)
def test_invalid_limits_are_refused(field: str, value: object) -> None:
    with pytest.raises(ValueError):
        SafetyLimits(**{field: value})  # type: ignore[arg-type]


@pytest.mark.parametrize(
    "kwargs",
    [
        {"flexion_deg": ()},
        {"flexion_deg": (30.0, 30.0)},
        {"flexion_deg": (60.0, 30.0)},
        {"flexion_deg": (-1.0,)},
        {"flexion_deg": (0.0, 90.0), "max_anterior_ap_mm": (5.0,)},
        {"flexion_deg": (90.0,), "max_anterior_ap_mm": (math.nan,)},
        {"flexion_deg": (90.0,), "max_internal_ie_deg": (math.inf,)},
        {"flexion_deg": (90.0,), "ap_gain_n": 0.0},
        {"flexion_deg": (90.0,), "ap_length_mm": math.nan},
        {"flexion_deg": (90.0,), "ie_length_deg": 0.0},
    ],
)
def test_invalid_soft_limits_are_refused(kwargs: dict[str, object]) -> None:
    with pytest.raises(ValueError):
        SoftLimits(**kwargs)  # type: ignore[arg-type]


def test_soft_limit_table_interpolates_linearly_and_holds_ends() -> None:
    # thesis Sec. 2.4.2 example: 13 mm at 90 deg
    soft = SoftLimits.from_points([(90, 13.0, 20.0), (30, 7.0, 10.0)])
    assert soft.max_ap_mm_at(90.0) == 13.0
    assert soft.max_ap_mm_at(60.0) == pytest.approx(10.0)
    assert soft.max_ie_deg_at(45.0) == pytest.approx(12.5)
    assert soft.max_ap_mm_at(0.0) == 7.0  # held below the first point
    assert SoftLimits.from_points([(90, 13.0, None)]).max_ie_deg_at(90.0) is None
    with pytest.raises(ValueError):
        SoftLimits.from_points([(30, 7.0, None), (90, None, None)])


@settings(max_examples=1500, **CI_SETTINGS)
@given(
    table=st.lists(
        st.tuples(st.floats(0, 90), st.floats(-30, 50), st.floats(-45, 60)),
        min_size=1,
        max_size=6,
        unique_by=lambda p: p[0],
    ),
    flexion=st.floats(-10, 120),
)
def test_soft_limit_interpolation_stays_between_neighbouring_points(table, flexion) -> None:
    soft = SoftLimits.from_points(table)
    rows = sorted(table)
    for f, ap, ie in rows:  # nodes are reproduced
        assert soft.max_ap_mm_at(f) == pytest.approx(ap, abs=1e-9)
        assert soft.max_ie_deg_at(f) == pytest.approx(ie, abs=1e-9)
    fs = [r[0] for r in rows]
    i = int(np.searchsorted(fs, flexion))
    near = rows[max(i - 1, 0) : i + 1]  # the bracketing points (one at the ends)
    for col, value in ((1, soft.max_ap_mm_at(flexion)), (2, soft.max_ie_deg_at(flexion))):
        assert value is not None and math.isfinite(value)
        lo, hi = min(r[col] for r in near), max(r[col] for r in near)
        assert lo - 1e-9 <= value <= hi + 1e-9


def test_limits_round_trip_through_json(supervisor_type) -> None:
    soft = SoftLimits.from_points([(0, 6.0, 8.0), (90, 13.0, 20.0)], ap_gain_n=10.0)
    lim = SafetyLimits(f_max_n=55.0, watchdog_samples=20, soft_limits=soft)
    assert SafetyLimits.from_dict(json.loads(json.dumps(lim.as_dict()))) == lim
    sup = supervisor_type(SafetyLimits(), dt_s=DT_S)
    sup.update_limits({"soft_limits": {"flexion_deg": [90.0], "max_anterior_ap_mm": [12.0]}})
    assert sup.limits.soft_limits == SoftLimits.from_points([(90, 12.0, None)])
    for bad in ({"soft_limits": {"flexion_deg": [90.0], "gain": 1.0}}, {"f_max": 50.0}):
        with pytest.raises(ValueError):
            sup.update_limits(bad)
    with pytest.raises(ValueError):
        SafetyLimits.from_dict({"soft_limits": {"flexion_deg": [math.nan]}})


# --- restraint shape --------------------------------------------------------------------------


def test_restraint_is_c1_at_the_limit_and_matches_its_formula() -> None:
    kw = {"gain_n": 5.0, "length": 1.0, "cap_n": 80.0}
    assert restraint_force_n(0.0, **kw) == 0.0
    assert restraint_force_n(-3.0, **kw) == 0.0
    h = 1e-4
    slope_right = restraint_force_n(h, **kw) / h
    assert 0.0 < slope_right < 1e-3  # zero slope at the threshold (C1), value O(h^2)
    for d in (0.5, 1.0, 2.0, 2.9):
        assert_close(restraint_force_n(d, **kw), 5.0 * (math.exp(d) - 1.0 - d))
    assert restraint_force_n(3.1, **kw) == 80.0  # capped at what a PAM delivers
    assert restraint_force_n(1e9, **kw) == 80.0


@settings(max_examples=2000, **CI_SETTINGS)
@given(
    d=st.floats(-10, 10),
    step=st.floats(0, 1e-3),
    gain=st.floats(0.1, 80),
    length=st.floats(0.05, 20),
)
def test_restraint_is_monotone_bounded_and_continuous(d, step, gain, length) -> None:
    a = restraint_force_n(d, gain_n=gain, length=length, cap_n=80.0)
    b = restraint_force_n(d + step, gain_n=gain, length=length, cap_n=80.0)
    assert 0.0 <= a <= b <= 80.0
    # Lipschitz bound from the slope at the cap: no jump anywhere
    z_cap = math.log(80.0 / gain + 1.0) + 1.0  # beyond where G*(e^z - 1 - z) passes 80
    assert b - a <= gain / length * math.expm1(z_cap) * step + 1e-9


# --- slew, clipping and events ----------------------------------------------------------------


def test_output_rises_and_falls_at_the_slew_limits(supervisor_type) -> None:
    lim = SafetyLimits(rise_rate_n_per_s=800.0, fall_rate_n_per_s=1600.0)
    sup = supervisor_type(lim, dt_s=DT_S)
    outs = [sup.step(1e6, -1e6, fresh(k)) for k in range(120)]
    medial = np.array([o.medial_n for o in outs])
    assert_close(medial[:99], 0.8 * np.arange(1, 100))  # 800 N/s -> 0.8 N per sample
    assert_close(medial[100:], 80.0)  # clipped at f_max, 0 -> 80 N in 0.1 s
    assert all(o.lateral_n == 0.0 for o in outs)  # negative commands clip to zero
    falls = [sup.step(0.0, 0.0, fresh(k)).medial_n for k in range(120, 180)]
    assert_close(falls[:49], 80.0 - 1.6 * np.arange(1, 50), atol=1e-9)
    assert falls[50] == 0.0
    kinds = [e["kind"] for e in sup.fault_log()]
    assert kinds.count("command_clipped") == 1  # logged on transitions, not every sample
    assert "slew_limited" in kinds and "slew_limited_end" in kinds
    assert sup.fault is None


def test_commands_inside_the_limits_pass_unaltered(supervisor_type) -> None:
    sup = supervisor_type(SafetyLimits(), dt_s=DT_S)
    out = run_to_steady(sup, 37.5, 12.25, 100)
    assert (out.medial_n, out.lateral_n) == (37.5, 12.25)
    assert out.events == ()


# --- non-finite inputs ------------------------------------------------------------------------


@pytest.mark.parametrize(
    "source, bad",
    [
        ("command", math.nan),
        ("command", math.inf),
        ("command", -math.inf),
        ("command", "40"),
        ("command", 10**400),  # a Python int too large for a float
        ("command", np.array([1.0, 2.0])),
        ("measurement", math.nan),
        ("measurement", math.inf),
        ("measurement", 10**400),
        ("measurement", "2.0"),
        ("sequence", 10**400),
        ("sequence", 1.5),
    ],
)
def test_non_finite_input_ramps_to_zero_and_latches(
    supervisor_type, source: str, bad: object
) -> None:
    lim = SafetyLimits()
    sup = supervisor_type(lim, dt_s=DT_S)
    prev = (run_to_steady(sup, 60.0, 20.0, 100).medial_n, 20.0)
    k = 100
    if source == "command":
        out = sup.step(bad, 20.0, fresh(k))  # type: ignore[arg-type]
    elif source == "sequence":
        out = sup.step(60.0, 20.0, Measurement(bad, k * DT_S, 30.0, 2.5, 1.0))  # type: ignore[arg-type]
    else:
        out = sup.step(60.0, 20.0, Measurement(k, k * DT_S, 30.0, bad, 1.0))  # type: ignore[arg-type]
    check_step(prev, out, lim)
    assert out.fault is not None
    assert out.fault.kind in {"non_finite_command", "invalid_command", "non_finite_measurement"}
    assert any(e.severity == "fault" for e in out.events)
    ramp = lim.fault_ramp_rate_n_per_s * DT_S
    outs = [out]
    for k in range(101, 200):  # inputs are valid again, but the fault stays latched
        outs.append(sup.step(60.0, 20.0, fresh(k)))
        check_step((outs[-2].medial_n, outs[-2].lateral_n), outs[-1], lim)
    medial = np.array([o.medial_n for o in outs])
    assert_close(medial[:46], np.maximum(60.0 - ramp * np.arange(1, 47), 0.0), atol=1e-9)
    n_zero = math.ceil(60.0 / ramp)
    assert np.all(medial[n_zero - 1 :] == 0.0)
    assert all(o.lateral_n == 0.0 for o in outs[math.ceil(20.0 / ramp) - 1 :])
    assert sup.fault is not None
    assert sum(e["severity"] == "fault" for e in sup.fault_log()) == 1
    assert sup.reset()  # last inputs were valid
    assert sup.fault is None
    out = sup.step(60.0, 20.0, fresh(200))
    assert out.fault is None and 0.0 < out.medial_n <= lim.rise_rate_n_per_s * DT_S + EPS_N


def test_reset_is_refused_while_inputs_are_invalid(supervisor_type) -> None:
    sup = supervisor_type(SafetyLimits(), dt_s=DT_S)
    run_to_steady(sup, 50.0, 50.0, 10)
    sup.step(math.nan, 1.0, fresh(10))
    assert not sup.reset()
    sup.step(1.0, 1.0, Measurement(11, 0.011, math.nan, 2.0, 1.0))
    assert not sup.reset()
    sup.step(1.0, 1.0, fresh(12))
    assert sup.reset()
    resets = [e["kind"] for e in sup.fault_log() if str(e["kind"]).startswith("reset")]
    assert resets == ["reset_refused", "reset_refused", "reset"]


# --- watchdog ---------------------------------------------------------------------------------


def _stop_sensor(kind: str, k: int) -> Measurement | None:
    if kind == "missing":
        return None
    if kind == "same_sequence":
        return Measurement(99, k * DT_S, 30.0, 2.0 + 1e-3 * k, 1.0)  # values move, seq stuck
    if kind == "identical_values":
        return Measurement(k, k * DT_S, 30.0, 2.0, 1.0)  # seq and clock run, ADC frozen
    if kind == "channel_missing":
        return Measurement(k, k * DT_S, 30.0, None, 1.0)
    raise AssertionError(kind)


@pytest.mark.parametrize(
    "kind", ["missing", "same_sequence", "identical_values", "channel_missing"]
)
@pytest.mark.parametrize("watchdog_samples, fault_ramp", [(50, 1280.0), (7, 80.0), (200, 5120.0)])
def test_watchdog_reaches_zero_within_the_stated_bound(
    supervisor_type, kind, watchdog_samples, fault_ramp
) -> None:
    lim = SafetyLimits(
        watchdog_samples=watchdog_samples,
        rise_rate_n_per_s=5120.0,
        fall_rate_n_per_s=5120.0,
        fault_ramp_rate_n_per_s=fault_ramp,
    )
    sup = supervisor_type(lim, dt_s=DT_S)
    for k in range(99):
        sup.step(80.0, 80.0, fresh(k))
    last = sup.step(80.0, 80.0, Measurement(99, 0.099, 30.0, 2.0, 1.0))  # last fresh sample
    assert (last.medial_n, last.lateral_n) == (80.0, 80.0)
    prev = (80.0, 80.0)
    zero_at = None
    for i in range(1, 5000):
        out = sup.step(80.0, 80.0, _stop_sensor(kind, 99 + i))
        check_step(prev, out, lim)
        prev = (out.medial_n, out.lateral_n)
        if i < watchdog_samples:
            assert out.fault is None and prev == (80.0, 80.0)  # grace period
        else:
            assert out.fault is not None
            expected = "watchdog_missing" if "missing" in kind else "watchdog_frozen"
            assert out.fault.kind == expected
        if zero_at is None and prev == (0.0, 0.0):
            zero_at = i
    assert zero_at is not None
    elapsed_s = zero_at * DT_S  # from the last fresh sample to zero force
    bound_s = lim.watchdog_bound_s(DT_S)
    assert elapsed_s <= bound_s + 1e-12
    assert elapsed_s >= bound_s - 2 * DT_S  # the bound is tight, not loose by orders
    assert not sup.reset()  # still no fresh data
    sup.step(0.0, 0.0, fresh(10_000))
    assert sup.reset()


def test_watchdog_ignores_identical_values_when_told_to(supervisor_type) -> None:
    lim = SafetyLimits(watchdog_samples=5, watchdog_identical_values=False)
    sup = supervisor_type(lim, dt_s=DT_S)
    for k in range(100):
        out = sup.step(10.0, 10.0, Measurement(k, k * DT_S, 30.0, 2.0, 1.0))
    assert out.fault is None and out.medial_n == 10.0


def test_watchdog_counts_only_consecutive_stale_samples(supervisor_type) -> None:
    sup = supervisor_type(SafetyLimits(watchdog_samples=5), dt_s=DT_S)
    for k in range(200):
        out = sup.step(10.0, 10.0, None if k % 5 else fresh(k))  # 4 missing, 1 fresh, ...
    assert out.fault is None


# --- settings changes -------------------------------------------------------------------------


def test_out_of_range_settings_are_refused_without_a_fault(supervisor_type) -> None:
    sup = supervisor_type(SafetyLimits(), dt_s=DT_S)
    run_to_steady(sup, 30.0, 30.0, 50)
    before = sup.limits
    for bad in ({"f_max_n": 500.0}, {"watchdog_samples": -3}, {"no_such_field": 1.0}):
        with pytest.raises(ValueError):
            sup.update_limits(bad)
    with pytest.raises(ValueError):
        sup.update_limits(3.0)  # type: ignore[arg-type]
    assert sup.limits is before
    assert sup.fault is None
    assert run_to_steady(sup, 30.0, 30.0, 5, k0=50).medial_n == 30.0


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_non_finite_settings_are_refused_and_latch_a_fault(supervisor_type, value: float) -> None:
    sup = supervisor_type(SafetyLimits(), dt_s=DT_S)
    run_to_steady(sup, 30.0, 30.0, 50)
    with pytest.raises(ValueError):
        sup.update_limits({"rise_rate_n_per_s": value})
    assert sup.limits == SafetyLimits()
    assert sup.fault is not None and sup.fault.kind == "non_finite_settings"
    out = run_to_steady(sup, 30.0, 30.0, 30, k0=50)
    assert out.medial_n == 0.0


def test_lowering_f_max_ramps_down_at_the_fall_rate(supervisor_type) -> None:
    lim = SafetyLimits()
    sup = supervisor_type(lim, dt_s=DT_S)
    prev = (run_to_steady(sup, 80.0, 5.0, 100).medial_n, 5.0)
    new = sup.update_limits({"f_max_n": 20.0})
    outs = []
    for k in range(100, 200):
        out = sup.step(80.0, 5.0, fresh(k))
        check_step(prev, out, new)
        prev = (out.medial_n, out.lateral_n)
        outs.append(out.medial_n)
    fall = new.fall_rate_n_per_s * DT_S
    assert_close(outs[:46], 80.0 - fall * np.arange(1, 47))
    assert_close(outs[47:], 20.0)
    assert prev[1] == 5.0
    raised = sup.update_limits(SafetyLimits(f_max_n=40.0))
    out = sup.step(80.0, 5.0, fresh(200))
    assert_close(out.medial_n, 20.0 + raised.rise_rate_n_per_s * DT_S)


def test_settings_and_resets_from_another_thread_keep_the_invariants(supervisor_type) -> None:
    """The dashboard / REST API change settings, reset and read the log while the control loop
    runs: nothing but the expected ValueError is raised and every output keeps the invariants
    (against the loosest limits the other thread sets)."""
    sup = supervisor_type(SafetyLimits(), dt_s=DT_S)
    changes: list[dict[str, object]] = [
        {"f_max_n": 30.0},
        {"f_max_n": 80.0},
        {"rise_rate_n_per_s": 5120.0},
        {"f_max_n": -1},
    ]
    errors: list[BaseException] = []
    done = threading.Event()

    def clinician() -> None:
        i = 0
        while not done.is_set():
            try:
                try:
                    sup.update_limits(changes[i % len(changes)])
                except ValueError:
                    pass  # the invalid change is refused
                sup.reset()
                json.dumps(sup.status(), allow_nan=False)
                json.dumps(sup.fault_log(), allow_nan=False)
            except Exception as exc:  # reported to the main thread
                errors.append(exc)
            i += 1

    worker = threading.Thread(target=clinician)
    worker.start()
    prev = (0.0, 0.0)
    try:
        for k in range(3000):
            out = sup.step(1e3 if k % 200 < 100 else 0.0, 40.0, None if k % 97 == 0 else fresh(k))
            loosest = SafetyLimits(rise_rate_n_per_s=5120.0, fall_rate_n_per_s=1280.0)
            check_step(prev, out, loosest)
            prev = (out.medial_n, out.lateral_n)
    finally:
        done.set()
        worker.join()
    assert not errors
    assert sup.fault is None


# --- property: invariants over random input sequences -----------------------------------------

_command = st.one_of(
    st.floats(allow_nan=False, allow_infinity=False, min_value=-1e3, max_value=1e3),
    st.floats(min_value=-200.0, max_value=200.0),
    st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -1e308, 0.0, 80.0]),
    st.sampled_from([10**400, -(10**400), 3, True, None, "1", np.float32(np.nan)]),
)
_reading = st.one_of(
    st.floats(-40.0, 40.0),
    st.sampled_from([math.nan, math.inf, -math.inf, None, 13.0, 10**400, "2", np.float32(1)]),
)
_sensor = st.one_of(
    st.none(),
    st.tuples(st.integers(0, 4), st.floats(0, 90), _reading, _reading),
)


@settings(max_examples=600, **CI_SETTINGS)
@given(
    steps=st.lists(st.tuples(_command, _command, _sensor, st.booleans()), max_size=60),
    soft=st.booleans(),
)
def test_invariants_hold_for_any_input_sequence(supervisor_type, steps, soft) -> None:
    soft_limits = SoftLimits.from_points([(0, 4.0, 5.0), (90, 13.0, 20.0)]) if soft else None
    lim = SafetyLimits(soft_limits=soft_limits, watchdog_samples=3)
    sup = supervisor_type(lim, dt_s=DT_S)
    prev = (0.0, 0.0)
    seq = 0
    for medial, lateral, sensor, try_reset in steps:
        if sensor is None:
            m = None
        else:
            seq += sensor[0]  # 0 = repeated sequence number
            m = Measurement(seq, seq * DT_S, sensor[1], sensor[2], sensor[3])
        out = sup.step(medial, lateral, m)
        check_step(prev, out, lim)
        prev = (out.medial_n, out.lateral_n)
        if try_reset:
            sup.reset()
    json.dumps(sup.status(), allow_nan=False)
    json.dumps(sup.fault_log(), allow_nan=False)


_SPECIALS = np.array([math.nan, math.inf, -math.inf, 1e308, -1e308, 0.0, 80.0])


def _random_stream(rng: np.random.Generator, n: int, p: tuple[float, ...]):
    """n samples of (medial, lateral, measurement or None); p = (p_bad_cmd, p_missing,
    p_frozen, p_bad_sensor) probabilities of each injection per sample."""
    p_cmd, p_missing, p_frozen, p_sensor = p
    cmds = rng.normal(40.0, 60.0, size=(n, 2)) * rng.choice([1.0, 1e3], size=(n, 2), p=[0.9, 0.1])
    bad = rng.random((n, 2)) < p_cmd
    cmds[bad] = rng.choice(_SPECIALS, size=int(bad.sum()))
    readings = (
        np.column_stack([rng.uniform(0, 90, n), rng.normal(10, 8, n), rng.normal(5, 10, n)]).cumsum(
            axis=0
        )
        / np.arange(1, n + 1)[:, None]
    )  # a wandering, correlated knee
    seq, prev, stream = 0, None, []
    for k in range(n):
        u = rng.random(3)
        if u[0] < p_missing:
            m = None
        elif u[1] < p_frozen and prev is not None:
            m = prev if u[2] < 0.5 else Measurement(seq + 1, *prev.values())
            seq += 0 if m is prev else 1
        else:
            seq += 1
            values = readings[k].copy()
            if u[2] < p_sensor:
                values[rng.integers(3)] = rng.choice(_SPECIALS[:3])
            m = Measurement(seq, seq * DT_S, *map(float, values))
        prev = m if m is not None else prev
        stream.append((float(cmds[k, 0]), float(cmds[k, 1]), m))
    return stream


@settings(max_examples=2000, **CI_SETTINGS)
@given(
    seed=st.integers(0, 2**32 - 1),
    p=st.tuples(*[st.sampled_from([0.0, 0.001, 0.01, 0.1]) for _ in range(4)]),
    watchdog=st.integers(1, 30),
    soft=st.booleans(),
    resets=st.integers(0, 3),
)
def test_invariants_hold_for_random_streams(
    supervisor_type, seed, p, watchdog, soft, resets
) -> None:
    rng = np.random.default_rng(seed)
    soft_limits = SoftLimits.from_points([(0, 4.0, 5.0), (90, 13.0, 20.0)]) if soft else None
    lim = SafetyLimits(soft_limits=soft_limits, watchdog_samples=watchdog)
    sup = supervisor_type(lim, dt_s=DT_S)
    prev = (0.0, 0.0)
    reset_at = set(rng.integers(0, 60, size=resets))
    for k, (medial, lateral, m) in enumerate(_random_stream(rng, 60, p)):
        out = sup.step(medial, lateral, m)
        check_step(prev, out, lim)
        prev = (out.medial_n, out.lateral_n)
        if k in reset_at:
            sup.reset()
    if p == (0.0, 0.0, 0.0, 0.0):
        assert sup.fault is None  # clean streams never trip the supervisor


# --- ILC windup -------------------------------------------------------------------------------


def test_learned_signal_bounds_stop_windup_under_a_persistent_error(supervisor_type) -> None:
    lim = SafetyLimits(f_max_n=60.0)
    bounds = learned_signal_bounds(lim)
    assert bounds == {"ap": (0.0, 60.0), "ie": (-60.0, 60.0)}
    n_t = 50
    ilc_ap = ArimotoILC(n_t, 4.0, bounds=bounds["ap"])  # thesis Sec. 5.6 learning gains
    ilc_ie = ArimotoILC(n_t, 1.0, bounds=bounds["ie"])
    wound_up = ArimotoILC(n_t, 4.0)  # the thesis's unbounded ILC, for comparison
    sup = supervisor_type(lim, dt_s=DT_S)
    prev = (0.0, 0.0)
    k = 0
    for _ in range(40 * n_t):  # the error never goes away (the brace cannot reach the reference)
        u_ap, u_ie = ilc_ap.step(3.0), ilc_ie.step(-2.0)
        wound_up.step(3.0)
        out = sup.step(u_ap + u_ie / 2, u_ap - u_ie / 2, fresh(k))  # Eq. 4.4-4.5
        check_step(prev, out, lim)
        prev = (out.medial_n, out.lateral_n)
        k += 1
    assert np.all(ilc_ap.learned_signal == 60.0) and np.all(ilc_ie.learned_signal == -60.0)
    assert np.all(wound_up.learned_signal > 400.0)  # 40 iterations * 4 N/mm * 3 mm
    assert prev[0] <= 60.0 and prev[1] <= 60.0
    for _ in range(n_t + 1):  # the error reverses for one iteration
        ilc_ap.step(-3.0)
        wound_up.step(-3.0)
    assert np.all(ilc_ap.learned_signal < 60.0)  # leaves saturation at once: no windup
    assert np.all(wound_up.learned_signal > 60.0)  # still wound up far past the actuators


# --- soft limits in closed loop ---------------------------------------------------------------

K_AP_N_PER_MM = 9.3  # ACL-deficient AP stiffness at 90 deg: (99.764 N) / (23.5 - 12.8 mm), App. G.1
X0_MM = 12.8  # zero-load AP displacement at 90 deg (App. G.1)


def _braced_knee_ap_mm(f_ext_n: float, medial_n: float, lateral_n: float) -> float:
    """Analytic linear knee: x = x0 + (F_ext - F_brace)/k, both PAMs pull posteriorly."""
    return X0_MM + (f_ext_n - (medial_n + lateral_n)) / K_AP_N_PER_MM


def _closed_loop(sup: SafetySupervisor, loads_n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    x = X0_MM
    xs, forces = [], []
    prev = (0.0, 0.0)
    for k, f_ext in enumerate(loads_n):
        out = sup.step(0.0, 0.0, Measurement(k, k * DT_S, 90.0, x, 0.0))
        check_step(prev, out, sup.limits)
        prev = (out.medial_n, out.lateral_n)
        x = _braced_knee_ap_mm(f_ext, out.medial_n, out.lateral_n)
        xs.append(x)
        forces.append(out.medial_n + out.lateral_n)
    return np.array(xs), np.array(forces)


def _equilibrium_excess_mm(load_n: float, limit_mm: float, soft: SoftLimits) -> float:
    """Analytic braced equilibrium past the limit: k (limit + d - x0) + 2 R(d) = load."""

    def residual(d: float) -> float:
        r = restraint_force_n(d, gain_n=soft.ap_gain_n, length=soft.ap_length_mm, cap_n=80.0)
        return K_AP_N_PER_MM * (limit_mm + d - X0_MM) + 2.0 * r - load_n

    return float(brentq(residual, 0.0, 20.0))


def test_soft_limit_holds_ap_near_the_clinician_limit_under_anterior_load(supervisor_type) -> None:
    soft = SoftLimits.from_points([(0, 6.0, None), (90, 13.0, None)])  # Sec. 2.4.2 example
    lim = SafetyLimits(soft_limits=soft, watchdog_identical_values=False)
    sup = supervisor_type(lim, dt_s=DT_S)
    ramp = np.linspace(0.0, 100.0, 1000)  # anterior load ramped up over 1 s, then held
    loads = np.concatenate([ramp, np.full(1000, 100.0)])
    xs, forces = _closed_loop(sup, loads)
    assert _braced_knee_ap_mm(100.0, 0.0, 0.0) > 23.0  # unbraced
    d = _equilibrium_excess_mm(100.0, 13.0, soft)
    assert 2.0 < d < 3.0  # within 3 length scales of the limit
    assert_close(xs[1500:], 13.0 + d, atol=1e-4)  # settles, no chatter
    assert np.max(xs) < 13.0 + d + 0.05  # the 20 ms lag overshoots by < 0.05 mm
    assert np.all(forces < 2 * 80.0)  # headroom left: the restraint did the holding
    # continuity: the brace force changes smoothly, well inside the slew allowance
    assert np.max(np.abs(np.diff(forces))) < 0.25 * 2 * lim.rise_rate_n_per_s * DT_S
    assert sup.fault is None
    kinds = [e["kind"] for e in sup.fault_log()]
    assert "soft_limit_ap" in kinds


def test_unlagged_soft_limit_chatter_is_bounded_by_the_slew_limit(supervisor_type) -> None:
    soft = SoftLimits.from_points([(90, 13.0, None)], restraint_time_constant_s=0.0)
    lim = SafetyLimits(soft_limits=soft, watchdog_identical_values=False)
    xs, forces = _closed_loop(supervisor_type(lim, dt_s=DT_S), np.full(2000, 100.0))
    d = _equilibrium_excess_mm(100.0, 13.0, soft)
    slew_n = lim.rise_rate_n_per_s * DT_S
    assert np.ptp(forces[1000:]) <= 2 * slew_n + EPS_N
    assert np.all(np.abs(xs[1000:] - (13.0 + d)) <= 2 * slew_n / K_AP_N_PER_MM + 1e-6)


def test_soft_limit_holds_the_thesis_plant_near_13_mm_at_90_deg(supervisor_type) -> None:
    """The Sec. 2.4.2 example on the fitted cadaver knee with the calibrated brace."""
    plant = ReferencePlant(*default_plant())  # the per-sample solve of the braced knee
    soft = SoftLimits.from_points([(90, 13.0, None)])
    lim = SafetyLimits(soft_limits=soft, watchdog_identical_values=False)
    sup = supervisor_type(lim, dt_s=DT_S)
    loads = np.concatenate([np.linspace(0.0, 100.0, 1000), np.full(1000, 100.0)])
    pose = plant.step_braced(90.0, 0.0, 0.0, 0.0, 0.0)
    prev = (0.0, 0.0)
    xs, forces = [], []
    for k, f_ext in enumerate(loads):
        out = sup.step(0.0, 0.0, Measurement(k, k * DT_S, 90.0, *pose))
        check_step(prev, out, lim)
        prev = (out.medial_n, out.lateral_n)
        pose = plant.step_braced(90.0, f_ext, 0.0, *prev, start=pose)
        xs.append(pose[0])
        forces.append(prev)
    x = np.array(xs)
    unbraced_mm = plant.step_braced(90.0, 100.0, 0.0, 0.0, 0.0)[0]
    assert unbraced_mm > 23.0
    assert np.max(x) < 13.0 + 3.0  # within 3 length scales of the limit
    assert np.ptp(x[-500:]) < 1e-6  # settled, no chatter
    f_each = forces[-1][0]
    assert f_each == forces[-1][1] and 0.0 < f_each < 80.0  # AP restraint: equal pulls, headroom
    # steady state is the fixed point: restraint of the excess, and the plant under that force
    r = restraint_force_n(x[-1] - 13.0, gain_n=soft.ap_gain_n, length=soft.ap_length_mm, cap_n=80)
    assert_close(f_each, r, atol=1e-6)
    assert_close(x[-1], plant.step_braced(90.0, 100.0, 0.0, r, r)[0], atol=1e-6)
    steps = np.abs(np.diff(np.array(forces)[:, 0]))
    assert np.max(steps) < 0.25 * lim.rise_rate_n_per_s * DT_S  # smooth, no jump


def test_soft_limit_gives_way_when_the_actuators_saturate(supervisor_type) -> None:
    soft = SoftLimits.from_points([(90, 13.0, None)])
    lim = SafetyLimits(soft_limits=soft, f_max_n=20.0, watchdog_identical_values=False)
    sup = supervisor_type(lim, dt_s=DT_S)
    xs, forces = _closed_loop(sup, np.full(1500, 100.0))
    assert_close(forces[-500:], 40.0)  # both PAMs at f_max: no headroom left
    assert_close(xs[-1], _braced_knee_ap_mm(100.0, 20.0, 20.0))


def test_ie_soft_limit_pulls_laterally_and_relieves_medially(supervisor_type) -> None:
    soft = SoftLimits.from_points([(90, None, 10.0)])
    sup = supervisor_type(SafetyLimits(soft_limits=soft), dt_s=DT_S)
    out = None
    for k in range(500):
        out = sup.step(30.0, 30.0, Measurement(k, k * DT_S, 90.0, 2.0, 12.0 + 1e-9 * (k % 2)))
    assert out is not None
    r = restraint_force_n(2.0, gain_n=5.0, length=1.0, cap_n=160.0)
    assert_close(out.medial_n, 30.0 - r / 2, atol=1e-6)
    assert_close(out.lateral_n, 30.0 + r / 2, atol=1e-6)


# --- actuator path ----------------------------------------------------------------------------


@pytest.mark.parametrize("raw", [10.0, np.array([10.0, 10.0]), (10.0, 10.0), None])
def test_actuators_refuse_raw_forces(raw: object) -> None:
    with pytest.raises(TypeError):
        forces_from_supervised(raw)
    path = ActuatorPath(SafetySupervisor(SafetyLimits(), dt_s=DT_S))
    with pytest.raises(UnsupervisedCommandError):
        path.accept(raw)


def test_supervised_command_cannot_be_forged() -> None:
    with pytest.raises(TypeError):
        SupervisedCommand(1e3, 1e3, None, (), 0, 0, object())


def test_actuator_path_forwards_only_fresh_commands_of_its_supervisor() -> None:
    received: list[tuple[float, float]] = []
    sup = SafetySupervisor(SafetyLimits(), dt_s=DT_S)
    path = ActuatorPath(sup, sink=lambda m, lat: received.append((m, lat)))
    for k in range(10):
        path.send(1e4, 3.0, fresh(k))
    assert path.commands_sent == 10 and len(received) == 10
    assert all(0.0 <= m <= 80.0 and 0.0 <= lat <= 80.0 for m, lat in received)
    old = sup.step(1.0, 1.0, fresh(10))
    sup.step(1.0, 1.0, fresh(11))
    with pytest.raises(UnsupervisedCommandError, match="stale"):
        path.accept(old)  # replay of an older command
    other = SafetySupervisor(SafetyLimits(), dt_s=DT_S).step(1.0, 1.0, fresh(0))
    with pytest.raises(UnsupervisedCommandError, match="different supervisor"):
        path.accept(other)


def test_status_and_log_are_json_safe_after_faults(supervisor_type) -> None:
    sup = supervisor_type(SafetyLimits(), dt_s=DT_S, log_size=4)
    sup.step(math.nan, math.inf, Measurement(0, 0.0, math.nan, math.inf, -math.inf))
    with pytest.raises(ValueError):
        sup.update_limits({"f_max_n": math.nan})
    for _ in range(1, 60):
        sup.step(1.0, 1.0, None)
    assert sup.status()["fault"]["kind"] == "non_finite_command"  # type: ignore[index]
    sup.step(0.0, 0.0, fresh(60))
    assert sup.reset()
    for k in range(61, 261):  # a chattering command: many limit events
        sup.step(0.0 if k % 2 else 1e3, 0.0, fresh(k))
    log = sup.fault_log()
    assert len(log) == 8  # bounded: 4 faults/info + 4 limit events
    assert sum(e["severity"] == "fault" for e in log) == 2  # not pushed out by limit events
    text = json.dumps({"status": sup.status(), "log": log}, allow_nan=False)
    assert "non_finite" in text
    kinds = [(str(e["kind"]), e["severity"]) for e in log]
    kept = [k for k, sev in kinds if sev != "limit" and not k.endswith("_end")]
    assert kept == ["non_finite_measurement", "settings_rejected", "non_finite_settings", "reset"]


def test_event_kinds_are_one_closed_set() -> None:
    from typing import get_args

    from kneebrace.safety import LIMIT_END, LIMIT_KINDS, EventKind, FaultKind, InfoKind

    assert set(LIMIT_END) == set(LIMIT_KINDS)
    assert set(LIMIT_END.values()) <= set(get_args(InfoKind))
    kinds = [k for part in get_args(EventKind) for k in get_args(part)]
    assert len(kinds) == len(set(kinds)) == 22
    assert set(get_args(FaultKind)) <= set(kinds)
