"""Tests for the motion recovery metric (thesis Sec. 5.1, Eq. 5.1)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from kneebrace.metrics import (
    complete_stride_flags,
    complete_strides,
    first_stride_staying_above,
    max_sign_alternating_steps,
    mean_absolute_error,
    recovery_over_window,
    recovery_pct,
    recovery_per_cycle,
    scoring_windows,
    weighted_recovery,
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


def _uneven_strides() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """100 Hz: the last 60 samples of a 100-sample stride, strides of 120, 90 and 110 samples,
    then the first 30 of a 100-sample stride (stride numbers 0..4)."""
    lengths = [(100, slice(40, 100)), (120, slice(None)), (90, slice(None)), (110, slice(None))]
    lengths.append((100, slice(0, 30)))
    phase = np.concatenate([(100.0 * np.arange(n) / n)[part] for n, part in lengths])
    cycle = np.concatenate([[0], np.cumsum(np.diff(phase) < 0)]).astype(np.intp)
    return np.arange(phase.size) / 100.0, phase, cycle


def test_whole_strides_of_unequal_length_are_found_and_scored() -> None:
    t, phase, cycle = _uneven_strides()
    flags = complete_stride_flags(cycle, phase, 100)
    assert flags == [False, True, True, True, False]
    complete = complete_strides(cycle, flags)
    last, first = scoring_windows(t, cycle, complete)
    assert (last.kind, last.strides, first.strides) == ("last_2_strides", (2, 3), (1, 2))
    assert (last.start_s, last.end_s) == (t[180], t[379])  # strides 2 and 3: samples 180..379
    # stride k removes a share a_k of a deficit of 1 mm: recovery per stride 100 a_k, and over
    # the window the sample-weighted mean (Eq. 5.1 over the 90 + 110 samples)
    share = np.array([0.0, 0.2, 0.5, 0.9, 1.0])[cycle]
    intact = np.sin(t)
    deficient = intact + 1.0
    braced = deficient - share
    rows = recovery_per_cycle(cycle, braced, intact, deficient)
    assert_close([row["recovery_pct"] for row in rows], [0.0, 20.0, 50.0, 90.0, 100.0])
    expected = 100.0 * (90 * 0.5 + 110 * 0.9) / 200
    assert_close(recovery_pct(braced, intact, deficient, mask=last.mask(t)), expected)
    # the thesis's last 2 s: 4.09 s of data, so from 2.09 s on (samples 209..409)
    thesis, _ = scoring_windows(t, cycle, complete, "thesis_2s")
    assert thesis.strides == (2, 3, 4) and thesis.mask(t).sum() == 201
    in_window = np.arange(t.size) >= 209
    assert np.array_equal(thesis.mask(t), in_window)
    expected_2s = 100.0 * share[in_window].mean()
    assert_close(recovery_pct(braced, intact, deficient, mask=thesis.mask(t)), expected_2s)


def test_a_stride_ending_at_the_last_sample_is_complete() -> None:
    phase = np.tile(100.0 * np.arange(50) / 50, 3)
    cycle = np.repeat(np.arange(3), 50)
    assert complete_stride_flags(cycle, phase, 50) == [True, True, True]
    assert complete_stride_flags(cycle[:-1], phase[:-1], 50) == [True, True, False]
    # without a phase: strides of 50 samples, the last one short
    assert complete_stride_flags(cycle[:-1], None, 50) == [True, True, False]
    # no complete stride: the whole run, and the window says so with no strides
    last, first = scoring_windows(np.arange(10) * 0.1, np.zeros(10, np.intp), [])
    assert last == first and last.strides == () and (last.start_s, last.end_s) == (0.0, 0.9)


def test_weighted_recovery_is_the_eq_5_1_weighted_error() -> None:
    # J = r Rec_AP + (1 - r) Rec_IE = 100 - 100 mean(r |e_AP| / D_AP + (1 - r) |e_IE| / D_IE)
    rng = np.random.default_rng(3)
    intact_ap, intact_ie = rng.normal(size=50), rng.normal(size=50)
    deficient_ap, deficient_ie = (
        intact_ap + rng.uniform(1, 3, 50),
        intact_ie + rng.uniform(0, 1, 50),
    )
    braced_ap, braced_ie = intact_ap + rng.normal(size=50), intact_ie + rng.normal(size=50)
    d_ap = mean_absolute_error(deficient_ap, intact_ap)
    d_ie = mean_absolute_error(deficient_ie, intact_ie)
    r = 0.3
    cost = r * np.abs(braced_ap - intact_ap) / d_ap + (1 - r) * np.abs(braced_ie - intact_ie) / d_ie
    j = weighted_recovery(
        r,
        recovery_pct(braced_ap, intact_ap, deficient_ap),
        recovery_pct(braced_ie, intact_ie, deficient_ie),
    )
    assert_close(j, 100.0 - 100.0 * cost.mean())


def test_sign_alternating_steps_count_bang_bang_only() -> None:
    bang = 5.0 * (np.arange(50) % 2)  # 49 steps, each reversing the last
    assert max_sign_alternating_steps(bang) == 49
    assert max_sign_alternating_steps(0.05 * (np.arange(50) % 2)) == 0  # below 0.1 N
    ring = 2.0 + (-0.5) ** np.arange(50)  # a stable loop's decaying ring
    assert max_sign_alternating_steps(ring) == 0
    ramp = np.concatenate([np.linspace(0.0, 80.0, 40), np.linspace(80.0, 0.0, 40)])
    assert max_sign_alternating_steps(ramp) == 0  # one reversal is not an alternation run
    mixed = np.concatenate([bang[:6], 5.0 + np.arange(1, 10), 14.0 - 3.0 * (np.arange(4) % 2)])
    # runs: 5 steps in bang[:6]; then rising steps break it; the tail's 3 reversing steps
    # (-3, +3, -3) are too short a run to be sustained -> longest 5
    assert max_sign_alternating_steps(mixed) == 5


def test_first_stride_staying_above() -> None:
    assert first_stride_staying_above([0, 1, 2], [95.0, 80.0, 99.0], [100.0] * 3, 0.9) == 2
    assert first_stride_staying_above([0, 1, 2], [95.0, 99.0, 80.0], [100.0] * 3, 0.9) is None
    assert first_stride_staying_above([4, 5], [95.0, None], [100.0, 100.0], 0.9) is None
    assert first_stride_staying_above([4, 5], [95.0, 91.0], [100.0, 100.0], 0.9) == 4
