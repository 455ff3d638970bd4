"""The thesis controller in closed loop on the cadaver knee: no chatter, no round-off
sensitivity with the default inverse-plant identification; the thesis's tables chatter."""

from __future__ import annotations

from dataclasses import replace
from functools import cache

import numpy as np
import pytest

from kneebrace.experiments.chapter5 import PERTURBATION, THESIS_SETTINGS
from kneebrace.gait import normative_gait
from kneebrace.metrics import ALTERNATION_THRESHOLD_N, sign_alternating_steps
from kneebrace.model import default_plant
from kneebrace.simulation import SimulationResult, simulate

PRIORITIES = (1.0, 0.5, 0.0)
#: The supervisor's ceiling (the thesis's ideal PAMs) and the clinician's default.
SLEW_RATES_N_PER_S = (5120.0, 1280.0)


@cache
def _run(
    flexion: str | float,
    priority_r: float,
    slew_rate_n_per_s: float,
    variant: str = "fine",
    seed: int | None = None,
) -> SimulationResult:
    plant, geometry = default_plant()
    gait = normative_gait(duration_s=6.6)  # 6 strides
    if seed is not None:
        noise = np.random.default_rng(seed).standard_normal(gait.n_samples)
        gait = replace(gait, ap_force_n=gait.ap_force_n * (1.0 + PERTURBATION * noise))
    settings = THESIS_SETTINGS.replace(
        priority_r=priority_r, slew_rate_n_per_s=slew_rate_n_per_s, inverse_plant=True
    )
    return simulate(
        plant=plant,
        geometry=geometry,
        gait=gait,
        flexion=flexion,
        settings=settings,
        with_oracle=False,
        inverse_plant_identification=variant,  # type: ignore[arg-type]
    )


def _alternating(result: SimulationResult) -> int:
    forces = result.series[["medial_n", "lateral_n"]].to_numpy()
    return int(sign_alternating_steps(forces, ALTERNATION_THRESHOLD_N).sum())


@pytest.mark.parametrize("slew", SLEW_RATES_N_PER_S)
@pytest.mark.parametrize("flexion", ["gait", 10.0, 60.0])
def test_no_sign_alternating_force_steps(flexion, slew) -> None:
    for r in PRIORITIES:
        assert _alternating(_run(flexion, r, slew)) == 0, f"r = {r}"


def test_the_thesis_tables_chatter_in_gait() -> None:
    """The check above fails on the thesis's identification: the PAM commands flip every
    sample at the slew ceiling over much of the gait cycle."""
    for r in PRIORITIES:
        chatter = _alternating(_run("gait", r, 5120.0, "thesis"))
        assert chatter > 200, f"r = {r}: {chatter}"


def _spread_pp(priority_r: float, variant: str) -> float:
    base = _run("gait", priority_r, 5120.0, variant).summary.last_window
    spread = 0.0
    for seed in (1, 2):
        rep = _run("gait", priority_r, 5120.0, variant, seed).summary.last_window
        spread = max(
            spread,
            abs(rep.recovery_ap_pct - base.recovery_ap_pct),
            abs(rep.recovery_ie_pct - base.recovery_ie_pct),
        )
    return spread


@pytest.mark.parametrize("r", PRIORITIES)
def test_round_off_level_load_changes_leave_the_recovery_unchanged(r) -> None:
    """Loads perturbed by a relative 1e-12 (1e-10 N): the recovery moves by < 1e-6 pp."""
    assert _spread_pp(r, "fine") < 1e-6


def test_the_thesis_tables_amplify_round_off() -> None:
    assert max(_spread_pp(r, "thesis") for r in PRIORITIES) > 0.1
