"""PAM actuators: limits, slew, Daerden-Lefeber pressure, reachability (kneebrace.actuators)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from kneebrace.actuators import (
    PamActuators,
    PamLimits,
    PamModel,
    SlewLimiter,
    apply_slew_limits,
    contraction_ratio,
    daerden_lefeber_force_n,
    pam_output,
    pressure_for_force_kpa,
)
from kneebrace.conventions import PAM_MAX_FORCE_N
from kneebrace.geometry import pam_lengths_mm
from tests.utils import assert_close

rates = st.floats(0.25, 16.0)
commands = st.lists(st.floats(-50.0, 150.0), min_size=1, max_size=60)


# --- limits and slew ----------------------------------------------------------------------------


def test_limits_defaults_and_conversion() -> None:
    limits = PamLimits()
    assert limits.f_max_n == PAM_MAX_FORCE_N == 80.0
    assert limits.is_ideal
    assert math.isinf(limits.rise_rate_n_per_s) and math.isinf(limits.fall_rate_n_per_s)
    # Sec. 5.5: 2 N_max/s = full force and back in 1 s, i.e. 160 N/s each way
    slewed = PamLimits(rise_rate_n_per_s=160.0, fall_rate_n_per_s=40.0)
    assert slewed.rise_rate_n_per_s == 160.0
    assert slewed.fall_rate_n_per_s == 40.0
    assert not slewed.is_ideal


@pytest.mark.parametrize(
    "kwargs",
    [
        {"f_max_n": 0.0},
        {"f_max_n": float("nan")},
        {"rise_rate_n_per_s": 0.0},
        {"fall_rate_n_per_s": -1.0},
        {"rise_rate_n_per_s": float("nan")},
    ],
)
def test_limits_reject_bad_values(kwargs: dict[str, float]) -> None:
    with pytest.raises(ValueError):
        PamLimits(**kwargs)


def test_ideal_actuator_passes_commands_through_clipped() -> None:
    limits = PamLimits()
    profile = np.array([[-5.0, 10.0], [40.0, 95.0], [80.0, 0.0], [12.5, 79.9]])
    assert_close(apply_slew_limits(profile, 0.01, limits), np.clip(profile, 0, 80))
    limiter = SlewLimiter(limits)
    for row in profile:
        assert_close(limiter.step(row, 0.01), np.clip(row, 0, 80))


@pytest.mark.parametrize("rate_nmax_per_s", [1.0, 2.0, 4.0, 8.0])
def test_step_response_reaches_f_max_in_f_max_over_rate(rate_nmax_per_s: float) -> None:
    dt = 1e-3
    limits = PamLimits(
        rise_rate_n_per_s=80.0 * rate_nmax_per_s, fall_rate_n_per_s=80.0 * rate_nmax_per_s
    )
    rise_time_s = limits.f_max_n / limits.rise_rate_n_per_s  # 1 / rate in N_max/s
    n = round(rise_time_s / dt)
    delivered = apply_slew_limits(np.full((2 * n, 2), 200.0), dt, limits)
    assert np.all(delivered[: n - 1] < limits.f_max_n)
    assert np.all(delivered[n - 1 :] == limits.f_max_n)
    assert_close(delivered[:, 0], np.minimum(np.arange(1, 2 * n + 1) * 80.0 / n, 80.0), atol=1e-9)
    # and back down to 0 N in the same time (Sec. 5.5: "and back")
    down = apply_slew_limits(np.zeros((2 * n, 2)), dt, limits, initial_n=80.0)
    assert np.all(down[: n - 1] > 0) and np.all(down[n - 1 :] == 0.0)


def test_asymmetric_rates() -> None:
    limits = PamLimits(rise_rate_n_per_s=320.0, fall_rate_n_per_s=80.0)
    limiter = SlewLimiter(limits, initial_n=(0.0, 80.0))
    out = limiter.step((80.0, 0.0), 0.1)
    assert_close(out, [32.0, 72.0])
    assert_close(limiter.delivered_n, [32.0, 72.0])


@settings(max_examples=60, deadline=None)
@given(
    profile=commands,
    rise=rates,
    fall=rates,
    dt=st.floats(1e-3, 0.05),
    initial=st.floats(0.0, 80.0),
)
def test_slew_never_exceeds_rates_and_matches_stepwise_limiter(
    profile: list[float], rise: float, fall: float, dt: float, initial: float
) -> None:
    limits = PamLimits(rise_rate_n_per_s=80.0 * rise, fall_rate_n_per_s=80.0 * fall)
    commands_n = np.column_stack([profile, profile[::-1]])
    delivered = apply_slew_limits(commands_n, dt, limits, initial_n=initial)
    assert delivered.shape == commands_n.shape
    assert np.all(delivered >= 0) and np.all(delivered <= limits.f_max_n)
    steps = np.diff(delivered, axis=0, prepend=np.full((1, 2), initial))
    tolerance = 1e-9 * limits.f_max_n + 1e-12
    assert np.all(steps <= limits.rise_rate_n_per_s * dt + tolerance)
    assert np.all(steps >= -limits.fall_rate_n_per_s * dt - tolerance)
    limiter = SlewLimiter(limits, initial_n=(initial, initial))
    stepwise = np.array([limiter.step(row, dt) for row in commands_n])
    assert_close(delivered, stepwise, atol=1e-12)
    # a constant reachable command is eventually delivered exactly
    settle = apply_slew_limits(np.full(int(2 / (min(rise, fall) * dt)) + 2, 33.0), dt, limits)
    assert settle[-1] == 33.0


def test_slew_rejects_non_finite_and_bad_dt() -> None:
    limits = PamLimits(rise_rate_n_per_s=160.0, fall_rate_n_per_s=160.0)
    limiter = SlewLimiter(limits)
    with pytest.raises(ValueError, match="non-finite"):
        limiter.step((np.nan, 10.0), 0.01)
    with pytest.raises(ValueError, match="non-finite"):
        apply_slew_limits([1.0, np.inf], 0.01, limits)
    with pytest.raises(ValueError, match="non-finite"):
        apply_slew_limits([1.0, np.nan], 0.01, PamLimits())  # the ideal path checks too
    with pytest.raises(ValueError, match="dt_s"):
        limiter.step((1.0, 1.0), 0.0)
    with pytest.raises(ValueError, match="shape"):
        limiter.step((1.0, 1.0, 1.0), 0.01)
    with pytest.raises(ValueError, match="initial_n"):
        SlewLimiter(limits, initial_n=(90.0, 0.0))
    assert_close(limiter.delivered_n, [0.0, 0.0])  # a rejected step leaves the state alone


# --- Daerden-Lefeber ----------------------------------------------------------------------------


def test_force_matches_hand_computed_eq_2_2() -> None:
    # D0 = 10 mm, theta0 = 25 deg, p = 300 kPa, l = 140 mm of l0 = 158 mm:
    # eps = 18/158 = 0.1139241; 3 / tan^2(25 deg) = 3 / 0.2174419 = 13.796730;
    # 1 / sin^2(25 deg) = 1 / 0.1786062 = 5.598910; (1 - eps)^2 = 0.7851306;
    # bracket = 13.796730 * 0.7851306 - 5.598910 = 5.233325;
    # F = pi (0.01 m)^2 / 4 * 300e3 Pa * bracket = 23.561945 N * 5.233325 = 123.3073 N
    model = PamModel(rest_length_mm=158.0, rest_diameter_mm=10.0, braid_angle_deg=25.0)
    eps = contraction_ratio(140.0, model)
    assert_close(eps, 18.0 / 158.0)
    assert_close(daerden_lefeber_force_n(300.0, eps, model), 123.3073, rtol=1e-6)
    # at rest (eps = 0): bracket = 13.796730 - 5.598910 = 8.197820 -> 193.1566 N
    assert_close(daerden_lefeber_force_n(300.0, 0.0, model), 193.1566, rtol=1e-6)
    # zero force at eps_max = 1 - 1 / (sqrt(3) cos 25 deg) = 0.362964
    assert_close(model.max_contraction, 0.3629645, rtol=1e-6)
    assert_close(daerden_lefeber_force_n(300.0, model.max_contraction, model), 0.0, atol=1e-9)


@settings(max_examples=60, deadline=None)
@given(force=st.floats(0.0, 200.0), eps=st.floats(-0.1, 0.36), angle=st.floats(15.0, 35.0))
def test_pressure_inverts_eq_2_2(force: float, eps: float, angle: float) -> None:
    model = PamModel(braid_angle_deg=angle)
    if eps >= model.max_contraction:
        return
    pressure = pressure_for_force_kpa(force, eps, model)
    assert_close(daerden_lefeber_force_n(pressure, eps, model), force, atol=1e-9, rtol=1e-9)


def test_pressure_is_infinite_beyond_max_contraction() -> None:
    model = PamModel()
    assert math.isinf(float(pressure_for_force_kpa(10.0, 0.37, model)))
    assert float(pressure_for_force_kpa(0.0, 0.37, model)) == 0.0


def test_pam_output_reachable_and_unreachable() -> None:
    model = PamModel(rest_length_mm=158.0, rest_diameter_mm=10.0)
    lengths = np.array([150.0, 125.0, 112.0, 95.0, 170.0])
    out = pam_output(80.0, lengths, model)
    eps = contraction_ratio(lengths, model)
    assert_close(out.contraction, eps)
    capacity = daerden_lefeber_force_n(model.max_pressure_kpa, np.maximum(eps, 0.0), model)
    # 150, 125 mm: 80 N within 500 kPa; stretched 170 mm is evaluated at rest length
    assert out.reachable.tolist() == [True, True, False, False, True]
    assert_close(out.force_n[[0, 1, 4]], 80.0)
    assert_close(out.pressure_kpa[[0, 1]], pressure_for_force_kpa(80.0, eps[[0, 1]], model))
    assert_close(out.pressure_kpa[4], pressure_for_force_kpa(80.0, 0.0, model))
    # 112 mm: pressure-limited -> deliver the maximum at max pressure, flagged
    assert_close(out.force_n[2], capacity[2])
    assert 0 < out.force_n[2] < 80.0
    assert_close(out.pressure_kpa[2], model.max_pressure_kpa)
    # 95 mm: beyond max contraction -> nothing can be delivered, flagged
    assert eps[3] > model.max_contraction
    assert out.force_n[3] == 0.0 and out.pressure_kpa[3] == 0.0
    # a zero command is always reachable at zero pressure
    zero = pam_output(0.0, lengths, model)
    assert zero.reachable.all() and np.all(zero.pressure_kpa == 0.0)


@settings(max_examples=60, deadline=None)
@given(command=st.floats(0.0, 200.0), length=st.floats(60.0, 200.0))
def test_pam_output_never_exceeds_command_or_pressure(command: float, length: float) -> None:
    model = PamModel()
    out = pam_output(command, length, model)
    assert 0 <= out.force_n <= command
    assert 0 <= out.pressure_kpa <= model.max_pressure_kpa
    assert bool(out.reachable) == bool(out.force_n == command)
    if out.force_n > 0:
        eps = max(float(out.contraction), 0.0)
        assert_close(daerden_lefeber_force_n(out.pressure_kpa, eps, model), out.force_n, rtol=1e-9)


def test_default_pam_reaches_f_max_over_the_working_range() -> None:
    # The working range of the calibrated brace: 0-90 deg flexion with the AP and IE excursions
    # of the Chapter-5 runs (AP -14..+11 mm, IE -11..+19 deg). 80 N must be reachable at all.
    from kneebrace.calibration import default_brace_geometry

    geometry = default_brace_geometry()
    flexion, ap, ie = np.meshgrid(
        np.linspace(0.0, 90.0, 19), [-14.0, 0.0, 11.0], [-11.0, 0.0, 19.0], indexing="ij"
    )
    for length in pam_lengths_mm(geometry, flexion.ravel(), ap.ravel(), ie.ravel()):
        out = pam_output(PAM_MAX_FORCE_N, length)
        assert out.reachable.all()
        assert_close(out.force_n, PAM_MAX_FORCE_N)
        assert out.pressure_kpa.max() <= PamModel().max_pressure_kpa
        assert out.contraction.max() < PamModel().max_contraction


def test_pam_output_rejects_bad_input() -> None:
    with pytest.raises(ValueError, match="non-finite"):
        pam_output(np.nan, 140.0)
    with pytest.raises(ValueError, match="non-finite"):
        pam_output(10.0, np.inf)
    with pytest.raises(ValueError, match="only pull"):
        pam_output(-1.0, 140.0)
    with pytest.raises(ValueError, match="length"):
        pam_output(1.0, 0.0)
    with pytest.raises(ValueError):
        PamModel(braid_angle_deg=60.0)


def test_actuators_combine_slew_and_pressure() -> None:
    limits = PamLimits(rise_rate_n_per_s=160.0, fall_rate_n_per_s=160.0)
    # A 158 mm, 10 mm muscle: 80 N reachable at 140 mm, pressure-limited at 112 mm.
    actuators = PamActuators(limits, PamModel(rest_length_mm=158.0, rest_diameter_mm=10.0))
    first = actuators.step((80.0, 80.0), (140.0, 112.0), 0.1)
    assert_close(first.force_n, [16.0, 16.0])  # slew-limited, both reachable
    assert first.reachable.all()
    for _ in range(10):
        out = actuators.step((80.0, 80.0), (140.0, 112.0), 0.1)
    assert_close(out.force_n[0], 80.0)
    assert not out.reachable[1] and out.force_n[1] < 80.0  # pressure-limited at 112 mm
    # the slew state follows the delivered (pressure-limited) force
    released = actuators.step((80.0, 80.0), (140.0, 140.0), 0.1)
    assert_close(released.force_n[1], out.force_n[1] + 16.0)


@settings(max_examples=60, deadline=None)
@given(
    commands_n=st.tuples(st.floats(0.0, 80.0), st.floats(0.0, 80.0)),
    lengths_mm=st.tuples(st.floats(80.0, 200.0), st.floats(80.0, 200.0)),
)
def test_actuator_step_agrees_with_vectorized_pam_output(
    commands_n: tuple[float, float], lengths_mm: tuple[float, float]
) -> None:
    # PamActuators.step takes a plain-Python path per channel; pam_output is vectorized
    out = PamActuators().step(commands_n, lengths_mm, 0.01)
    expected = pam_output(np.array(commands_n), np.array(lengths_mm))
    assert_close(out.force_n, expected.force_n, rtol=1e-12, atol=1e-12)
    assert_close(out.pressure_kpa, expected.pressure_kpa, rtol=1e-12, atol=1e-12)
    assert_close(out.contraction, expected.contraction, rtol=1e-12, atol=1e-15)
    assert out.reachable.tolist() == expected.reachable.tolist()


def test_actuator_step_rejects_bad_input() -> None:
    actuators = PamActuators()
    with pytest.raises(ValueError, match="finite"):
        actuators.step((10.0, 10.0), (140.0, np.nan), 0.01)
    with pytest.raises(ValueError, match="shape"):
        actuators.step((10.0, 10.0), (140.0,), 0.01)
    with pytest.raises(ValueError, match="non-finite"):
        actuators.step((np.inf, 10.0), (140.0, 140.0), 0.01)
    with pytest.raises(ValueError, match="length"):
        actuators.step((10.0, 10.0), (140.0, 0.0), 0.01)
    # rejected calls leave the slew state untouched
    limits = PamLimits(rise_rate_n_per_s=80.0, fall_rate_n_per_s=80.0)
    slewed = PamActuators(limits)
    with pytest.raises(ValueError):
        slewed.step((80.0, 80.0), (140.0, np.nan), 0.1)
    assert_close(slewed.step((80.0, 80.0), (140.0, 140.0), 0.1).force_n, [8.0, 8.0])
