"""Inverse-plant identification and the one-sample feedforward loop on a linear plant."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from kneebrace.control.inverse_plant import (
    Extrapolation,
    InversePlantFeedforward,
    identify_inverse_plant,
    iteration_spectral_radius,
    loop_gain,
    relaxation_stability_limit,
)
from kneebrace.loop import identify_patient_inverse_plant
from kneebrace.plant import KneeBracePlant, LinearBrace, LinearKnee
from tests.utils import assert_close

DEFICIENT = LinearKnee(ap_stiffness_n_per_mm=10.0, ie_stiffness_nmm_per_deg=500.0)
PLANT = KneeBracePlant(intact=DEFICIENT, deficient=DEFICIENT, brace=LinearBrace(lever_arm_mm=40.0))


def test_identification_inverts_the_linear_brace() -> None:
    x = np.linspace(-20.0, 5.0, 11)  # includes points outside the swept range
    # Unloaded: x = -2 a / 10 -> a = -5 x; phi = 40 m / 500 -> m = 12.5 phi.
    linear = identify_inverse_plant(PLANT, extrapolation="linear")
    assert_close(linear.f_ap(x, 45.0), -5.0 * x, atol=1e-9)
    assert_close(linear.g_ie(x / 4, 10.0), 12.5 * x / 4, atol=1e-9)
    # Held: the sweep's 0..80 N (AP) and -80..80 N (IE) at its ends.
    held = identify_inverse_plant(PLANT, extrapolation="hold")
    assert_close(held.f_ap(x, 45.0), np.clip(-5.0 * x, 0.0, 80.0), atol=1e-9)
    assert_close(held.g_ie(x / 4, 10.0), np.clip(12.5 * x / 4, -80.0, 80.0), atol=1e-9)
    # The thesis's blend of the force between angles gives the same on a flexion-free knee.
    thesis = identify_inverse_plant(PLANT, extrapolation="linear", between_angles="force")
    assert_close(thesis.f_ap(x, 45.0), -5.0 * x, atol=1e-9)
    with pytest.raises(ValueError, match="extrapolation"):
        identify_inverse_plant(PLANT, extrapolation="cubic")  # type: ignore[arg-type]


def test_loop_gain_of_an_exact_inverse_is_the_identity() -> None:
    tables = identify_inverse_plant(PLANT)
    gain = loop_gain(tables, PLANT, 30.0, 0.0, 0.0, [5.0, 20.0], [5.0, 40.0])
    assert_close(gain, np.broadcast_to(np.eye(2), (2, 2, 2)), atol=1e-6)
    assert_close(iteration_spectral_radius(gain, 0.5), [0.0, 0.0], atol=1e-6)  # dead-beat
    assert_close(iteration_spectral_radius(gain, 1.0), [1.0, 1.0], atol=1e-6)  # literal Eq. 4.1


@pytest.mark.parametrize(("gain", "stable"), [(2.8, True), (3.2, False)])
def test_relaxed_loop_is_stable_below_its_limit_and_diverges_above(gain, stable) -> None:
    """Tables of a knee 10 N/mm stiff on a knee ``gain`` times more compliant: loop gain
    ``gain`` (analytic), and the relaxed loop's error factor ``1 - 0.5 (1 + gain)``."""
    assert relaxation_stability_limit(0.5) == 3.0
    assert relaxation_stability_limit(1.0) == 1.0
    soft = LinearKnee(ap_stiffness_n_per_mm=10.0 / gain, ie_stiffness_nmm_per_deg=500.0)
    plant = KneeBracePlant(intact=soft, deficient=soft, brace=LinearBrace(lever_arm_mm=40.0))
    tables = identify_inverse_plant(PLANT, extrapolation="linear")
    measured_gain = loop_gain(tables, plant, 30.0, 0.0, 0.0, 20.0, 20.0)
    assert_close(measured_gain[0, 0], gain, rtol=1e-6)
    assert (iteration_spectral_radius(measured_gain, 0.5) < 1.0) == stable
    feedforward = InversePlantFeedforward(tables, relaxation=0.5)
    measured, forces = -1.0, []
    for _ in range(200):  # the error factor is -0.9 (2.8) or -1.1 (3.2) per sample
        f_ap, _ = feedforward.step(
            flexion_deg=30.0,
            reference_ap_mm=-1.0,
            reference_ie_deg=0.0,
            measured_ap_mm=measured,
            measured_ie_deg=0.0,
        )
        # A linear plant accepts any force: the loop's own dynamics, unclipped.
        measured = -2.0 * f_ap / soft.ap_stiffness_n_per_mm
        forces.append(f_ap)
    swing = np.abs(np.diff(forces))
    assert (swing[-1] < 1e-6 * swing[0]) == stable
    assert (swing[-1] > swing[0]) == (not stable)


#: Flexion x external load x PAM forces over the knee's range and the PAMs' (N, N*mm, N).
GRID = np.meshgrid(
    np.concatenate([np.arange(0.0, 3.0, 0.25), np.arange(3.0, 90.1, 1.7)]),  # off the 1 deg grid
    np.linspace(-100.0, 100.0, 7),
    np.linspace(-5000.0, 5000.0, 7),
    [0.0, 40.0, 80.0],
    [0.0, 80.0],
    indexing="ij",
)


def test_fine_identification_keeps_the_loop_gain_below_its_limit_at_every_flexion_and_load() -> (
    None
):
    from kneebrace.model import default_plant

    plant, _ = default_plant()
    fine = loop_gain(identify_patient_inverse_plant(plant), plant, *GRID)
    thesis = loop_gain(identify_patient_inverse_plant(plant, variant="thesis"), plant, *GRID)
    limit = relaxation_stability_limit(0.5)
    assert fine[..., 0, 0].max() < limit and fine[..., 1, 1].max() < limit
    assert iteration_spectral_radius(fine, 0.5).max() < 0.9
    # The thesis's tables (fitted angles only, extrapolated linearly) fail the same check: IE
    # between 0 and 30 deg, where the 0 deg curve is nearly rigid, and both DOFs under load.
    assert thesis[..., 1, 1].max() > 100.0 and thesis[..., 0, 0].max() > limit
    assert iteration_spectral_radius(thesis, 0.5).max() > 10.0
    unloaded = loop_gain(
        identify_patient_inverse_plant(plant, variant="thesis"),
        plant,
        np.arange(3.0, 28.1),
        0.0,
        0.0,
        20.0,
        20.0,
    )
    assert np.all(unloaded[:, 1, 1] > limit)


def _run_loop(
    relaxation: float, samples: int = 40, extrapolation: Extrapolation = "linear"
) -> np.ndarray:
    """Closed loop of Eq. 4.1 alone on the static plant with a constant external load."""
    tables = identify_inverse_plant(PLANT, extrapolation=extrapolation)
    feedforward = InversePlantFeedforward(tables, relaxation=relaxation)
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
    # Held tables: no pull holds the unloaded knee anterior of x(0) = 0, so f(x) = 0 there;
    # x(10) = 1 mm -> F = f(-2) - 0 = 10 N.
    assert_close(_run_loop(0.5, extrapolation="hold")[-5:], np.full(5, 10.0), atol=1e-9)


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
    rng = np.random.default_rng(5)
    x = rng.uniform(-15, 20, 300)
    flexion = rng.uniform(0, 90, 300)
    for extrapolation, between in (("hold", "displacement"), ("linear", "force")):
        tables = identify_inverse_plant(plant, extrapolation=extrapolation, between_angles=between)
        pairs = list(zip(x, flexion, strict=True))
        scalar_ap = [tables.force_component_scalar("ap", a, b) for a, b in pairs]
        scalar_ie = [tables.force_component_scalar("ie", a, b) for a, b in pairs]
        assert_close(scalar_ap, tables.f_ap(x, flexion), atol=1e-9)
        assert_close(scalar_ie, tables.g_ie(x, flexion), atol=1e-9)


def test_scalar_differences_are_eq_4_1_on_the_tables() -> None:
    from kneebrace.model import default_plant

    plant, _ = default_plant()
    tables = identify_inverse_plant(plant, flexion_deg=(0.0, 1.0, 30.0, 60.0, 90.0))
    rng = np.random.default_rng(9)
    for _ in range(100):
        ref, meas, flexion = rng.uniform(-15, 20), rng.uniform(-15, 20), rng.uniform(0, 90)
        for dof, table in (("ap", tables.f_ap), ("ie", tables.g_ie)):
            expected = float(table(ref, flexion) - table(meas, flexion))
            got = tables.force_differences_scalar(dof, ref, meas, flexion)
            assert_close(got, expected, atol=1e-9)


def test_displacement_blend_is_the_inverse_of_the_blended_sweep() -> None:
    """Between two angles the default tables return the force whose blended displacement is
    the one asked for (analytic: the blend of the two sweeps at that force)."""
    from kneebrace.model import default_plant

    plant, _ = default_plant()
    tables = identify_inverse_plant(plant, flexion_deg=(0.0, 1.0), between_angles="displacement")
    w = 0.37
    for dof, xs, ys, inverse in (
        ("ap", tables.ap_displacement_mm, tables.ap_force_component_n, tables.f_ap),
        ("ie", tables.ie_rotation_deg, tables.ie_force_component_n, tables.g_ie),
    ):
        blended = (1.0 - w) * xs[0] + w * xs[1]
        assert_close(inverse(blended, w), ys[0], atol=1e-9, err_msg=dof)
        scalar = [tables.force_component_scalar(dof, float(v), w) for v in blended]
        assert_close(scalar, ys[0], atol=1e-9, err_msg=dof)
    with pytest.raises(ValueError, match="same force components"):
        dataclasses.replace(tables, ap_force_component_n=tables.ap_force_component_n * [[1], [2]])


def test_extended_ap_sweep_inverts_the_linear_brace_beyond_the_pam_range() -> None:
    """A virtual push anteriorly (the external load equal to the brace's force) and larger
    PAM forces posteriorly: on the linear plant f(x) = -5 x out to +-240 N of AP component."""
    tables = identify_inverse_plant(PLANT, extend_to_n=240.0, extrapolation="hold")
    x = np.linspace(-48.0, 48.0, 13)  # x = -2 a / 10 for a in [-240, 240]
    assert_close(tables.f_ap(x, 20.0), -5.0 * x, atol=1e-6)
    assert_close(tables.f_ap([60.0, -60.0], 20.0), [-240.0, 240.0], atol=1e-6)  # held beyond
    assert_close(tables.g_ie([-10.0, 10.0], 20.0), [-80.0, 80.0], atol=1e-9)  # IE not extended
    with pytest.raises(ValueError, match="extend_to_n"):
        identify_inverse_plant(PLANT, extend_to_n=50.0)
