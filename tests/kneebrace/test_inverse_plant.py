"""Inverse-plant identification and the one-sample feedforward loop on a linear plant."""

from __future__ import annotations

import numpy as np
import pytest

from kneebrace.control.inverse_plant import InversePlantFeedforward, identify_inverse_plant
from kneebrace.plant import KneeBracePlant, LinearBrace, LinearKnee
from tests.utils import assert_close

DEFICIENT = LinearKnee(ap_stiffness_n_per_mm=10.0, ie_stiffness_nmm_per_deg=500.0)
PLANT = KneeBracePlant(intact=DEFICIENT, deficient=DEFICIENT, brace=LinearBrace(lever_arm_mm=40.0))


def test_identification_inverts_the_linear_brace() -> None:
    tables = identify_inverse_plant(PLANT)
    x = np.linspace(-20.0, 5.0, 11)  # includes points outside the swept range (extrapolated)
    # Unloaded: x = -2 a / 10 -> a = -5 x; phi = 40 m / 500 -> m = 12.5 phi.
    assert_close(tables.f_ap(x, 45.0), -5.0 * x, atol=1e-9)
    assert_close(tables.g_ie(x / 4, 10.0), 12.5 * x / 4, atol=1e-9)


def _run_loop(relaxation: float, samples: int = 40) -> np.ndarray:
    """Closed loop of Eq. 4.1 alone on the static plant with a constant external load."""
    feedforward = InversePlantFeedforward(identify_inverse_plant(PLANT), relaxation=relaxation)
    reference_ap_mm, load_n = -2.0, 30.0
    measured = DEFICIENT.ap_displacement_mm(load_n, 30.0)
    forces = []
    for _ in range(samples):
        f_ap, _ = feedforward.step(
            flexion_deg=30.0,
            reference_ap_mm=reference_ap_mm,
            reference_ie_deg=0.0,
            measured_ap_mm=float(measured),
            measured_ie_deg=0.0,
        )
        pull = max(f_ap, 0.0)
        measured = float(PLANT.solve_braced(30.0, load_n, 0.0, pull, pull)[0])
        forces.append(f_ap)
    return np.array(forces)


def test_relaxed_loop_settles_at_the_continuous_time_fixed_point() -> None:
    forces = _run_loop(0.5)
    # Fixed point F = f(x_ref) - f(x(F)): f(x) = -5 x, x(F) = (30 - 2F)/10 -> F = 10 - (-15 + F)
    # -> F = 12.5 N.
    assert_close(forces[-5:], np.full(5, 12.5), atol=1e-9)


def test_literal_loop_chatters() -> None:
    forces = _run_loop(1.0)
    # Loop gain -1: alternates between full correction and none, never settles.
    assert np.ptp(forces[-10:]) > 20.0


def test_disabled_feedforward_outputs_zero_and_bad_relaxation_is_refused() -> None:
    feedforward = InversePlantFeedforward(identify_inverse_plant(PLANT), enabled=False)
    out = feedforward.step(
        flexion_deg=30.0,
        reference_ap_mm=-3.0,
        reference_ie_deg=2.0,
        measured_ap_mm=4.0,
        measured_ie_deg=-1.0,
    )
    assert out == (0.0, 0.0)
    with pytest.raises(ValueError, match="relaxation"):
        InversePlantFeedforward(identify_inverse_plant(PLANT), relaxation=0.0)


def test_scalar_path_matches_the_tables_on_the_real_brace() -> None:
    from kneebrace.model import default_plant

    plant, _ = default_plant()
    tables = identify_inverse_plant(plant)
    rng = np.random.default_rng(5)
    x = rng.uniform(-15, 20, 300)
    flexion = rng.uniform(0, 90, 300)
    scalar_ap = [tables.force_component_scalar("ap", a, b) for a, b in zip(x, flexion, strict=True)]
    scalar_ie = [tables.force_component_scalar("ie", a, b) for a, b in zip(x, flexion, strict=True)]
    assert_close(scalar_ap, tables.f_ap(x, flexion), atol=1e-9)
    assert_close(scalar_ie, tables.g_ie(x, flexion), atol=1e-9)


def test_scalar_differences_are_eq_4_1_on_the_tables() -> None:
    from kneebrace.model import default_plant

    plant, _ = default_plant()
    tables = identify_inverse_plant(plant)
    rng = np.random.default_rng(9)
    for _ in range(100):
        ref, meas, flexion = rng.uniform(-15, 20), rng.uniform(-15, 20), rng.uniform(0, 90)
        for dof, table in (("ap", tables.f_ap), ("ie", tables.g_ie)):
            expected = float(table(ref, flexion) - table(meas, flexion))
            got = tables.force_differences_scalar(dof, ref, meas, flexion)
            assert_close(got, expected, atol=1e-9)
