"""Every experiment of thesis Chapter 5, registered once (:data:`EXPERIMENTS`).

The thesis's set-up (:data:`THESIS_SETTINGS`): ideal actuators and the unbounded ILC, 30 deg
discrete flexion or the normative gait. Experiments are registered in the order of the thesis's
sections; the report shows them in this order. Their prose lives in
``kneebrace/data/experiments/sections/<name>.md``.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import replace

from kneebrace.control.inverse_plant import InversePlantVariant
from kneebrace.experiments.registry import ExperimentRegistry, Run
from kneebrace.safety import MAX_SLEW_RATE_N_PER_S
from kneebrace.settings import BraceSettings

__all__ = [
    "EXPERIMENTS",
    "GAMMAS",
    "PERTURBATION",
    "PRIORITIES",
    "REPLICATES",
    "SENSITIVITY_RUNS",
    "SLEW_RATES_NMAX_PER_S",
    "THESIS_SETTINGS",
    "experiment_plan",
]

#: The experiments of Chapter 5, in the thesis's order.
EXPERIMENTS = ExperimentRegistry()

GAMMAS = (1.0, 2.0, 4.0, 6.0, 8.0)
PRIORITIES = (0.0, 0.25, 0.5, 0.75, 1.0)
SLEW_RATES_NMAX_PER_S = (1.0, 2.0, 4.0, 8.0, 16.0)

#: The thesis's Chapter 5 set-up: ideal actuators (the supervisor's 5120 N/s ceiling is the only
#: rate limit) and the unbounded ILC.
THESIS_SETTINGS = BraceSettings(
    controller="thesis", slew_rate_n_per_s=MAX_SLEW_RATE_N_PER_S, anti_windup=False
)
ILC_ONLY = THESIS_SETTINGS.replace(inverse_plant=False)
WITH_INVERSE_PLANT = THESIS_SETTINGS.replace(inverse_plant=True)

#: Relative size of the round-off-level load perturbation of sensitivity replicates.
PERTURBATION = 1e-12
#: Runs replicated with perturbed loads, and how many replicates each: the gait runs, with the
#: default inverse-plant identification and with the thesis's (:func:`inverse_plant_loop`).
SENSITIVITY_RUNS = ("gait_r1", "gait_r0", "gait_thesis_tables_r1", "gait_thesis_tables_r0")
REPLICATES = 2


@EXPERIMENTS.add("ilc_only", section="Sec. 5.2-5.3", title="ILC only at 30 deg")
def ilc_only() -> Iterator[Run]:
    """Sec. 5.2-5.3: the ILC alone at 30 deg, AP priority (Figs. 5.1/5.2) and IE (5.4/5.5)."""
    yield Run(
        "ilc_only_r1",
        30.0,
        ILC_ONLY.replace(priority_r=1.0),
        label="5.2 ILC only, r = 1",
        figure="ILC only, 30 deg, r = 1 (thesis Fig. 5.1/5.2)",
    )
    yield Run(
        "ilc_only_r0",
        30.0,
        ILC_ONLY.replace(priority_r=0.0),
        label="5.3 ILC only, r = 0",
        figure="ILC only, 30 deg, r = 0 (thesis Fig. 5.4/5.5)",
    )


@EXPERIMENTS.sweep(
    "gamma_ap",
    values=GAMMAS,
    section="Sec. 5.2",
    title="gamma_AP sweep (r = 1, ILC only; Fig. 5.3 left)",
    xlabel="gamma_AP [N/mm] (r = 1, ILC only)",
    figure="fig_5_3_gamma_ap.png",
)
def gamma_ap(gamma: float) -> Run:
    """Fig. 5.3 left: the AP learning gain, N/mm, at r = 1."""
    return Run(
        f"gamma_ap_{gamma:g}", 30.0, ILC_ONLY.replace(priority_r=1.0, gamma_ap_n_per_mm=gamma)
    )


@EXPERIMENTS.sweep(
    "gamma_ie",
    values=GAMMAS,
    section="Sec. 5.2",
    title="gamma_IE sweep (r = 0, ILC only; Fig. 5.3 right)",
    xlabel="gamma_IE [N/deg] (r = 0, ILC only)",
    figure="fig_5_3_gamma_ie.png",
)
def gamma_ie(gamma: float) -> Run:
    """Fig. 5.3 right: the IE learning gain, N/deg, at r = 0."""
    return Run(
        f"gamma_ie_{gamma:g}", 30.0, ILC_ONLY.replace(priority_r=0.0, gamma_ie_n_per_deg=gamma)
    )


@EXPERIMENTS.sweep(
    "priority",
    values=PRIORITIES,
    section="Sec. 5.3",
    title="r sweep (ILC only; Fig. 5.6)",
    xlabel="AP-IE priority r (ILC only)",
    figure="fig_5_6_priority.png",
)
def priority(r: float) -> Run:
    """Fig. 5.6: the AP-IE priority r of the saturation handler (Appendix E)."""
    return Run(f"priority_{r:g}", 30.0, ILC_ONLY.replace(priority_r=r))


@EXPERIMENTS.add("inverse_plant", section="Sec. 5.4", title="Inverse plant + ILC at 30 deg")
def inverse_plant() -> Iterator[Run]:
    """Sec. 5.4: the inverse-plant feedforward added to the ILC (Figs. 5.7/5.8)."""
    yield Run(
        "inverse_plant_r1",
        30.0,
        WITH_INVERSE_PLANT.replace(priority_r=1.0),
        label="5.4 inverse plant, r = 1",
        figure="Inverse plant + ILC, 30 deg, r = 1 (thesis Fig. 5.7/5.8)",
    )
    yield Run(
        "inverse_plant_r0",
        30.0,
        WITH_INVERSE_PLANT.replace(priority_r=0.0),
        label="5.4 inverse plant, r = 0",
    )


@EXPERIMENTS.add(
    "literal_inverse_plant",
    section="Sec. 5.4, Eq. 4.1",
    title="The literal one-sample Eq. 4.1",
    table="force_steps",
)
def literal_inverse_plant() -> Iterator[Run]:
    """Eq. 4.1 as printed (alpha = 1) beside the relaxed form we run (docs/controller.md)."""
    yield replace(EXPERIMENTS.run("inverse_plant_r1"), label="relaxed (alpha = 0.5)")
    yield Run(
        "inverse_plant_literal_r1",
        30.0,
        WITH_INVERSE_PLANT,
        relaxation=1.0,
        label="literal (alpha = 1)",
        figure="Literal Eq. 4.1 (alpha = 1), 30 deg, r = 1",
    )


@EXPERIMENTS.sweep(
    "slew",
    values=SLEW_RATES_NMAX_PER_S,
    section="Sec. 5.5",
    title="slew-rate sweep in N_max/s (inverse plant, r = 1; Fig. 5.9)",
    xlabel="slew rate [N_max/s] (inverse plant, r = 1)",
    figure="fig_5_9.png",
)
def slew(rate_nmax_per_s: float) -> Run:
    """Fig. 5.9: slower PAMs, the slew rate in N_max/s."""
    return Run(
        f"slew_{rate_nmax_per_s:g}",
        30.0,
        WITH_INVERSE_PLANT.replace(priority_r=1.0),
        slew_rate_nmax_per_s=rate_nmax_per_s,
    )


@EXPERIMENTS.add(
    "gait",
    section="Sec. 5.6",
    title="Table 5.1: gait, first and last 2 strides (thesis: 2 s)",
    table="windows",
)
def gait() -> Iterator[Run]:
    """Sec. 5.6, Table 5.1: the normative gait at AP and IE priority (Figs. 5.10/5.11)."""
    yield Run(
        "gait_r1",
        "gait",
        WITH_INVERSE_PLANT.replace(priority_r=1.0),
        label="5.6 gait, r = 1",
        figure="Gait, r = 1 (thesis Fig. 5.10)",
    )
    yield Run(
        "gait_r0",
        "gait",
        WITH_INVERSE_PLANT.replace(priority_r=0.0),
        label="5.6 gait, r = 0",
        figure="Gait, r = 0 (thesis Fig. 5.11)",
    )


@EXPERIMENTS.add(
    "inverse_plant_loop",
    section="ours",
    title="The inverse-plant loop in gait: fine identification vs the thesis's",
    table="force_steps",
)
def inverse_plant_loop() -> Iterator[Run]:
    """Ours: the gait runs with the inverse plant identified as by default (every 1 deg,
    :func:`kneebrace.loop.identify_patient_inverse_plant`) and at the knee's fitted angles only,
    extrapolated linearly (the thesis's set-up), at r = 1, 0.5, 0."""
    variants: tuple[tuple[InversePlantVariant, str], ...] = (
        ("fine", "every 1 deg"),
        ("thesis", "thesis's 0/30/60/90 deg"),
    )
    for variant, name in variants:
        for r in (1.0, 0.5, 0.0):
            key = f"gait_r{r:g}" if variant == "fine" else f"gait_thesis_tables_r{r:g}"
            yield Run(
                key,
                "gait",
                WITH_INVERSE_PLANT.replace(priority_r=r),
                inverse_plant_identification=variant,
                label=f"{name}, r = {r:g}",
            )


@EXPERIMENTS.add(
    "sensitivity",
    section="ours",
    title="Round-off sensitivity of the gait runs",
    table="replicates",
)
def sensitivity() -> Iterator[Run]:
    """Ours: each gait run, then its replicates with round-off-level load noise (the table
    reads them in this order)."""
    for key in SENSITIVITY_RUNS:
        base = EXPERIMENTS.run(key)
        yield base
        for seed in range(1, REPLICATES + 1):
            yield replace(base, key=f"{key}_rep{seed}", figure=None, perturbation_seed=seed)


@EXPERIMENTS.add(
    "chatter", section="Sec. 5.2", title="Where the fixed-gain ILC chatters", table="chatter"
)
def chatter() -> Iterator[Run]:
    """Where the learned signal zig-zags, for the runs the claims and docs/controller.md cite."""
    for key in ("ilc_only_r1", "gamma_ap_8", "gamma_ie_8", "inverse_plant_r1", "gait_r1"):
        yield EXPERIMENTS.run(key)


def experiment_plan() -> list[Run]:
    """Every run of Chapter 5, each once (runs shared between experiments are not repeated)."""
    return EXPERIMENTS.plan()
