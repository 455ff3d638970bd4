"""Recovery judged in words: how the braced knee compares with the healthy and the injured knee.

The dashboard's status line and the clinical report say what a recovery percentage (Eq. 5.1,
:mod:`kneebrace.metrics`) means and, where it is poor, the likely cause, measured from the
samples of the cycle it was computed on:

* ``overcorrected``: the brace pulls the knee past the healthy knee's motion, on average to the
  other side of it by at least :data:`OVERCORRECTED_RATIO` of the injury's offset (AP: the
  shin bone is pulled back further than in the healthy knee). On the demo patient at r = 0.5
  the mean AP offset from the healthy knee is -0.43 mm against +0.42 mm without the brace,
  with the lateral PAM at 80 N for about a fifth of the cycle;
* ``force_limit``: a PAM sits at its force limit for a noticeable share of the cycle, so the
  brace cannot pull harder where it would have to;
* ``priority``: the AP-IE priority gives (nearly) all of the brace's force to the other degree
  of freedom. With r = 1 the saturation handler (thesis Appendix E) drops the IE correction
  whenever it would change the AP pull, so the IE motion stays as without the brace: on the
  demo patient the IE recovery is the same with the IE learning gain at 0 as at 1;
* ``learning``: fewer than :data:`SETTLING_CYCLES` cycles since the last change (the ILC is
  still learning); ``no_learning``: both learning gains are 0;
* ``safety_fault``: the safety supervisor latched a fault and ramped the PAMs to 0 N.

Bands of recovery (percent): at least 80 "close to the healthy knee", 30-80 "partly
corrected", 5-30 "slightly better than without the brace", -5 to 5 "about the same as without
the brace", below -5 "worse than without the brace".
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Final, Literal

import numpy as np
import numpy.typing as npt

from kneebrace.settings import BraceSettings

__all__ = [
    "DOF_NAMES",
    "SETTLING_CYCLES",
    "RecoveryVerdict",
    "judge_cycle",
    "recovery_band",
]

Band = Literal["close", "partial", "slight", "none", "worse", "unknown"]
Cause = Literal[
    "overcorrected", "force_limit", "priority", "learning", "no_learning", "safety_fault"
]

#: Plain names of the degrees of freedom (conventions: AP + anterior, IE + internal).
DOF_NAMES: Final = {
    "ap": "Forward shift of the shin bone (AP)",
    "ie": "Rotation of the shin bone (IE)",
}
#: Cycles after a change during which a low recovery is put down to learning.
SETTLING_CYCLES: Final = 3
#: Share of a cycle a PAM must sit at its limit to count as held back by it.
FORCE_LIMIT_SHARE: Final = 0.05
#: Mean braced-minus-healthy offset, as a share of the injured knee's offset and on the other
#: side of the healthy knee, from which the brace counts as pulling past the healthy knee.
OVERCORRECTED_RATIO: Final = 0.25
#: Priority r at or above which IE is called given up for AP (and at or below which AP is).
PRIORITY_EXTREME: Final = 0.95

_BANDS: Final[tuple[tuple[float, Band, str], ...]] = (
    (80.0, "close", "moves close to the healthy knee"),
    (30.0, "partial", "partly corrected towards the healthy knee"),
    (5.0, "slight", "slightly better than without the brace"),
    (-5.0, "none", "about the same as without the brace"),
    (-np.inf, "worse", "WORSE than without the brace"),
)

_CAUSE_TEXT: Final[dict[Cause, str]] = {
    "overcorrected": "the brace pulls past the healthy knee's motion (over-correction)",
    "force_limit": "an artificial muscle is at its force limit for {share:.0f} % of the step",
    "priority": "the priority setting {gives} the brace's force {to} the {other}",
    "learning": "the brace is still learning ({cycles} of {settling} steps since the last change)",
    "no_learning": "learning is switched off (both learning speeds are 0)",
    "safety_fault": "a safety fault released the artificial muscles",
}

_ADVICE: Final[dict[tuple[str, Cause], str]] = {
    ("ap", "overcorrected"): "raise the priority towards 1 (forward shift first)",
    ("ap", "force_limit"): "raise the priority towards 1 (forward shift first)",
    ("ap", "priority"): "raise the priority above 0 to correct the forward shift",
    ("ie", "priority"): "lower the priority below 1 to trade some forward-shift control for "
    "rotation",
    ("ie", "overcorrected"): "lower the rotation learning speed",
}


@dataclass(frozen=True)
class RecoveryVerdict:
    """One degree of freedom's recovery of one gait cycle, in words.

    Attributes
    ----------
    dof:
        ``"ap"`` or ``"ie"``.
    recovery_pct:
        Eq. 5.1 in percent (None where the injury does not show in this cycle).
    band:
        ``close`` (>= 80 %), ``partial`` (30-80), ``slight`` (5-30), ``none`` (-5 to 5),
        ``worse`` (< -5), ``unknown`` (no recovery).
    causes:
        Likely causes of a recovery below 30 %, most specific first (see the module docstring).
    text:
        One sentence for people: the degree of freedom, the band, the percentage, the causes and
        what to try.
    """

    dof: str
    recovery_pct: float | None
    band: Band
    causes: tuple[Cause, ...]
    text: str

    @property
    def worse_than_no_brace(self) -> bool:
        return self.band == "worse"


def recovery_band(recovery_pct: float | None) -> tuple[Band, str]:
    """The band of a recovery and its words.

    >>> recovery_band(84.6)
    ('close', 'moves close to the healthy knee')
    >>> recovery_band(-19.7)[0]
    'worse'
    """
    if recovery_pct is None or not np.isfinite(recovery_pct):
        return "unknown", "not measurable (the injured knee moves like the healthy one here)"
    for low, band, words in _BANDS:
        if recovery_pct >= low:
            return band, words
    raise AssertionError("unreachable: the last band has no lower bound")


def judge_cycle(
    *,
    recovery_ap_pct: float | None,
    recovery_ie_pct: float | None,
    samples: Mapping[str, npt.ArrayLike],
    settings: BraceSettings,
    cycles_since_change: int,
    fault_latched: bool = False,
) -> tuple[RecoveryVerdict, RecoveryVerdict]:
    """AP and IE verdicts of one completed gait cycle.

    Parameters
    ----------
    recovery_ap_pct, recovery_ie_pct:
        Eq. 5.1 of the cycle (:class:`kneebrace.metrics.CycleRecovery`), percent.
    samples:
        The cycle's samples: ``intact_ap_mm``, ``deficient_ap_mm``, ``braced_ap_mm``,
        ``intact_ie_deg``, ``deficient_ie_deg``, ``braced_ie_deg``, ``f_medial_n``,
        ``f_lateral_n`` (``kneebrace.live.LiveRun.history``).
    settings:
        The settings the cycle ran with.
    cycles_since_change:
        Completed cycles since the last settings change (or the start).
    fault_latched:
        True if the safety supervisor holds a fault.
    """
    arrays = {k: np.asarray(v, dtype=np.float64) for k, v in samples.items()}
    forces = np.concatenate([arrays["f_medial_n"], arrays["f_lateral_n"]])
    at_limit_pct = 100.0 * float(
        max(
            np.mean(arrays["f_medial_n"] >= settings.f_max_n - 0.5),
            np.mean(arrays["f_lateral_n"] >= settings.f_max_n - 0.5),
        )
        if forces.size
        else 0.0
    )
    verdicts = []
    for dof, recovery, unit in (
        ("ap", recovery_ap_pct, "mm"),
        ("ie", recovery_ie_pct, "deg"),
    ):
        band, words = recovery_band(recovery)
        causes: list[Cause] = []
        if band in ("slight", "none", "worse"):
            causes = _causes(
                dof,
                arrays[f"intact_{dof}_{unit}"],
                arrays[f"deficient_{dof}_{unit}"],
                arrays[f"braced_{dof}_{unit}"],
                settings=settings,
                at_limit_pct=at_limit_pct,
                cycles_since_change=cycles_since_change,
                fault_latched=fault_latched,
            )
        verdicts.append(
            _verdict(
                dof,
                recovery,
                band,
                words,
                tuple(causes),
                at_limit_pct,
                cycles_since_change,
                settings.priority_r,
            )
        )
    return verdicts[0], verdicts[1]


def _causes(
    dof: str,
    intact: npt.NDArray[np.float64],
    deficient: npt.NDArray[np.float64],
    braced: npt.NDArray[np.float64],
    *,
    settings: BraceSettings,
    at_limit_pct: float,
    cycles_since_change: int,
    fault_latched: bool,
) -> list[Cause]:
    causes: list[Cause] = []
    if fault_latched:
        causes.append("safety_fault")
    if settings.gamma_ap_n_per_mm == 0.0 and settings.gamma_ie_n_per_deg == 0.0:
        causes.append("no_learning")
    if cycles_since_change < SETTLING_CYCLES:
        causes.append("learning")
    injury = float(np.mean(deficient - intact)) if intact.size else 0.0
    if injury != 0.0 and float(np.mean(braced - intact)) / injury < -OVERCORRECTED_RATIO:
        causes.append("overcorrected")
    if at_limit_pct >= 100.0 * FORCE_LIMIT_SHARE:
        causes.append("force_limit")
    r = settings.priority_r
    if (dof == "ie" and r >= PRIORITY_EXTREME) or (dof == "ap" and r <= 1.0 - PRIORITY_EXTREME):
        causes.append("priority")
    elif dof == "ap" and r < 1.0 and ("overcorrected" in causes or "force_limit" in causes):
        causes.append("priority")  # force shared with IE is what pulls AP past the healthy knee
    return causes


def _verdict(
    dof: str,
    recovery: float | None,
    band: Band,
    words: str,
    causes: tuple[Cause, ...],
    at_limit_pct: float,
    cycles_since_change: int,
    priority_r: float,
) -> RecoveryVerdict:
    pct = "" if recovery is None else f" ({recovery:.0f} %)"
    text = f"{DOF_NAMES[dof]}: {words}{pct}."
    if causes:
        other = "rotation" if dof == "ap" else "forward shift"
        extreme = priority_r >= PRIORITY_EXTREME or priority_r <= 1.0 - PRIORITY_EXTREME
        reasons = [
            _CAUSE_TEXT[c].format(
                share=at_limit_pct,
                other=other,
                gives="gives" if extreme else "shares",
                to="to" if extreme else "with",
                cycles=cycles_since_change,
                settling=SETTLING_CYCLES,
            )
            for c in causes
        ]
        text += " Likely cause: " + "; ".join(reasons) + "."
        advice = next((_ADVICE[(dof, c)] for c in causes if (dof, c) in _ADVICE), None)
        if advice is not None and "learning" not in causes:
            text += f" Try: {advice}."
    return RecoveryVerdict(dof, recovery, band, causes, text)
