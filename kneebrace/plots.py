"""PNG figures in the style of thesis Figs. 5.1/5.2 (motion) and 5.2/5.8 (PAM forces)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only; never a window
import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402

MOTION_COLOURS = {"intact": "tab:green", "deficient": "tab:red", "braced": "tab:blue"}


def plot_motion(series: pd.DataFrame, path: Path, *, title: str = "") -> Path:
    """AP (mm) and IE (deg) motion of the intact, deficient and braced knee against time."""
    fig, axes = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    t = series["time_s"]
    for ax, dof, unit, label in (
        (axes[0], "ap", "mm", "AP displacement (anterior +)"),
        (axes[1], "ie", "deg", "IE rotation (internal +)"),
    ):
        for knee, colour in MOTION_COLOURS.items():
            ax.plot(t, series[f"{knee}_{dof}_{unit}"], color=colour, lw=1.0, label=f"ACL {knee}")
        ax.set_ylabel(f"{label} [{unit}]")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[1].set_xlabel("time [s]")
    return _save(fig, path, title)


def plot_forces(series: pd.DataFrame, path: Path, *, title: str = "") -> Path:
    """Medial and lateral PAM forces with their average (AP) and difference (IE), N."""
    fig, axes = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    t = series["time_s"]
    medial, lateral = series["medial_n"], series["lateral_n"]
    axes[0].plot(t, medial, color="tab:purple", lw=1.0, label="medial PAM")
    axes[0].plot(t, lateral, color="tab:orange", lw=1.0, label="lateral PAM")
    axes[0].plot(t, (medial + lateral) / 2, color="k", lw=0.8, ls="--", label="average (AP)")
    axes[0].set_ylabel("force [N]")
    axes[0].legend(loc="upper right", fontsize=8)
    axes[1].plot(t, medial - lateral, color="tab:brown", lw=1.0, label="medial - lateral (IE)")
    axes[1].set_ylabel("difference [N]")
    axes[1].set_xlabel("time [s]")
    axes[1].legend(loc="upper right", fontsize=8)
    for ax in axes:
        ax.grid(alpha=0.3)
    return _save(fig, path, title)


def plot_sweep(
    values: list[float],
    results: dict[str, list[float]],
    path: Path,
    *,
    xlabel: str,
    title: str = "",
) -> Path:
    """Recovery (%) against a swept parameter (thesis Figs. 5.3, 5.6, 5.9)."""
    fig, ax = plt.subplots(figsize=(6, 4))
    for label, ys in results.items():
        ax.plot(values, ys, marker="o", label=label)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("recovery over the last 2 s [%]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path, title)


def _save(fig: plt.Figure, path: Path, title: str) -> Path:
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
