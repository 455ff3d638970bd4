"""Run conditions (kneebrace.conditions): stride times, sensor noise, load timing, mismatch."""

from __future__ import annotations

import numpy as np
import pytest

from kneebrace.conditions import (
    RunConditions,
    mismatched_controller_model,
    noise_sensor,
    varied_profile,
)
from kneebrace.gait import (
    EARLY_STANCE_INTERNAL,
    LATE_STANCE_INTERNAL,
    normative_at_phase,
    normative_cycle,
)
from kneebrace.patient import InputFile, Patient
from kneebrace.settings import BraceSettings
from kneebrace.simulation import simulate_patient


def test_nominal_conditions_are_the_nominal_run_bit_for_bit() -> None:
    settings = BraceSettings(priority_r=0.5)
    plain = simulate_patient(Patient(), settings, duration_s=2.2, with_oracle=False)
    nominal = simulate_patient(
        Patient(), settings, duration_s=2.2, with_oracle=False, conditions=RunConditions(seed=9)
    )
    cols = ["braced_ap_mm", "braced_ie_deg", "medial_n", "lateral_n"]
    assert np.array_equal(plain.series[cols].to_numpy(), nominal.series[cols].to_numpy())
    assert nominal.summary.conditions["seed"] == 9


def test_varied_strides_keep_their_shape_within_the_variability() -> None:
    cycle = normative_cycle()
    profile = varied_profile(cycle, 30.0, 0.1, seed=4)
    starts = profile.stride_indices()
    lengths = np.diff(starts)
    assert np.all(np.abs(lengths / cycle.n_samples - 1.0) <= 0.1 + 1e-3)
    assert lengths.std() > 0.03 * cycle.n_samples  # they do vary (uniform +-10 %: sd 5.8 %)
    # each stride is the normative stride at its own phase
    flexion, ap, _ = normative_at_phase(profile.gait_phase_pct)
    assert np.max(np.abs(profile.flexion_deg - flexion)) < 0.05
    assert np.max(np.abs(profile.ap_force_n - ap)) < 1.0
    again = varied_profile(cycle, 30.0, 0.1, seed=4)
    other = varied_profile(cycle, 30.0, 0.1, seed=5)
    assert np.array_equal(again.flexion_deg, profile.flexion_deg)
    assert not np.array_equal(other.stride_indices(), starts)


def test_noise_depends_on_the_sample_not_on_how_the_run_is_stepped() -> None:
    sensor = noise_sensor(ap_mm=0.2, ie_deg=0.3, flexion_deg=0.3, seed=3)
    whole = sensor(0, 10_000)
    pieces = [sensor(a, b - a) for a, b in ((0, 1), (1, 4095), (4095, 4097), (4097, 10_000))]
    for name, sd in (("ap_offset_mm", 0.2), ("ie_offset_deg", 0.3), ("flexion_offset_deg", 0.3)):
        joined = np.concatenate([getattr(p, name) for p in pieces])
        assert np.array_equal(joined, getattr(whole, name))
        assert abs(np.std(getattr(whole, name)) / sd - 1.0) < 0.05
    assert RunConditions().sensor() is None


def test_the_early_stance_timing_overlaps_anterior_shear_with_the_same_extremes() -> None:
    phase = np.linspace(0.0, 100.0, 10_001, endpoint=False)
    late = normative_at_phase(phase, load_timing=LATE_STANCE_INTERNAL.name)
    early = normative_at_phase(phase, load_timing=EARLY_STANCE_INTERNAL.name)
    assert np.array_equal(late[0], early[0]) and np.array_equal(late[1], early[1])
    for a, b in ((late[2].max(), early[2].max()), (late[2].min(), early[2].min())):
        assert a == pytest.approx(b, rel=1e-6)  # extremes on a 0.01 % grid
    anterior = late[1] > 1.0
    internal_late, internal_early = late[2] > 100.0, early[2] > 100.0
    assert not np.any(anterior & internal_late)  # the default: they never overlap
    assert np.any(anterior & internal_early)
    assert phase[internal_early].min() < 2.0 and phase[internal_early].max() < 25.0
    with pytest.raises(ValueError, match="load timing must be one of"):
        RunConditions(load_timing="noon")


def test_conditions_are_validated_and_described() -> None:
    assert RunConditions().describe() == "nominal"
    assert "model mismatch" in RunConditions(model_mismatch=True).describe()
    for bad in (
        {"stride_variability": 0.5},
        {"noise_ap_mm": -1.0},
        {"noise_ie_deg": float("nan")},
        {"seed": -1},
        {"seed": 1.5},
    ):
        with pytest.raises(ValueError):
            RunConditions(**bad)
    with pytest.raises(ValueError, match="unknown condition"):
        RunConditions.from_dict({"noise": 1})


def test_model_mismatch_gives_the_controller_another_model() -> None:
    patient = Patient()
    plant, geometry = mismatched_controller_model(patient)
    from kneebrace.loop import patient_plant

    true_plant, true_geometry = patient_plant(patient)
    assert geometry != true_geometry and geometry.knee_side == true_geometry.knee_side
    a = true_plant.solve(30.0, 50.0, 3000.0, 40.0, 20.0)
    b = plant.solve(30.0, 50.0, 3000.0, 40.0, 20.0)
    assert abs(float(a.braced_ap_mm) - float(b.braced_ap_mm)) > 0.05
    uploaded = patient.replace(deficient_ap=InputFile("lab.csv", b"x"))
    with pytest.raises(ValueError, match="built-in cadaver knees"):
        mismatched_controller_model(uploaded)
    with pytest.raises(ValueError, match="normative gait only"):
        RunConditions(load_timing=EARLY_STANCE_INTERNAL.name).gait_cycle(
            patient.replace(gait=InputFile("walk.csv", b"x")), 1000.0
        )
