"""The thesis's qualitative findings (Ch. 5-6) as claims checked on our model.

Why a claim holds or does not on our model is prose beside the report template,
``kneebrace/data/experiments/claims/<claim>.holds.md`` and ``<claim>.fails.md``.
"""

from __future__ import annotations

from kneebrace.conventions import Dof
from kneebrace.experiments.chapter5 import EXPERIMENTS, GAMMAS, SLEW_RATES_NMAX_PER_S
from kneebrace.experiments.results import RunResult

__all__ = [
    "check_claims",
    "result_of",
]


def result_of(results: dict[str, RunResult], key: str) -> RunResult:
    """The result of the registered run ``key`` (also where it is an alias of another run)."""
    return results[EXPERIMENTS.canonical(key)]


def check_claims(results: dict[str, RunResult]) -> dict[str, dict[str, object]]:
    """Each finding by name: whether it holds on ``results`` and the numbers that decide it."""

    def rec(key: str, dof: Dof = "ap", *, first: bool = False) -> float:
        return result_of(results, key).recovery(dof, first=first)

    slew = [rec(f"slew_{s:g}") for s in SLEW_RATES_NMAX_PER_S]
    gamma_ie_chatter = {
        g: result_of(results, f"gamma_ie_{g:g}").chatter["ie_excess_step_deg"] for g in GAMMAS
    }
    gamma_ie_recovery = {g: rec(f"gamma_ie_{g:g}", "ie") for g in GAMMAS}
    learning = {
        key: (rec(key, first=True), rec(key))
        for key in ("ilc_only_r1", "inverse_plant_r1", "gait_r1")
    }
    r1 = {"ap": rec("ilc_only_r1"), "ie": rec("ilc_only_r1", "ie")}
    r0 = {"ap": rec("ilc_only_r0"), "ie": rec("ilc_only_r0", "ie")}
    claims = {
        "learning_raises_recovery": {
            "holds": all(last > first for first, last in learning.values()),
            "evidence": {
                k: {"first_2s_ap": f, "last_2s_ap": la} for k, (f, la) in learning.items()
            },
        },
        "r1_more_ap_less_ie_than_r0": {
            "holds": r1["ap"] > r0["ap"] and r1["ie"] < r0["ie"],
            "evidence": {"r1": r1, "r0": r0},
        },
        "inverse_plant_raises_final_recovery_at_r1": {
            "holds": rec("inverse_plant_r1") > r1["ap"],
            "evidence": {"ilc_only_ap": r1["ap"], "with_inverse_plant_ap": rec("inverse_plant_r1")},
        },
        "slower_pams_lower_ap_recovery": {
            "holds": bool(slew[0] < slew[-1]),
            "evidence": dict(zip((f"{s:g}" for s in SLEW_RATES_NMAX_PER_S), slew, strict=True)),
        },
        "large_gamma_ie_oscillates": {
            "holds": bool(gamma_ie_chatter[8.0] > 2.0 * max(gamma_ie_chatter[1.0], 1e-3)),
            "evidence": {
                "ie_excess_step_deg": {f"{g:g}": v for g, v in gamma_ie_chatter.items()},
                "recovery_ie_pct": {f"{g:g}": v for g, v in gamma_ie_recovery.items()},
            },
        },
    }
    return claims
