"""Tests for the actuator saturation handler (thesis Sec. 4.5.1, Eq. 4.4-4.5, Appendix E)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from kneebrace.control import actuator_saturation_handler, split_components
from kneebrace.control.saturation import ERROR_STATE, _state_machine, _state_machine_scalar
from tests.utils import assert_close


def reference_state_machine(
    Min: float, Lin: float, r: float, minForcePAM: float = 0.0, maxForcePAM: float = 80.0
) -> tuple[float, float, int]:
    """Appendix E ``StateMachineForceRegulator``, transcribed line by line (scalar)."""
    avgForce = (Min + Lin) / 2
    diffForce = abs(Min - Lin)
    if Min >= minForcePAM and Min <= maxForcePAM and Lin >= minForcePAM and Lin <= maxForcePAM:
        Mout = Min
        Lout = Lin
        state = 0
    elif Min > maxForcePAM and Lin <= maxForcePAM and Lin >= minForcePAM:
        Mout = maxForcePAM
        Lout = (1.0 - r) * (Mout - diffForce) + r * (avgForce - abs(Mout - avgForce))
        Lout = min(maxForcePAM, max(minForcePAM, Lout))
        state = 1
    elif Min < minForcePAM and Lin >= minForcePAM and Lin <= maxForcePAM:
        Mout = minForcePAM
        Lout = (1.0 - r) * (Mout + diffForce) + r * (avgForce + abs(Mout - avgForce))
        Lout = min(maxForcePAM, max(minForcePAM, Lout))
        state = 2
    elif Min > maxForcePAM and Lin < minForcePAM:
        if abs(Min - maxForcePAM) >= abs(Lin - minForcePAM):
            Mout = maxForcePAM
            Lout = (1.0 - r) * (Mout - diffForce) + r * (avgForce - abs(Mout - avgForce))
            Lout = min(maxForcePAM, max(minForcePAM, Lout))
            state = 3
        else:
            Lout = minForcePAM
            Mout = (1.0 - r) * (Lout + diffForce) + r * (avgForce + abs(Lout - avgForce))
            Mout = min(maxForcePAM, max(minForcePAM, Mout))
            state = 4
    elif Lin > maxForcePAM and Min <= maxForcePAM and Min >= minForcePAM:
        Lout = maxForcePAM
        Mout = (1.0 - r) * (Lout - diffForce) + r * (avgForce - abs(Lout - avgForce))
        Mout = min(maxForcePAM, max(minForcePAM, Mout))
        state = 5
    elif Lin < minForcePAM and Min >= minForcePAM and Min <= maxForcePAM:
        Lout = minForcePAM
        Mout = (1.0 - r) * (Lout + diffForce) + r * (avgForce + abs(Lout - avgForce))
        Mout = min(maxForcePAM, max(minForcePAM, Mout))
        state = 6
    elif Lin > maxForcePAM and Min < minForcePAM:
        if abs(Lin - maxForcePAM) >= abs(Min - minForcePAM):
            Lout = maxForcePAM
            Mout = (1.0 - r) * (Lout - diffForce) + r * (avgForce - abs(Lout - avgForce))
            Mout = min(maxForcePAM, max(minForcePAM, Mout))
            state = 7
        else:
            Mout = minForcePAM
            Lout = (1.0 - r) * (Mout + diffForce) + r * (avgForce + abs(Mout - avgForce))
            Lout = min(maxForcePAM, max(minForcePAM, Lout))
            state = 8
    elif Min > maxForcePAM and Lin > maxForcePAM:
        if Min > Lin:
            Mout = maxForcePAM
            Lout = (1.0 - r) * (Mout - diffForce) + r * (avgForce - abs(Mout - avgForce))
            Lout = min(maxForcePAM, max(minForcePAM, Lout))
            state = 9
        elif Lin > Min:
            Lout = maxForcePAM
            Mout = (1.0 - r) * (Lout - diffForce) + r * (avgForce - abs(Lout - avgForce))
            Mout = min(maxForcePAM, max(minForcePAM, Mout))
            state = 10
        else:
            Mout = maxForcePAM
            Lout = maxForcePAM
            state = 11
    elif Min < minForcePAM and Lin < minForcePAM:
        if Min < Lin:
            Mout = minForcePAM
            Lout = (1.0 - r) * (Mout + diffForce) + r * (avgForce + abs(Mout - avgForce))
            Lout = min(maxForcePAM, max(minForcePAM, Lout))
            state = 12
        elif Lin < Min:
            Lout = minForcePAM
            Mout = (1.0 - r) * (Lout + diffForce) + r * (avgForce + abs(Lout - avgForce))
            Mout = min(maxForcePAM, max(minForcePAM, Mout))
            state = 13
        else:
            Mout = minForcePAM
            Lout = minForcePAM
            state = 14
    else:
        Mout = 0
        Lout = 0
        state = -1
    return float(Mout), float(Lout), state


# (Min, Lin, r) -> (Mout, Lout, state), outputs worked out by hand from the Appendix E formulas
# with f_min = 0, f_max = 80 (avg = (M + L) / 2, diff = |M - L|).
HAND_CASES = [
    # state 0: pass through
    ((30.0, 50.0, 0.5), (30.0, 50.0, 0)),
    ((0.0, 80.0, 1.0), (0.0, 80.0, 0)),  # boundaries are "in range"
    # state 1: M=90, L=30: avg 60, diff 60. r=1: 60-|80-60| = 40; r=0: 80-60 = 20;
    # r=0.5: 0.5*20 + 0.5*40 = 30
    ((90.0, 30.0, 1.0), (80.0, 40.0, 1)),
    ((90.0, 30.0, 0.0), (80.0, 20.0, 1)),
    ((90.0, 30.0, 0.5), (80.0, 30.0, 1)),
    # state 1, average infeasible: M=200, L=60: avg 130 -> 130-50 = 80 (r=1); r=0: 80-140 -> 0
    ((200.0, 60.0, 1.0), (80.0, 80.0, 1)),
    ((200.0, 60.0, 0.0), (80.0, 0.0, 1)),
    # state 2: M=-10, L=30: avg 10, diff 40. r=1: 10+|0-10| = 20; r=0: 0+40 = 40
    ((-10.0, 30.0, 1.0), (0.0, 20.0, 2)),
    ((-10.0, 30.0, 0.0), (0.0, 40.0, 2)),
    # state 3: M=100, L=-10 (|20| >= |10|): avg 45, diff 110. r=1: 45-35 = 10; r=0: 80-110 -> 0
    ((100.0, -10.0, 1.0), (80.0, 10.0, 3)),
    ((100.0, -10.0, 0.0), (80.0, 0.0, 3)),
    # state 3 tie: M=90, L=-10 (10 >= 10): avg 40, diff 100. r=1: 40-40 = 0
    ((90.0, -10.0, 1.0), (80.0, 0.0, 3)),
    # state 4: M=85, L=-30 (5 < 30): avg 27.5, diff 115. r=1: 27.5+27.5 = 55; r=0: 0+115 -> 80
    ((85.0, -30.0, 1.0), (55.0, 0.0, 4)),
    ((85.0, -30.0, 0.0), (80.0, 0.0, 4)),
    # state 5: M=30, L=90: avg 60, diff 60. r=1: 40; r=0: 20
    ((30.0, 90.0, 1.0), (40.0, 80.0, 5)),
    ((30.0, 90.0, 0.0), (20.0, 80.0, 5)),
    # state 6: M=30, L=-10: avg 10, diff 40. r=1: 20; r=0: 40
    ((30.0, -10.0, 1.0), (20.0, 0.0, 6)),
    ((30.0, -10.0, 0.0), (40.0, 0.0, 6)),
    # state 7: L=100, M=-10: avg 45, diff 110. r=1: M = 45-35 = 10; r=0: 80-110 -> 0
    ((-10.0, 100.0, 1.0), (10.0, 80.0, 7)),
    ((-10.0, 100.0, 0.0), (0.0, 80.0, 7)),
    # state 8: L=85, M=-30 (5 < 30): avg 27.5, diff 115. r=1: L = 55; r=0: 0+115 -> 80
    ((-30.0, 85.0, 1.0), (0.0, 55.0, 8)),
    ((-30.0, 85.0, 0.0), (0.0, 80.0, 8)),
    # state 9: M=100, L=90: avg 95, diff 10. r=1: 95-15 = 80; r=0: 80-10 = 70
    ((100.0, 90.0, 1.0), (80.0, 80.0, 9)),
    ((100.0, 90.0, 0.0), (80.0, 70.0, 9)),
    # state 10: M=90, L=100: r=0: M = 70
    ((90.0, 100.0, 0.0), (70.0, 80.0, 10)),
    ((90.0, 100.0, 1.0), (80.0, 80.0, 10)),
    # state 11: M=L=95
    ((95.0, 95.0, 0.3), (80.0, 80.0, 11)),
    # state 12: M=-20, L=-5: avg -12.5, diff 15. r=0: L = 15; r=1: -12.5+12.5 = 0
    ((-20.0, -5.0, 0.0), (0.0, 15.0, 12)),
    ((-20.0, -5.0, 1.0), (0.0, 0.0, 12)),
    # state 13: M=-5, L=-20: r=0: M = 15
    ((-5.0, -20.0, 0.0), (15.0, 0.0, 13)),
    # state 14: M=L=-7
    ((-7.0, -7.0, 0.7), (0.0, 0.0, 14)),
]


@pytest.mark.parametrize(("inputs", "expected"), HAND_CASES)
def test_every_state_by_hand(
    inputs: tuple[float, float, float], expected: tuple[float, float, int]
) -> None:
    m, lat, state = actuator_saturation_handler(*inputs)
    assert state == expected[2]
    assert_close([m, lat], expected[:2], atol=1e-12)
    assert reference_state_machine(*inputs) == pytest.approx(expected, abs=1e-12)


def test_hand_cases_cover_all_regular_states() -> None:
    assert {expected[2] for _, expected in HAND_CASES} == set(range(15))


def test_scalar_in_scalar_out_and_array_in_array_out() -> None:
    m, lat, state = actuator_saturation_handler(90.0, 30.0, 1.0)
    assert type(m) is float and type(lat) is float and type(state) is int
    inputs = np.array([case[0] for case in HAND_CASES])
    m_arr, l_arr, s_arr = actuator_saturation_handler(inputs[:, 0], inputs[:, 1], inputs[:, 2])
    assert isinstance(m_arr, np.ndarray) and s_arr.dtype == np.int8
    assert_close(m_arr, [case[1][0] for case in HAND_CASES], atol=1e-12)
    assert_close(l_arr, [case[1][1] for case in HAND_CASES], atol=1e-12)
    np.testing.assert_array_equal(s_arr, [case[1][2] for case in HAND_CASES])


def test_r_broadcasts_against_forces() -> None:
    r = np.array([[0.0], [0.5], [1.0]])
    m, lat, state = actuator_saturation_handler(np.array([90.0, 30.0]), 30.0, r)
    assert isinstance(m, np.ndarray) and m.shape == (3, 2)
    assert_close(lat[:, 0], [20.0, 30.0, 40.0])
    assert_close(lat[:, 1], [30.0, 30.0, 30.0])
    np.testing.assert_array_equal(state, [[1, 0]] * 3)


def test_custom_range() -> None:
    # f_min 10, f_max 50: M=60, L=20 (state 1), avg 40, diff 40: r=1 -> 40-10 = 30; r=0 -> 10
    assert actuator_saturation_handler(60.0, 20.0, 1.0, 10.0, 50.0) == (50.0, 30.0, 1)
    assert actuator_saturation_handler(60.0, 20.0, 0.0, 10.0, 50.0) == (50.0, 10.0, 1)


@pytest.mark.parametrize(
    ("m", "lat", "r", "f_min", "f_max"),
    [
        (math.nan, 10.0, 1.0, 0.0, 80.0),
        (10.0, math.inf, 1.0, 0.0, 80.0),
        (np.array([1.0, -math.inf]), 10.0, 1.0, 0.0, 80.0),
        (10.0, 10.0, math.nan, 0.0, 80.0),
        (10.0, 10.0, -0.01, 0.0, 80.0),
        (10.0, 10.0, np.array([0.5, 1.5]), 0.0, 80.0),
        (10.0, 10.0, 1.0, 80.0, 80.0),
        (10.0, 10.0, 1.0, 90.0, 80.0),
        (10.0, 10.0, 1.0, 0.0, math.inf),
        (10.0, 10.0, 1.0, math.nan, 80.0),
    ],
)
def test_invalid_inputs_raise(
    m: object, lat: object, r: object, f_min: float, f_max: float
) -> None:
    with pytest.raises(ValueError):
        actuator_saturation_handler(m, lat, r, f_min, f_max)  # type: ignore[call-overload]


def test_error_state_only_reached_by_nan() -> None:
    # The raw state machine (no validation) maps NaN to the Appendix E error state (0, 0, -1),
    # as does the line-by-line MATLAB transcription; the public function refuses NaN instead.
    m, lat, state = _state_machine(
        np.array([math.nan, 10.0]), np.array([10.0, math.nan]), np.array(1.0), 0.0, 80.0
    )
    np.testing.assert_array_equal(state, [ERROR_STATE, ERROR_STATE])
    np.testing.assert_array_equal(np.concatenate([m, lat]), 0.0)
    assert reference_state_machine(math.nan, 10.0, 1.0) == (0.0, 0.0, -1)
    assert _state_machine_scalar(10.0, math.nan, 1.0, 0.0, 80.0) == (0.0, 0.0, -1)


# Region representatives around the limits: below, at min, inside, at max, above.
REGION_VALUES = [-1e300, -5.0, -1e-300, 0.0, 1e-300, 40.0, 80.0, 80.0 + 1e-12, 95.0, 1e300]


@pytest.mark.parametrize("m", REGION_VALUES)
@pytest.mark.parametrize("lat", REGION_VALUES)
def test_error_state_unreachable_on_region_grid(m: float, lat: float) -> None:
    m_out, l_out, state = actuator_saturation_handler(m, lat, 0.5)
    assert state != ERROR_STATE
    assert 0.0 <= m_out <= 80.0 and 0.0 <= l_out <= 80.0


finite_floats = st.floats(allow_nan=False, allow_infinity=False)
forces = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False)
weights = st.floats(min_value=0.0, max_value=1.0)


@st.composite
def force_range(draw: st.DrawFn) -> tuple[float, float]:
    f_min = draw(st.floats(min_value=-100.0, max_value=100.0))
    width = draw(st.floats(min_value=1e-3, max_value=200.0))
    return f_min, f_min + width


@settings(max_examples=300, deadline=None)
@given(m=finite_floats, lat=finite_floats, r=weights)
def test_error_state_unreachable_for_any_finite_input(m: float, lat: float, r: float) -> None:
    # Even at overflow-sized magnitudes the outputs stay finite and in range.
    m_out, l_out, state = actuator_saturation_handler(m, lat, r)
    assert state != ERROR_STATE
    assert 0.0 <= m_out <= 80.0 and 0.0 <= l_out <= 80.0
    assert reference_state_machine(m, lat, r)[2] == state


@settings(max_examples=300, deadline=None)
@given(
    m=st.lists(forces, min_size=1, max_size=20),
    data=st.data(),
    r=weights,
    limits=force_range(),
)
def test_vectorized_matches_line_by_line_reference(
    m: list[float], data: st.DataObject, r: float, limits: tuple[float, float]
) -> None:
    lat = data.draw(st.lists(forces, min_size=len(m), max_size=len(m)))
    f_min, f_max = limits
    m_out, l_out, state = actuator_saturation_handler(np.array(m), np.array(lat), r, f_min, f_max)
    expected = [
        reference_state_machine(mi, li, r, f_min, f_max) for mi, li in zip(m, lat, strict=True)
    ]
    np.testing.assert_array_equal(state, [e[2] for e in expected])
    assert_close(m_out, [e[0] for e in expected], atol=1e-6, rtol=1e-12)
    assert_close(l_out, [e[1] for e in expected], atol=1e-6, rtol=1e-12)


@settings(max_examples=300, deadline=None)
@given(m=forces, lat=forces, r=weights, limits=force_range())
def test_outputs_always_within_limits(
    m: float, lat: float, r: float, limits: tuple[float, float]
) -> None:
    f_min, f_max = limits
    m_out, l_out, _ = actuator_saturation_handler(m, lat, r, f_min, f_max)
    assert f_min <= m_out <= f_max and f_min <= l_out <= f_max


@settings(max_examples=200, deadline=None)
@given(
    m=st.floats(min_value=0.0, max_value=80.0),
    lat=st.floats(min_value=0.0, max_value=80.0),
    r=weights,
)
def test_inputs_in_range_pass_unchanged(m: float, lat: float, r: float) -> None:
    assert actuator_saturation_handler(m, lat, r) == (m, lat, 0)


@settings(max_examples=300, deadline=None)
@given(m=forces, lat=forces, limits=force_range())
def test_ap_priority_keeps_feasible_average(
    m: float, lat: float, limits: tuple[float, float]
) -> None:
    # r = 1: whenever the input average lies in the PAM range it is preserved, in every state.
    f_min, f_max = limits
    avg = (m + lat) / 2
    m_out, l_out, state = actuator_saturation_handler(m, lat, 1.0, f_min, f_max)
    if f_min <= avg <= f_max:
        assert (m_out + l_out) / 2 == pytest.approx(avg, abs=1e-6)
    else:  # infeasible average: both PAMs end at the nearest limit
        nearest = f_max if avg > f_max else f_min
        assert (m_out, l_out) == pytest.approx((nearest, nearest), abs=1e-6), state


@settings(max_examples=300, deadline=None)
@given(m=forces, lat=forces, limits=force_range())
def test_ie_priority_keeps_feasible_difference(
    m: float, lat: float, limits: tuple[float, float]
) -> None:
    # r = 0: whenever |M - L| fits in the range the signed difference is preserved, in every
    # state; otherwise the output difference is the largest available, with the same sign.
    f_min, f_max = limits
    diff = m - lat
    m_out, l_out, _ = actuator_saturation_handler(m, lat, 0.0, f_min, f_max)
    if abs(diff) <= f_max - f_min:
        assert m_out - l_out == pytest.approx(diff, abs=1e-6)
    else:
        assert m_out - l_out == pytest.approx(math.copysign(f_max - f_min, diff), abs=1e-6)


def test_split_components_eq_4_4_4_5() -> None:
    f_ap = np.array([0.0, 30.0, 50.0])
    f_ie = np.array([20.0, -20.0, 0.0])
    m, lat = split_components(f_ap, f_ie)
    assert_close(m, [10.0, 20.0, 50.0])
    assert_close(lat, [-10.0, 40.0, 50.0])
    assert_close((m + lat) / 2, f_ap)  # average is the AP component
    assert_close(m - lat, f_ie)  # difference is the IE component


@settings(max_examples=100, deadline=None)
@given(f_ap=forces, f_ie=forces)
def test_split_components_inverts(f_ap: float, f_ie: float) -> None:
    m, lat = split_components(f_ap, f_ie)
    assert float((m + lat) / 2) == pytest.approx(f_ap, abs=1e-6)
    assert float(m - lat) == pytest.approx(f_ie, abs=1e-6)


@settings(max_examples=300, deadline=None)
@given(
    m=st.lists(finite_floats, min_size=1, max_size=10),
    data=st.data(),
    r=st.one_of(st.sampled_from([0.0, 0.5, 1.0]), weights),
    limits=force_range(),
)
def test_scalar_path_equals_vectorized_path(
    m: list[float], data: st.DataObject, r: float, limits: tuple[float, float]
) -> None:
    # Scalar inputs take a plain-Python fast path; it must agree exactly with the array path,
    # also at overflow-sized magnitudes.
    lat = data.draw(st.lists(finite_floats, min_size=len(m), max_size=len(m)))
    f_min, f_max = limits
    m_arr, l_arr, s_arr = actuator_saturation_handler(np.array(m), np.array(lat), r, f_min, f_max)
    for k, (mi, li) in enumerate(zip(m, lat, strict=True)):
        m_s, l_s, s_s = actuator_saturation_handler(mi, li, r, f_min, f_max)
        assert s_s == s_arr[k]
        assert m_s == pytest.approx(m_arr[k], abs=1e-9, rel=1e-12)
        assert l_s == pytest.approx(l_arr[k], abs=1e-9, rel=1e-12)
        assert f_min <= m_s <= f_max and f_min <= l_s <= f_max
