"""Tests for the per-sample Arimoto ILC (thesis Sec. 4.4.2, Eq. 4.3)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from kneebrace.control import ArimotoILC, ap_learning_error_mm, ie_learning_error_deg
from tests.utils import assert_close


class StaticPlant:
    """Static plant ``y = gain * u + offset`` in closed loop with an ILC.

    The output measured at sample ``n`` responds to the force applied since sample ``n - 1``
    (the timing contract of :class:`ArimotoILC`); ``offset`` and ``reference`` are periodic.
    """

    def __init__(self, gain: float, offset: np.ndarray, reference: np.ndarray) -> None:
        self.gain, self.offset, self.reference = gain, offset, reference
        self.n = 0
        self.u_applied = 0.0

    def run(self, ilc: ArimotoILC, n_samples: int) -> np.ndarray:
        """Run ``n_samples`` control samples; return the errors passed to the ILC."""
        period = self.offset.size
        errors = np.empty(n_samples)
        for i in range(n_samples):
            t = self.n % period
            errors[i] = self.reference[t] - (self.gain * self.u_applied + self.offset[t])
            self.u_applied = ilc.step(errors[i])
            self.n += 1
        return errors


def fixed_point(gain: float, offset: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """``u*(t) = (r(t + 1) - d(t + 1)) / b``: stored sample t is judged by the error at t + 1."""
    return np.roll(reference - offset, -1) / gain


PERIOD = 12
PHASE = 2 * np.pi * np.arange(PERIOD) / PERIOD
OFFSET = 4.0 + 2.0 * np.sin(PHASE)  # u* = (r - d) / b never crosses 0
REFERENCE = 1.0 + 0.5 * np.cos(PHASE)


@pytest.mark.parametrize("gamma_b", [0.3, 1.0, 1.5, 1.9, 2.5, 3.0])
def test_static_plant_follows_analytic_iteration(gamma_b: float) -> None:
    # After K full iterations every stored sample has had K updates, so
    # u_K - u* = (1 - gamma b)^K (u_0 - u*) with u_0 = 0, exactly.
    gain = 2.0
    ilc = ArimotoILC(PERIOD, gamma_b / gain)
    u_star = fixed_point(gain, OFFSET, REFERENCE)
    plant = StaticPlant(gain, OFFSET, REFERENCE)
    plant.run(ilc, 1)
    for k in range(1, 9):
        plant.run(ilc, PERIOD)
        expected = u_star * (1.0 - (1.0 - gamma_b) ** k)
        assert_close(ilc.learned_signal, expected, atol=1e-9, rtol=1e-9)


@pytest.mark.parametrize("gamma_b", [0.5, 1.0, 1.5, 1.95])
def test_converges_for_gamma_b_between_0_and_2(gamma_b: float) -> None:
    gain = 0.8
    ilc = ArimotoILC(PERIOD, gamma_b / gain)
    errors = StaticPlant(gain, OFFSET, REFERENCE).run(ilc, PERIOD * 400 + 1)
    assert_close(ilc.learned_signal, fixed_point(gain, OFFSET, REFERENCE), atol=1e-6)
    assert np.max(np.abs(errors[-PERIOD:])) < 1e-5


@pytest.mark.parametrize("gamma_b", [2.2, 3.0])
def test_oscillates_and_diverges_for_gamma_b_above_2(gamma_b: float) -> None:
    gain = 0.8
    ilc = ArimotoILC(PERIOD, gamma_b / gain)
    u_star = fixed_point(gain, OFFSET, REFERENCE)
    plant = StaticPlant(gain, OFFSET, REFERENCE)
    plant.run(ilc, 1)
    deviations = []
    for _ in range(15):
        plant.run(ilc, PERIOD)
        deviations.append(ilc.learned_signal - u_star)
    dev = np.array(deviations)
    # sign flips every iteration (oscillation) while the magnitude grows (divergence)
    assert np.all(np.sign(dev[1:]) == -np.sign(dev[:-1]))
    assert np.all(np.abs(dev[1:]) > np.abs(dev[:-1]))


def test_error_updates_previous_sample_one_sample_shift() -> None:
    ilc = ArimotoILC(5, 2.0)
    assert ilc.step(7.0) == 0.0  # first sample: nothing to credit the error to
    assert_close(ilc.learned_signal, np.zeros(5))
    ilc.step(0.0)
    ilc.step(1.5)  # measured at t = 2: judges the output of t = 1
    assert_close(ilc.learned_signal, [0.0, 3.0, 0.0, 0.0, 0.0])
    ilc.step(0.0)
    ilc.step(0.0)
    assert ilc.phase == 0 and ilc.iteration == 1
    assert ilc.step(-0.5) == 0.0  # e_k(N) updates the last sample u(N - 1)
    assert_close(ilc.learned_signal, [0.0, 3.0, 0.0, 0.0, -1.0])
    assert ilc.step(0.0) == 3.0  # u_{k+1}(1) is played at t = 1 of the next iteration


def test_none_error_plays_back_without_learning() -> None:
    ilc = ArimotoILC(3, 1.0)
    for e in [0.0, 1.0, 2.0, 3.0]:
        ilc.step(e)
    learned = ilc.learned_signal.copy()
    assert_close(learned, [1.0, 2.0, 3.0])
    outputs = [ilc.step(None) for _ in range(6)]
    assert_close(outputs, [2.0, 3.0, 1.0, 2.0, 3.0, 1.0])
    assert_close(ilc.learned_signal, learned)
    ilc.step(10.0)  # after a gap, a fresh error credits the sample played just before
    assert_close(ilc.learned_signal, [11.0, 2.0, 3.0])


def _learn(ilc: ArimotoILC, target: np.ndarray) -> None:
    """With gamma = 1, one pass of errors ``target[n - 1]`` stores ``target`` exactly."""
    ilc.step(0.0)
    for value in target[:-1]:
        ilc.step(float(value))
    ilc.step(float(target[-1]))


def test_period_change_keeps_learned_shape() -> None:
    n_old = 100
    ilc = ArimotoILC(n_old, 1.0)
    shape = np.sin(2 * np.pi * np.arange(n_old) / n_old) + 0.3 * np.cos(
        4 * np.pi * np.arange(n_old) / n_old
    )
    _learn(ilc, shape)
    assert_close(ilc.learned_signal, shape)
    assert ilc.phase == 1 and ilc.iteration == 1
    for n_new in (150, 61):
        ilc.set_period(n_new)
        assert ilc.period_samples == n_new and ilc.learned_signal.size == n_new
        grid = 2 * np.pi * np.arange(n_new) / n_new
        assert_close(ilc.learned_signal, np.sin(grid) + 0.3 * np.cos(2 * grid), atol=3e-3)
    assert ilc.iteration == 1 and ilc.gamma == 1.0


def test_period_change_moves_phase_and_pending_update_to_same_cycle_point() -> None:
    ilc = ArimotoILC(10, 1.0)
    for _ in range(5):
        ilc.step(0.0)  # outputs t = 0..4; t = 4 awaits its error
    ilc.set_period(20)
    assert ilc.phase == 10  # half-way through the cycle, as before
    ilc.step(2.0)
    assert_close(ilc.learned_signal[9], 2.0)  # credited to the sample just before phase 10
    assert np.count_nonzero(ilc.learned_signal) == 1


def test_reset_zeroes_everything() -> None:
    ilc = ArimotoILC(4, 1.0)
    for e in [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]:
        ilc.step(e)
    assert np.any(ilc.learned_signal != 0.0)
    ilc.reset()
    assert_close(ilc.learned_signal, np.zeros(4))
    assert ilc.phase == 0 and ilc.iteration == 0
    assert ilc.step(9.0) == 0.0  # no pending update survives a reset
    assert_close(ilc.learned_signal, np.zeros(4))


def test_gamma_change_applies_to_next_update_only() -> None:
    ilc = ArimotoILC(4, 1.0)
    ilc.step(0.0)
    ilc.step(2.0)  # u(0) = 1 * 2
    ilc.gamma = 3.0
    assert_close(ilc.learned_signal, [2.0, 0.0, 0.0, 0.0])  # nothing rescaled
    ilc.step(2.0)  # u(1) = 3 * 2
    assert_close(ilc.learned_signal, [2.0, 6.0, 0.0, 0.0])


def test_bounds_clamp_learned_signal() -> None:
    ilc = ArimotoILC(3, 10.0, bounds=(0.0, 80.0))
    for e in [0.0, 5.0, -5.0, 100.0]:
        ilc.step(e)
    assert_close(ilc.learned_signal, [50.0, 0.0, 80.0])
    ilc.bounds = (10.0, 40.0)  # tightening clamps what is stored at once
    assert_close(ilc.learned_signal, [40.0, 10.0, 40.0])
    ilc.bounds = None
    ilc.step(100.0)
    assert_close(ilc.learned_signal, [1040.0, 10.0, 40.0])  # unbounded, as in the thesis


@settings(max_examples=60, deadline=None)
@given(
    errors=st.lists(st.floats(min_value=-1e4, max_value=1e4), min_size=1, max_size=60),
    gamma=st.floats(min_value=0.0, max_value=50.0),
    lo=st.floats(min_value=-100.0, max_value=100.0),
    width=st.floats(min_value=1e-3, max_value=100.0),
    period=st.integers(min_value=1, max_value=9),
)
def test_bounded_signal_and_outputs_stay_in_bounds(
    errors: list[float], gamma: float, lo: float, width: float, period: int
) -> None:
    hi = lo + width
    ilc = ArimotoILC(period, gamma, bounds=(lo, hi))
    assert np.all((ilc.learned_signal >= lo) & (ilc.learned_signal <= hi))
    for e in errors:
        assert lo <= ilc.step(e) <= hi
    assert np.all((ilc.learned_signal >= lo) & (ilc.learned_signal <= hi))


def test_initial_signal_and_reset_respect_bounds() -> None:
    ilc = ArimotoILC(3, 1.0, bounds=(10.0, 40.0))
    assert_close(ilc.learned_signal, [10.0, 10.0, 10.0])
    ilc.step(0.0)
    ilc.step(20.0)
    ilc.reset()
    assert_close(ilc.learned_signal, [10.0, 10.0, 10.0])


@settings(max_examples=40, deadline=None)
@given(
    gamma_b=st.floats(min_value=0.05, max_value=1.95),
    gain=st.floats(min_value=0.1, max_value=10.0),
    iterations=st.integers(min_value=1, max_value=6),
)
def test_contraction_factor_is_one_minus_gamma_b(
    gamma_b: float, gain: float, iterations: int
) -> None:
    ilc = ArimotoILC(PERIOD, gamma_b / gain)
    StaticPlant(gain, OFFSET, REFERENCE).run(ilc, PERIOD * iterations + 1)
    u_star = fixed_point(gain, OFFSET, REFERENCE)
    expected = u_star * (1.0 - (1.0 - gamma_b) ** iterations)
    assert_close(ilc.learned_signal, expected, atol=1e-9, rtol=1e-7)


def test_learned_signal_is_read_only() -> None:
    ilc = ArimotoILC(3, 1.0)
    with pytest.raises(ValueError):
        ilc.learned_signal[0] = 1.0


@pytest.mark.parametrize(
    ("period", "gamma", "bounds", "exc"),
    [
        (0, 1.0, None, ValueError),
        (-3, 1.0, None, ValueError),
        (2.5, 1.0, None, TypeError),
        (True, 1.0, None, TypeError),
        (10, -0.1, None, ValueError),
        (10, math.nan, None, ValueError),
        (10, math.inf, None, ValueError),
        (10, 1.0, (5.0, 5.0), ValueError),
        (10, 1.0, (0.0, math.inf), ValueError),
    ],
)
def test_invalid_parameters_raise(
    period: object, gamma: float, bounds: tuple[float, float] | None, exc: type[Exception]
) -> None:
    with pytest.raises(exc):
        ArimotoILC(period, gamma, bounds=bounds)  # type: ignore[arg-type]


def test_non_finite_error_raises_and_leaves_state_unchanged() -> None:
    ilc = ArimotoILC(3, 1.0)
    ilc.step(0.0)
    with pytest.raises(ValueError):
        ilc.step(math.nan)
    assert ilc.phase == 1
    ilc.step(4.0)
    assert_close(ilc.learned_signal, [4.0, 0.0, 0.0])
    with pytest.raises(ValueError):
        ilc.gamma = -1.0
    with pytest.raises(ValueError):
        ilc.set_period(0)


def test_sign_helpers_make_positive_gamma_stabilising() -> None:
    # Toy static knee, thesis signs: a posterior PAM pull F_AP lowers the anterior-positive AP
    # displacement; F_IE > 0 (medial > lateral) raises the internal-positive IE rotation.
    period = 8
    deficient_ap_mm = 6.0 + np.sin(2 * np.pi * np.arange(period) / period)
    reference_ap_mm = 2.0 + 0.5 * np.sin(2 * np.pi * np.arange(period) / period)
    deficient_ie_deg = 12.0 * np.ones(period)
    reference_ie_deg = 8.0 * np.ones(period)
    mm_per_n, deg_per_n = 0.1, 0.2
    ap = ArimotoILC(period, 4.0)
    ie = ArimotoILC(period, 1.0)
    f_ap = f_ie = 0.0
    for n in range(period * 120 + 1):
        t = n % period
        braced_ap = deficient_ap_mm[t] - mm_per_n * f_ap
        braced_ie = deficient_ie_deg[t] + deg_per_n * f_ie
        f_ap = ap.step(ap_learning_error_mm(braced_ap, reference_ap_mm[t]))
        f_ie = ie.step(ie_learning_error_deg(braced_ie, reference_ie_deg[t]))
    assert abs(braced_ap - reference_ap_mm[t]) < 1e-6
    assert abs(braced_ie - reference_ie_deg[t]) < 1e-6
    assert np.all(ap.learned_signal > 0.0)  # more posterior pull
    assert_close(ie.learned_signal, -20.0 * np.ones(period), atol=1e-6)  # external torque


def test_sign_helper_values() -> None:
    assert ap_learning_error_mm(5.0, 3.0) == 2.0
    assert ie_learning_error_deg(12.0, 9.0) == -3.0
