"""Figures of a run, in the style of thesis Figs. 5.1-5.9, for every interface.

The CLI (``kneebrace simulate --out``), the Chapter 5 report, the dashboard's exported report and
a notebook all use these functions. Each draws on :class:`matplotlib.figure.Figure` (never
``pyplot``, never a global backend switch, so importing this module leaves a notebook's backend
alone), accepts ``axes=`` to draw into a figure of the caller's, and returns the figure.
:data:`COLOURS` are the colours the dashboard's plots use too.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Final

import numpy as np
import pandas as pd
from matplotlib.axes import Axes
from matplotlib.figure import Figure

__all__ = [
    "COLOURS",
    "plot_forces",
    "plot_motion",
    "plot_recovery_per_cycle",
    "plot_sweep",
    "save_figure",
]

#: One colour per trace, shared with the dashboard (CSS colour names / hex).
COLOURS: Final[dict[str, str]] = {
    "intact": "#2ca02c",  # healthy knee: the target
    "deficient": "#d62728",  # injured knee without brace
    "braced": "#1f77b4",  # injured knee with brace
    "medial": "#9467bd",
    "lateral": "#ff7f0e",
    "ap": "#1f77b4",
    "ie": "#17becf",
}
#: Human labels of the three knees.
KNEE_LABELS: Final = {
    "intact": "healthy knee (ACL intact, target)",
    "deficient": "injured knee, no brace",
    "braced": "injured knee with brace",
}


def _axes(axes: Sequence[Axes] | None, rows: int, figsize: tuple[float, float]) -> list[Axes]:
    if axes is not None:
        if len(axes) != rows:
            raise ValueError(f"need {rows} axes, got {len(axes)}")
        return list(axes)
    fig = Figure(figsize=figsize)
    return list(np.atleast_1d(fig.subplots(rows, 1, sharex=True)))


def _finish(ax_list: list[Axes], title: str) -> Figure:
    fig = ax_list[0].get_figure()
    assert isinstance(fig, Figure)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig


def plot_motion(
    series: pd.DataFrame | Mapping[str, Any],
    *,
    title: str = "",
    axes: Sequence[Axes] | None = None,
) -> Figure:
    """AP (mm) and IE (deg) motion of the healthy, injured and braced knee against time.

    ``series`` has ``time_s`` and ``{intact,deficient,braced}_{ap_mm,ie_deg}`` columns (a
    :class:`~kneebrace.simulation.SimulationResult` series or a live run's history). The healthy
    target is drawn last, dashed, so it stays visible where the braced knee reaches it.
    """
    ax_list = _axes(axes, 2, (10, 6))
    t = np.asarray(series["time_s"])
    for ax, dof, unit, label in (
        (ax_list[0], "ap", "mm", "anterior-posterior shift (anterior +)"),
        (ax_list[1], "ie", "deg", "internal-external rotation (internal +)"),
    ):
        for knee in ("deficient", "braced", "intact"):
            ax.plot(
                t,
                np.asarray(series[f"{knee}_{dof}_{unit}"]),
                color=COLOURS[knee],
                lw=1.0,
                ls="--" if knee == "intact" else "-",
                label=KNEE_LABELS[knee],
            )
        ax.set_ylabel(f"{label} [{unit}]")
        ax.grid(alpha=0.3)
    ax_list[0].legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    ax_list[-1].set_xlabel("time [s]")
    return _finish(ax_list, title)


def plot_forces(
    series: pd.DataFrame | Mapping[str, Any],
    *,
    title: str = "",
    axes: Sequence[Axes] | None = None,
    medial: str = "medial_n",
    lateral: str = "lateral_n",
) -> Figure:
    """Medial and lateral PAM forces with their average (AP) and difference (IE), N."""
    ax_list = _axes(axes, 2, (10, 6))
    t = np.asarray(series["time_s"])
    f_m, f_l = np.asarray(series[medial]), np.asarray(series[lateral])
    ax_list[0].plot(t, f_m, color=COLOURS["medial"], lw=1.0, label="medial PAM")
    ax_list[0].plot(t, f_l, color=COLOURS["lateral"], lw=1.0, label="lateral PAM")
    ax_list[0].plot(t, (f_m + f_l) / 2, color="k", lw=0.8, ls="--", label="average (AP)")
    ax_list[0].set_ylabel("force [N]")
    ax_list[0].legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    ax_list[1].plot(t, f_m - f_l, color="tab:brown", lw=1.0, label="medial - lateral (IE)")
    ax_list[1].set_ylabel("difference [N]")
    ax_list[1].set_xlabel("time [s]")
    ax_list[1].legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    for ax in ax_list:
        ax.grid(alpha=0.3)
    return _finish(ax_list, title)


def plot_recovery_per_cycle(
    cycles: Sequence[int],
    recovery_ap_pct: Sequence[float | None],
    recovery_ie_pct: Sequence[float | None],
    *,
    title: str = "",
    ax: Axes | None = None,
) -> Figure:
    """Recovery (Eq. 5.1) per gait cycle, with the 0 % (no brace) and 100 % (healthy) lines."""
    ax_list = _axes(None if ax is None else [ax], 1, (10, 3.5))
    a = ax_list[0]

    def values(v: Sequence[float | None]) -> np.ndarray:
        return np.array([np.nan if x is None else x for x in v], dtype=float)

    a.axhline(100.0, color=COLOURS["intact"], lw=0.8, ls="--", label="100 %: like the healthy knee")
    a.axhline(0.0, color=COLOURS["deficient"], lw=0.8, ls="--", label="0 %: like no brace")
    a.plot(cycles, values(recovery_ap_pct), "o-", ms=3, color=COLOURS["ap"], label="AP shift")
    a.plot(cycles, values(recovery_ie_pct), "o-", ms=3, color=COLOURS["ie"], label="IE rotation")
    a.set_xlabel("gait cycle")
    a.set_ylabel("recovery [%]")
    a.grid(alpha=0.3)
    a.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    return _finish(ax_list, title)


def plot_sweep(
    values: Sequence[float],
    results: Mapping[str, Sequence[float]],
    *,
    xlabel: str,
    title: str = "",
    ax: Axes | None = None,
) -> Figure:
    """Recovery (%) against a swept parameter (thesis Figs. 5.3, 5.6, 5.9)."""
    ax_list = _axes(None if ax is None else [ax], 1, (6, 4))
    a = ax_list[0]
    for label, ys in results.items():
        a.plot(values, ys, marker="o", label=label)
    a.set_xlabel(xlabel)
    a.set_ylabel("recovery over the last 2 s [%]")
    a.grid(alpha=0.3)
    a.legend(fontsize=8)
    return _finish(ax_list, title)


def save_figure(fig: Figure, path: Path, *, dpi: int = 110) -> Path:
    """Write ``fig`` (PNG, PDF or SVG by the file ending) and return ``path``."""
    fig.savefig(path, dpi=dpi, bbox_inches="tight")
    return path
