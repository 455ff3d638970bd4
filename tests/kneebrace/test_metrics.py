"""Tests for the motion recovery metric (thesis Sec. 5.1, Eq. 5.1)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from kneebrace.metrics import (
    mean_absolute_error,
    recovery_over_window,
    recovery_pct,
    recovery_per_cycle,
)
from tests.utils import assert_close

T = np.linspace(0.0, 2.0, 201)
INTACT = 2.0 * np.sin(2 * np.pi * T)  # e.g. AP displacement in mm
DEFICIENT = INTACT + 3.0 + np.cos(2 * np.pi * T)  # always 2..4 mm more anterior


def test_perfect_recovery_is_100() -> None:
    assert_close(recovery_pct(INTACT, INTACT, DEFICIENT), 100.0)


def test_no_brace_is_0() -> None:
    assert_close(recovery_pct(DEFICIENT, INTACT, DEFICIENT), 0.0)


def test_halfway_is_50() -> None:
    assert_close(recovery_pct((INTACT + DEFICIENT) / 2, INTACT, DEFICIENT), 50.0)


def test_overshoot_by_the_same_amount_is_0_and_worse_is_negative() -> None:
    mirrored = INTACT - (DEFICIENT - INTACT)  # as far from intact, on the other side
    assert_close(recovery_pct(mirrored, INTACT, DEFICIENT), 0.0, atol=1e-9)
    worse = INTACT + 2.0 * (DEFICIENT - INTACT)
    assert_close(recovery_pct(worse, INTACT, DEFICIENT), -100.0)


def test_hand_computed_value() -> None:
    # |braced - intact| = [1, 0, 3], mean 4/3; |deficient - intact| = [2, 2, 4], mean 8/3.
    braced, intact, deficient = [1.0, 5.0, -3.0], [0.0, 5.0, 0.0], [2.0, 7.0, 4.0]
    assert_close(recovery_pct(braced, intact, deficient), 50.0)
    assert_close(mean_absolute_error(braced, intact), 4.0 / 3.0)


def test_mask_selects_samples() -> None:
    braced = np.where(T < 1.0, DEFICIENT, INTACT)  # no help first second, perfect after
    assert_close(recovery_pct(braced, INTACT, DEFICIENT, mask=T >= 1.0), 100.0)
    assert_close(recovery_pct(braced, INTACT, DEFICIENT, mask=T < 1.0), 0.0)
    with pytest.raises(ValueError, match="no samples"):
        recovery_pct(braced, INTACT, DEFICIENT, mask=np.zeros(T.size, dtype=bool))
    with pytest.raises(ValueError, match="boolean"):
        recovery_pct(braced, INTACT, DEFICIENT, mask=np.ones(T.size))


def test_window_is_closed_and_selects_by_time() -> None:
    braced = np.where(T < 1.0, DEFICIENT, INTACT)
    assert_close(recovery_over_window(T, braced, INTACT, DEFICIENT, 1.0, 2.0), 100.0)
    assert_close(recovery_over_window(T, braced, INTACT, DEFICIENT, 0.0, 0.99), 0.0)
    # closed window: the single sample at exactly 1.0 s counts
    one = recovery_over_window(T, braced, INTACT, DEFICIENT, 1.0, 1.0)
    assert_close(one, 100.0)
    # a window straddling the switch: recovery = 100 * (share of samples after 1 s) weighted
    # by the deficit of each sample
    sel = (T >= 0.5) & (T <= 1.5)
    deficit = np.abs(DEFICIENT - INTACT)[sel]
    expected = 100.0 * deficit[T[sel] >= 1.0].sum() / deficit.sum()
    assert_close(recovery_over_window(T, braced, INTACT, DEFICIENT, 0.5, 1.5), expected)


def test_window_errors() -> None:
    with pytest.raises(ValueError, match="after its end"):
        recovery_over_window(T, INTACT, INTACT, DEFICIENT, 2.0, 1.0)
    with pytest.raises(ValueError, match="no samples"):
        recovery_over_window(T, INTACT, INTACT, DEFICIENT, 5.0, 6.0)
    with pytest.raises(ValueError, match="time_s"):
        recovery_over_window(T[:-1], INTACT, INTACT, DEFICIENT, 0.0, 1.0)


def test_per_cycle_rows() -> None:
    cycle = (T // 0.5).astype(int)  # cycles 0..3 of 0.5 s and a last sample in cycle 4
    fraction = np.array([0.0, 0.5, 0.75, 1.0, 1.0])[cycle]  # share of the laxity removed
    braced = DEFICIENT - fraction * (DEFICIENT - INTACT)
    rows = recovery_per_cycle(cycle, braced, INTACT, DEFICIENT)
    assert [row["cycle"] for row in rows] == [0, 1, 2, 3, 4]
    assert_close([row["recovery_pct"] for row in rows], [0.0, 50.0, 75.0, 100.0, 100.0])
    assert sum(int(row["n_samples"]) for row in rows) == T.size
    first = cycle == 0
    assert_close(rows[0]["mae_deficient"], np.mean(np.abs(DEFICIENT - INTACT)[first]))
    assert_close(rows[0]["mae_braced"], rows[0]["mae_deficient"])


def test_per_cycle_non_contiguous_and_unsorted_cycles() -> None:
    cycles = np.array([3, 1, 3, 1])
    rows = recovery_per_cycle(cycles, [0.0, 1.0, 0.0, 1.0], [0.0] * 4, [1.0, 2.0, 1.0, 2.0])
    assert [(r["cycle"], r["n_samples"], r["recovery_pct"]) for r in rows] == [
        (1, 2, 50.0),
        (3, 2, 100.0),
    ]


def test_deficient_equal_to_intact_raises() -> None:
    with pytest.raises(ValueError, match="no laxity to recover"):
        recovery_pct(INTACT + 1.0, INTACT, INTACT)
    with pytest.raises(ValueError, match="no laxity to recover"):
        recovery_over_window(T, INTACT, INTACT, np.where(T > 1.0, DEFICIENT, INTACT), 0.0, 1.0)
    cycle = (T > 1.0).astype(int)
    deficient = np.where(T > 1.0, INTACT, DEFICIENT)
    with pytest.raises(ValueError, match="gait cycle 1"):
        recovery_per_cycle(cycle, INTACT, INTACT, deficient)


@pytest.mark.parametrize(
    ("braced", "intact", "deficient"),
    [
        ([1.0, math.nan], [0.0, 0.0], [1.0, 1.0]),
        ([1.0, 1.0], [0.0, math.inf], [1.0, 1.0]),
        ([1.0, 1.0], [0.0, 0.0], [1.0]),
        ([[1.0]], [[0.0]], [[1.0]]),
        ([], [], []),
    ],
)
def test_bad_signals_raise(
    braced: list[float], intact: list[float], deficient: list[float]
) -> None:
    with pytest.raises(ValueError):
        recovery_pct(braced, intact, deficient)


def test_cycle_index_must_be_integer() -> None:
    with pytest.raises(ValueError, match="integer"):
        recovery_per_cycle([0.0, 1.0], [0.0, 0.0], [0.0, 0.0], [1.0, 1.0])


signal = st.lists(st.floats(min_value=-50.0, max_value=50.0), min_size=1, max_size=40)


@settings(max_examples=100, deadline=None)
@given(data=st.data(), intact=signal, shift=st.floats(min_value=0.1, max_value=10.0))
def test_recovery_at_most_100_and_linear_in_blend(
    data: st.DataObject, intact: list[float], shift: float
) -> None:
    # Any braced signal scores <= 100; braced = deficient - a (deficient - intact) scores 100 a
    # for a in [0, 1] (a uniform fraction of the deficit removed at every sample).
    n = len(intact)
    x_i = np.array(intact)
    x_d = x_i + shift * (1.0 + np.abs(np.sin(np.arange(n))))
    braced = np.array(data.draw(st.lists(st.floats(-100, 100), min_size=n, max_size=n)))
    assert recovery_pct(braced, x_i, x_d) <= 100.0 + 1e-9
    a = data.draw(st.floats(min_value=0.0, max_value=1.0))
    assert recovery_pct(x_d - a * (x_d - x_i), x_i, x_d) == pytest.approx(100.0 * a, abs=1e-7)
