"""Where the knee model extrapolates, and how much of a run did: stated once for every summary.

Three load ranges per degree of freedom (AP force N, IE torque N*mm), innermost first:

1. the **measured range**: the loads of the laxity data the knees were fitted to (the cadaver
   C926B_R: AP -99.8..+99.8 N, IE -5 159.7..+5 159.7 N*mm; an uploaded knee: its own data).
   :meth:`kneebrace.plant.KneeBracePlant.measured_load_range` gives it for a plant. Beyond it
   every laxity curve is its end stiffness continued (constant compliance: monotone, C1;
   ``kneebrace.laxity.curve``);
2. the **thesis's operating range**, +-400 N / +-12 500 N*mm (Sec. 3.6.2, 3.7): the thesis
   checked that extrapolation up to there and refused more. The normative gait stays inside it
   up to 87.5 kg;
3. the **hard limit**, +-800 N / +-25 000 N*mm (:data:`kneebrace.conventions.LOAD_HARD_LIMIT`,
   our choice, ``docs/model.md``): external loads beyond it are refused
   (:func:`kneebrace.plant.check_operating_range`).

A sample is **extrapolated** when any laxity curve of it is evaluated outside the measured
range: the healthy and the injured knee at the external load, the braced knee at the external
plus the brace load (the loads of the converged Newton evaluation). The compiled loop counts
these samples (:mod:`kneebrace.kernel.loop`); :class:`ExtrapolationCount` is what a run's
summary, a REST result, the dashboard and the reports show.

>>> count = ExtrapolationCount(samples=200, extrapolated_samples=50, beyond_thesis_range_samples=0)
>>> count.notice()
'outside the measured cadaver range: 25 % of samples, extrapolated'
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from kneebrace.conventions import AP_LOAD_LIMIT_N, IE_TORQUE_LIMIT_NMM

__all__ = [
    "ExtrapolationCount",
    "LoadRange",
    "beyond_thesis_range",
    "outside_load_range",
]

#: ``(lowest, highest)`` load of one degree of freedom (N or N*mm).
LoadRange = tuple[float, float]


def outside_load_range(
    ap_force_n: npt.ArrayLike,
    ie_torque_nmm: npt.ArrayLike,
    ap_range: LoadRange,
    ie_range: LoadRange,
) -> npt.NDArray[np.bool_]:
    """True where the AP force (N) or the IE torque (N*mm) lies outside its range (ends
    included in the range).

    >>> outside_load_range([0.0, 120.0], [0.0, 0.0], (-99.8, 99.8), (-5159.7, 5159.7)).tolist()
    [False, True]
    """
    ap = np.asarray(ap_force_n, dtype=float)
    ie = np.asarray(ie_torque_nmm, dtype=float)
    return (ap < ap_range[0]) | (ap > ap_range[1]) | (ie < ie_range[0]) | (ie > ie_range[1])


def beyond_thesis_range(
    ap_force_n: npt.ArrayLike, ie_torque_nmm: npt.ArrayLike
) -> npt.NDArray[np.bool_]:
    """True where an external load lies beyond the thesis's operating range (+-400 N,
    +-12 500 N*mm; Sec. 3.7), where the thesis would have refused it."""
    return outside_load_range(
        ap_force_n,
        ie_torque_nmm,
        (-AP_LOAD_LIMIT_N, AP_LOAD_LIMIT_N),
        (-IE_TORQUE_LIMIT_NMM, IE_TORQUE_LIMIT_NMM),
    )


@dataclass(frozen=True)
class ExtrapolationCount:
    """How many samples of a run the knee model extrapolated (see the module docstring).

    Attributes
    ----------
    samples:
        Samples counted, >= 0.
    extrapolated_samples:
        Samples with a laxity curve evaluated outside the measured range, in [0, samples].
    beyond_thesis_range_samples:
        Samples whose external load is beyond the thesis's operating range (+-400 N,
        +-12 500 N*mm), in [0, extrapolated_samples] when the measured range lies inside it.
    """

    samples: int
    extrapolated_samples: int
    beyond_thesis_range_samples: int

    def __post_init__(self) -> None:
        for name in ("extrapolated_samples", "beyond_thesis_range_samples"):
            value = getattr(self, name)
            if not 0 <= value <= self.samples:
                raise ValueError(f"{name} = {value} must be in [0, samples = {self.samples}]")

    @property
    def extrapolated_pct(self) -> float:
        """Extrapolated samples, % of :attr:`samples` (0 for no samples)."""
        return 100.0 * self.extrapolated_samples / self.samples if self.samples else 0.0

    @property
    def beyond_thesis_range_pct(self) -> float:
        """Samples beyond the thesis's operating range, % of :attr:`samples`."""
        return 100.0 * self.beyond_thesis_range_samples / self.samples if self.samples else 0.0

    def notice(self) -> str:
        """The plain-language line for clinicians, empty if nothing was extrapolated."""
        if not self.extrapolated_samples:
            return ""
        text = (
            f"outside the measured cadaver range: {_pct(self.extrapolated_pct)} % of samples, "
            "extrapolated"
        )
        if self.beyond_thesis_range_samples:
            text += (
                f" ({_pct(self.beyond_thesis_range_pct)} % beyond the loads the thesis "
                "simulated, \u00b1400 N and \u00b112.5 N\u00b7m)"
            )
        return text

    def __add__(self, other: ExtrapolationCount) -> ExtrapolationCount:
        return ExtrapolationCount(
            self.samples + other.samples,
            self.extrapolated_samples + other.extrapolated_samples,
            self.beyond_thesis_range_samples + other.beyond_thesis_range_samples,
        )

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: the counts, both percentages and the notice."""
        return {
            **asdict(self),
            "extrapolated_pct": self.extrapolated_pct,
            "beyond_thesis_range_pct": self.beyond_thesis_range_pct,
            "notice": self.notice(),
        }

    @classmethod
    def from_flags(
        cls,
        extrapolated: npt.ArrayLike,
        ap_force_n: npt.ArrayLike,
        ie_torque_nmm: npt.ArrayLike,
    ) -> ExtrapolationCount:
        """The count of per-sample ``extrapolated`` flags (the loop's ``extrapolated`` column)
        and external loads (N, N*mm) of the same samples."""
        flags = np.asarray(extrapolated, dtype=bool)
        return cls(
            samples=int(flags.size),
            extrapolated_samples=int(np.count_nonzero(flags)),
            beyond_thesis_range_samples=int(
                np.count_nonzero(beyond_thesis_range(ap_force_n, ie_torque_nmm))
            ),
        )


def _pct(value: float) -> str:
    """A percentage for people: whole numbers, but never 0 for a non-zero share."""
    if 0.0 < value < 1.0:
        return f"{value:.1f}"
    return f"{value:.0f}"
