"""The plots and the summary table of a cohort study (:mod:`kneebrace.cohort.study`).

Figures are built on :class:`matplotlib.figure.Figure` (no global backend), one function each:
recovery per arm (violin with the box inside), recovery against the patient's laxity, and the
failure map (each patient at their laxity, marked by what went wrong).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

__all__ = [
    "arm_summary",
    "failure_map_figure",
    "recovery_distribution_figure",
    "recovery_vs_laxity_figure",
    "write_report",
]

_DOFS = (("ap", "AP recovery (%)"), ("ie", "IE recovery (%)"))


def arm_summary(table: pd.DataFrame) -> pd.DataFrame:
    """Per arm: patients, median and quartiles of recovery and % of oracle, failure counts."""
    rows = []
    for arm, group in table.groupby("arm", sort=False):
        row: dict[str, object] = {"arm": arm, "patients": len(group)}
        for dof in ("ap", "ie"):
            values = group[f"recovery_{dof}_pct"]
            row[f"recovery_{dof}_median_pct"] = values.median()
            row[f"recovery_{dof}_q25_pct"] = values.quantile(0.25)
            row[f"recovery_{dof}_q75_pct"] = values.quantile(0.75)
            row[f"pct_of_oracle_{dof}_median"] = group[f"pct_of_oracle_{dof}"].median()
        row["negative_recovery"] = int(group["negative_recovery"].sum())
        row["faults"] = int((group["fault"] != "").sum())
        row["errors"] = int((group["error"] != "").sum())
        row["strides_to_converge_median"] = group["strides_to_converge"].median()
        row["never_converged"] = int(group["strides_to_converge"].isna().sum())
        row["extrapolated_pct_median"] = group["extrapolated_pct"].median()
        rows.append(row)
    return pd.DataFrame(rows)


def recovery_distribution_figure(table: pd.DataFrame) -> Figure:
    """Violin and box plot of AP and IE recovery per arm."""
    arms = list(dict.fromkeys(table["arm"]))
    figure = Figure(figsize=(4 + 1.6 * len(arms), 4.5), layout="constrained")
    axes = figure.subplots(1, 2)
    for ax, (dof, label) in zip(axes, _DOFS, strict=True):
        data = [table.loc[table["arm"] == arm, f"recovery_{dof}_pct"].dropna() for arm in arms]
        positions = np.arange(1, len(arms) + 1)
        shown = [(p, d.to_numpy()) for p, d in zip(positions, data, strict=True) if len(d) > 1]
        if shown:
            ax.violinplot([d for _, d in shown], [p for p, _ in shown], showextrema=False)
        ax.boxplot(data, positions=positions, widths=0.15, showfliers=False)
        ax.set_xticks(positions, arms, rotation=20)
        ax.axhline(0.0, color="0.5", linewidth=0.8, linestyle="--")
        ax.set_ylabel(label)
    patients = table["patient_id"].nunique()
    figure.suptitle(f"Recovery over the last 2 complete strides, {patients} patients")
    return figure


def recovery_vs_laxity_figure(table: pd.DataFrame) -> Figure:
    """AP recovery against the anterior side-to-side difference, IE recovery against the
    internal-rotation increase, one colour per arm."""
    figure = Figure(figsize=(10, 4.5), layout="constrained")
    axes = figure.subplots(1, 2)
    laxity = (
        ("ap_side_to_side_mm", "anterior side-to-side difference, 30 deg 133 N (mm)"),
        ("ie_increase_deg", "internal-rotation increase, 30 deg 5 N*m (deg)"),
    )
    for ax, (dof, label), (column, xlabel) in zip(axes, _DOFS, laxity, strict=True):
        for arm, group in table.groupby("arm", sort=False):
            ax.scatter(group[column], group[f"recovery_{dof}_pct"], s=6, alpha=0.6, label=arm)
        ax.axhline(0.0, color="0.5", linewidth=0.8, linestyle="--")
        ax.set_xlabel(xlabel)
        ax.set_ylabel(label)
    axes[0].legend(markerscale=2, fontsize="small")
    return figure


def failure_map_figure(table: pd.DataFrame) -> Figure:
    """Each patient at (side-to-side difference, rotation increase), per arm, marked by the
    first thing that went wrong: an error, a fault, negative recovery, or none."""
    arms = list(dict.fromkeys(table["arm"]))
    figure = Figure(figsize=(4.5 * len(arms), 4.2), layout="constrained")
    axes = figure.subplots(1, len(arms), squeeze=False)[0]
    kinds = (
        ("error", "run error", "black", lambda g: g["error"] != ""),
        ("fault", "supervisor fault", "tab:purple", lambda g: g["fault"] != ""),
        ("ap", "AP recovery < 0", "tab:red", lambda g: g["recovery_ap_pct"] < 0),
        ("ie", "IE recovery < 0", "tab:orange", lambda g: g["recovery_ie_pct"] < 0),
    )
    for ax, arm in zip(axes, arms, strict=True):
        group = table[table["arm"] == arm]
        left = np.ones(len(group), dtype=bool)
        for _, label, colour, test in kinds:
            hit = test(group).to_numpy() & left
            left &= ~hit
            ax.scatter(
                group["ap_side_to_side_mm"][hit],
                group["ie_increase_deg"][hit],
                s=8,
                color=colour,
                label=f"{label} ({int(hit.sum())})",
            )
        ax.scatter(
            group["ap_side_to_side_mm"][left],
            group["ie_increase_deg"][left],
            s=8,
            color="tab:green",
            alpha=0.5,
            label=f"no failure ({int(left.sum())})",
        )
        ax.set_title(arm)
        ax.set_xlabel("anterior side-to-side difference (mm)")
        ax.set_ylabel("internal-rotation increase (deg)")
        ax.legend(fontsize="small")
    return figure


def write_report(table: pd.DataFrame, out: Path) -> list[Path]:
    """Write the study table (``results.csv``), the per-arm summary (``summary.csv``) and the
    three figures (PNG) into ``out``; returns the paths written."""
    out.mkdir(parents=True, exist_ok=True)
    written = [out / "results.csv", out / "summary.csv"]
    table.to_csv(written[0], index=False)
    arm_summary(table).to_csv(written[1], index=False)
    for name, make in (
        ("recovery_by_arm.png", recovery_distribution_figure),
        ("recovery_vs_laxity.png", recovery_vs_laxity_figure),
        ("failure_map.png", failure_map_figure),
    ):
        path = out / name
        make(table).savefig(path, dpi=110)
        written.append(path)
    return written
