"""Normative gait profile, stride detection and the ``kneebrace gait`` command."""

from __future__ import annotations

import dataclasses
import io
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from kneebrace.cli import SCIENCE_COMMANDS, main
from kneebrace.conventions import AP_LOAD_LIMIT_N
from kneebrace.errors import KneebraceDataError, OperatingRangeError
from kneebrace.gait import (
    GAIT_COLUMNS,
    GaitProfile,
    normative_at_phase,
    normative_flexion_deg,
    normative_gait,
    normative_max_body_weight_kg,
    smooth_bump,
)
from kneebrace.gait_strides import detect_heel_strikes, estimate_stride_time_s
from tests.utils import assert_close

REFERENCE_FLEXION = Path("/work/shared/data/external/normal_gait_knee_flexion.csv")


@pytest.fixture(scope="module")
def default_gait() -> GaitProfile:
    return normative_gait()


# --- generator ---------------------------------------------------------------------------------


def test_default_profile_shape(default_gait: GaitProfile) -> None:
    assert default_gait.n_samples == 12001
    assert_close(default_gait.time_s[-1], 12.0)
    assert default_gait.rate_hz == 1000.0
    assert default_gait.stride_time_s == 1.1
    assert default_gait.body_weight_kg == 87.5
    assert default_gait.source == "normative"


def test_extremes_match_thesis_for_87_5_kg(default_gait: GaitProfile) -> None:
    # thesis Sec. 3.7 / Fig. 4.3: AP -400 N posterior to +100 N anterior, IE -4 500 external to
    # +10 200 N*mm internal, for patient C926B_R (87.5 kg)
    assert_close(default_gait.ap_force_n.min(), -400.0, rtol=0.01)
    assert_close(default_gait.ap_force_n.max(), 100.0, rtol=0.01)
    assert_close(default_gait.ie_torque_nmm.min(), -4500.0, rtol=0.01)
    assert_close(default_gait.ie_torque_nmm.max(), 10200.0, rtol=0.01)


def test_default_patient_is_inside_operating_range(default_gait: GaitProfile) -> None:
    default_gait.check_operating_range()
    assert np.all(np.abs(default_gait.ap_force_n) <= AP_LOAD_LIMIT_N)


def _value_and_phase_of_extreme(
    phase: np.ndarray, values: np.ndarray, low: float, high: float, kind: str
) -> tuple[float, float]:
    inside = (phase >= low) & (phase <= high)
    i = np.argmax(values[inside]) if kind == "max" else np.argmin(values[inside])
    return float(values[inside][i]), float(phase[inside][i])


def test_flexion_features_at_the_stated_phases() -> None:
    phase = np.linspace(0.0, 100.0, 10001)
    flexion = normative_flexion_deg(phase)
    assert_close(flexion[0], 5.0, atol=1.0)  # heel strike
    lr_deg, lr_pct = _value_and_phase_of_extreme(phase, flexion, 5, 25, "max")
    assert 15.0 <= lr_deg <= 20.0 and 12.0 <= lr_pct <= 15.0
    ms_deg, ms_pct = _value_and_phase_of_extreme(phase, flexion, 25, 55, "min")
    assert_close(ms_deg, 5.0, atol=1.0)
    assert 37.0 <= ms_pct <= 43.0
    sw_deg, sw_pct = _value_and_phase_of_extreme(phase, flexion, 55, 90, "max")
    assert_close(sw_deg, 60.0, atol=1.5)
    assert 70.0 <= sw_pct <= 73.0
    assert flexion.min() > 0.0 and flexion.max() < 90.0


@pytest.mark.skipif(not REFERENCE_FLEXION.exists(), reason="shared reference data not present")
def test_flexion_resembles_opensim_normal_gait() -> None:
    reference = pd.read_csv(REFERENCE_FLEXION)
    ours = normative_flexion_deg(100.0 * reference["gait_cycle_fraction"].to_numpy())
    difference = ours - reference["knee_flexion_deg"].to_numpy()
    # same shape, different subject: within a few degrees everywhere
    assert np.sqrt(np.mean(difference**2)) < 4.0
    assert np.corrcoef(ours, reference["knee_flexion_deg"])[0, 1] > 0.98


def test_loads_vanish_in_swing_and_load_in_stance() -> None:
    phase = np.linspace(62.0, 100.0, 500)
    _, ap, ie = normative_at_phase(phase)
    assert_close(ap, 0.0, atol=1e-12)
    assert_close(ie, 0.0, atol=1e-12)
    _, ap_stance, ie_stance = normative_at_phase(np.linspace(0.0, 60.0, 601))
    assert ap_stance.argmin() > ap_stance.argmax()  # anterior shear first, posterior later
    assert ie_stance.argmin() < ie_stance.argmax()  # external early, internal late stance


def test_periodic_over_the_stride(default_gait: GaitProfile) -> None:
    stride = 1100  # samples: 1.1 s at 1000 Hz
    for name in ("flexion_deg", "ap_force_n", "ie_torque_nmm", "gait_phase_pct"):
        values = getattr(default_gait, name)
        assert_close(values[stride:], values[:-stride], atol=1e-9, err_msg=name)


@pytest.mark.parametrize("name", ["flexion_deg", "ap_force_n", "ie_torque_nmm"])
def test_no_jumps_between_cycles(default_gait: GaitProfile, name: str) -> None:
    values = getattr(default_gait, name)
    steps = np.diff(values)
    largest = np.abs(steps).max()
    for start in default_gait.stride_indices()[1:]:
        across = abs(values[start] - values[start - 1])
        neighbours = max(abs(steps[start - 2]), abs(steps[start]))
        assert across <= 1.5 * neighbours + 1e-6 * largest
    # a step is never far above the typical step of a smooth signal sampled at 1 kHz
    assert largest < 0.02 * np.ptp(values)


def test_smooth_bump_is_flat_at_its_edges() -> None:
    x = np.array([0.0, 0.5, 0.99, 1.0, 1.5])
    assert_close(smooth_bump(x), [1.0, np.exp(1 - 1 / 0.75), np.exp(1 - 1 / (1 - 0.99**2)), 0, 0])
    assert smooth_bump(np.array([0.95]))[0] < 1e-4  # all derivatives vanish at |x| = 1


@settings(max_examples=25, deadline=None)
@given(st.floats(min_value=20.0, max_value=200.0))
def test_loads_scale_linearly_with_body_weight(body_weight_kg: float) -> None:
    phase = np.linspace(0.0, 99.9, 400)
    flexion_ref, ap_ref, ie_ref = normative_at_phase(phase, body_weight_kg=87.5)
    flexion, ap, ie = normative_at_phase(phase, body_weight_kg=body_weight_kg)
    ratio = body_weight_kg / 87.5
    assert_close(ap, ap_ref * ratio, atol=1e-9)
    assert_close(ie, ie_ref * ratio, atol=1e-6)
    assert_close(flexion, flexion_ref)


@settings(max_examples=15, deadline=None)
@given(
    duration_s=st.floats(min_value=0.05, max_value=5.0),
    rate_hz=st.sampled_from([50.0, 100.0, 240.0, 500.0, 1000.0]),
    stride_time_s=st.floats(min_value=0.8, max_value=1.6),
)
def test_any_duration_and_rate(duration_s: float, rate_hz: float, stride_time_s: float) -> None:
    gait = normative_gait(duration_s=duration_s, rate_hz=rate_hz, stride_time_s=stride_time_s)
    assert gait.n_samples == int(np.floor(duration_s * rate_hz + 1e-9)) + 1
    assert_close(np.diff(gait.time_s), 1.0 / rate_hz)
    expected_phase = np.mod(gait.time_s / stride_time_s, 1.0) * 100.0
    # compare on the circle: 99.999... and 0 are the same phase
    wrapped = np.mod(gait.gait_phase_pct - expected_phase + 50.0, 100.0) - 50.0
    assert_close(wrapped, 0.0, atol=1e-6)
    assert_close(gait.flexion_deg, normative_flexion_deg(expected_phase), atol=1e-6)


def test_invalid_options_are_rejected() -> None:
    for options in (
        {"body_weight_kg": -1.0},
        {"duration_s": 0.0},
        {"rate_hz": float("nan")},
        {"stride_time_s": 10.0},
    ):
        with pytest.raises(ValueError):
            normative_gait(**options)


def test_heavy_patient_beyond_the_hard_limit_is_told_so() -> None:
    thesis_kg = normative_max_body_weight_kg(thesis_range=True)
    assert 87.5 <= thesis_kg < 88.0  # the thesis patient is at the +-400 N edge
    limit_kg = normative_max_body_weight_kg()
    assert_close(limit_kg, 2 * thesis_kg)  # the hard limit is twice the thesis's range
    normative_gait(body_weight_kg=limit_kg - 0.01, duration_s=2.0).check_operating_range()
    normative_gait(body_weight_kg=150.0, duration_s=2.0).check_operating_range()
    heavy = normative_gait(body_weight_kg=200.0, duration_s=2.0)
    with pytest.raises(OperatingRangeError, match=r"ap_force_n.*fit up to 175\.\d kg"):
        heavy.check_operating_range()


# --- GaitProfile -------------------------------------------------------------------------------


def test_profile_arrays_are_read_only(default_gait: GaitProfile) -> None:
    with pytest.raises(ValueError):
        default_gait.flexion_deg[0] = 1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        default_gait.rate_hz = 2.0  # type: ignore[misc]


def test_profile_validation() -> None:
    gait = normative_gait(duration_s=1.0, rate_hz=100.0)
    fields = {f.name: getattr(gait, f.name) for f in dataclasses.fields(gait)}
    with pytest.raises(ValueError, match="samples"):
        GaitProfile(**{**fields, "flexion_deg": gait.flexion_deg[:-1]})
    with pytest.raises(ValueError, match="non-finite"):
        GaitProfile(**{**fields, "ap_force_n": np.full(gait.n_samples, np.nan)})
    with pytest.raises(ValueError, match="uniform"):
        GaitProfile(**{**fields, "rate_hz": 50.0})
    with pytest.raises(ValueError, match="phase"):
        GaitProfile(**{**fields, "gait_phase_pct": gait.gait_phase_pct + 100.0})


def test_stride_indices_and_cycle_index(default_gait: GaitProfile) -> None:
    starts = default_gait.stride_indices()
    assert_close(starts, np.arange(11) * 1100)
    cycle = default_gait.cycle_index()
    assert cycle[0] == 0 and cycle[1099] == 0 and cycle[1100] == 1 and cycle[-1] == 10
    assert np.all(np.diff(cycle) >= 0)


def test_dataframe_and_csv_round_trip(default_gait: GaitProfile) -> None:
    frame = default_gait.to_dataframe()
    assert tuple(frame.columns) == GAIT_COLUMNS
    buffer = io.StringIO()
    default_gait.write_csv(buffer)
    again = pd.read_csv(io.StringIO(buffer.getvalue()))
    for name in GAIT_COLUMNS:
        assert_close(again[name], getattr(default_gait, name), atol=1e-6, rtol=1e-8)


# --- stride detection --------------------------------------------------------------------------


def test_stride_recovered_from_normative_gait(default_gait: GaitProfile) -> None:
    estimate = estimate_stride_time_s(default_gait.flexion_deg, default_gait.rate_hz)
    assert_close(estimate, 1.1, rtol=0.01)
    assert_close(estimate, 1.1, rtol=1e-4)  # in fact far better than 1 %


@pytest.mark.parametrize("stride_time_s", [0.85, 1.0537, 1.4])
def test_stride_recovered_for_changed_stride(stride_time_s: float) -> None:
    gait = normative_gait(duration_s=8.0, rate_hz=200.0, stride_time_s=stride_time_s)
    assert_close(estimate_stride_time_s(gait.flexion_deg, 200.0), stride_time_s, rtol=0.002)


def test_stride_and_heel_strikes_robust_to_noise(default_gait: GaitProfile) -> None:
    rng = np.random.default_rng(20210601)
    noisy = default_gait.flexion_deg + rng.normal(0.0, 2.0, default_gait.n_samples)
    assert_close(estimate_stride_time_s(noisy, 1000.0), 1.1, rtol=0.01)
    strikes = detect_heel_strikes(noisy, 1000.0)
    true = np.arange(11) * 1100
    nearest = true[np.abs(true[:, None] - strikes[None, :]).argmin(axis=0)]
    assert strikes.size >= 10
    assert np.all(np.abs(strikes - nearest) <= 0.01 * 1100)


def test_heel_strikes_on_normative_gait(default_gait: GaitProfile) -> None:
    strikes = detect_heel_strikes(default_gait.flexion_deg, 1000.0)
    assert_close(strikes, default_gait.stride_indices(), atol=1)


def test_heel_strikes_follow_a_changing_stride() -> None:
    # first strides at 1.0 s, then at 1.2 s: heel strikes follow each swing peak
    first = normative_gait(duration_s=3.0, rate_hz=100.0, stride_time_s=1.0).flexion_deg[:-1]
    second = normative_gait(duration_s=3.6, rate_hz=100.0, stride_time_s=1.2).flexion_deg
    flexion = np.concatenate([first, second])
    strikes = detect_heel_strikes(flexion, 100.0, stride_time_s=1.1)
    assert_close(strikes, [0, 100, 200, 300, 420, 540, 660], atol=2)


def test_stride_estimation_needs_a_periodic_signal() -> None:
    with pytest.raises(KneebraceDataError, match="too short"):
        estimate_stride_time_s(normative_gait(duration_s=1.0, rate_hz=100.0).flexion_deg, 100.0)
    noise = np.random.default_rng(3).normal(size=3000)
    with pytest.raises(KneebraceDataError, match="no periodic gait"):
        estimate_stride_time_s(noise, 500.0)


def test_stride_estimation_is_deterministic() -> None:
    rng_a, rng_b = np.random.default_rng(7), np.random.default_rng(7)
    gait = normative_gait(duration_s=6.0, rate_hz=250.0)
    a = estimate_stride_time_s(gait.flexion_deg + rng_a.normal(size=gait.n_samples), 250.0)
    b = estimate_stride_time_s(gait.flexion_deg + rng_b.normal(size=gait.n_samples), 250.0)
    assert a == b


# --- kneebrace gait ----------------------------------------------------------------------------

GAIT_ONLY = {"gait": SCIENCE_COMMANDS["gait"]}


def test_cli_writes_the_documented_columns(tmp_path: Path) -> None:
    out = tmp_path / "gait.csv"
    args = ["gait", "--body-weight", "87.5", "--duration", "2", "--rate", "500", "--out", str(out)]
    assert main(args, commands=GAIT_ONLY) == 0
    table = pd.read_csv(out)
    assert tuple(table.columns) == GAIT_COLUMNS
    assert len(table) == 1001
    expected = normative_gait(duration_s=2.0, rate_hz=500.0)
    assert_close(table["ap_force_n"], expected.ap_force_n, atol=1e-6)
    assert_close(table["time_s"], expected.time_s)


def test_cli_prints_csv_without_out(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["gait", "--duration", "0.01", "--rate", "1000"], commands=GAIT_ONLY) == 0
    table = pd.read_csv(io.StringIO(capsys.readouterr().out))
    assert tuple(table.columns) == GAIT_COLUMNS and len(table) == 11


def test_cli_warns_for_heavy_patient_and_rejects_bad_options(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "heavy.csv"
    assert (
        main(["gait", "--body-weight", "200", "--duration", "1.2", "--out", str(out)], GAIT_ONLY)
        == 0
    )
    assert "hard limit" in capsys.readouterr().err
    assert pd.read_csv(out)["ap_force_n"].min() < -AP_LOAD_LIMIT_N
    assert main(["gait", "--rate", "-5"], commands=GAIT_ONLY) == 2
    assert "rate_hz" in capsys.readouterr().err
