"""Restlessness of a closed loop: where the learned signal zig-zags from cycle to cycle, how much
the braced knee jitters beyond the healthy one, the largest force step (docs/controller.md)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd

from kneebrace.conventions import DOFS
from kneebrace.metrics import ALTERNATION_THRESHOLD_N, sign_alternating_steps

__all__ = [
    "ALTERNATION_THRESHOLD_N",
    "chatter_metrics",
    "ilc_alternation",
    "phase_windows",
    "sign_alternating_steps",
]


def ilc_alternation(learned: np.ndarray, stride: int, *, threshold_n: float = 0.5) -> np.ndarray:
    """Per sample of the gait cycle: does the learned signal zig-zag over the last 3 cycles?

    Arimoto chatter (gamma * b > 1 where the plant is compliant) shows as an update that flips
    sign from cycle to cycle: ``u_{k+1} - u_k`` and ``u_k - u_{k-1}`` of opposite signs, both
    larger than ``threshold_n``. Returns a boolean array over the ``stride`` samples of a cycle.

    Examples
    --------
    >>> zigzag = np.concatenate([np.full(4, 10.0 * (k % 2)) for k in range(6)])
    >>> ilc_alternation(zigzag, 4).tolist()
    [True, True, True, True]
    """
    cycles = learned.size // stride
    if cycles < 4:
        return np.zeros(stride, dtype=bool)
    u = learned[: cycles * stride].reshape(cycles, stride)[-4:]
    d = np.diff(u, axis=0)
    big = np.abs(d) > threshold_n
    flips = (np.sign(d[1:]) != np.sign(d[:-1])) & big[1:] & big[:-1]
    return np.all(flips, axis=0)


def phase_windows(mask: np.ndarray) -> list[list[float]]:
    """Contiguous runs of ``mask`` as [start, end] in % of the gait cycle.

    Examples
    --------
    >>> phase_windows(np.array([False, True, True, False]))
    [[25.0, 75.0]]
    """
    n = mask.size
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(int), [0]])))
    starts, ends = edges[::2].tolist(), edges[1::2].tolist()
    return [[100.0 * a / n, 100.0 * b / n] for a, b in zip(starts, ends, strict=True)]


def chatter_metrics(series: pd.DataFrame, start_s: float, stride: int) -> dict[str, Any]:
    """Cycle-to-cycle and sample-to-sample restlessness of a run's time series.

    ``ie_excess_step_deg``: over the window from ``start_s``, RMS sample-to-sample change of the
    braced IE rotation minus that of the reference (0 = as smooth as the healthy knee).
    ``force_step_n``: largest change of a PAM force between samples in that window.
    ``sign_alternating_pct``: share of all samples of the run where a PAM force oscillates from
    sample to sample (:func:`sign_alternating_steps`, steps above
    :data:`ALTERNATION_THRESHOLD_N`).
    ``ilc_{ap,ie}_alternating_pct``: share of the gait cycle where the learned signal zig-zags
    from cycle to cycle (:func:`ilc_alternation`), with the phase windows where it does.
    """
    window = series[series["time_s"] >= start_s]
    braced = np.diff(window["braced_ie_deg"].to_numpy())
    reference = np.diff(window["intact_ie_deg"].to_numpy())
    steps = np.abs(np.diff(window[["medial_n", "lateral_n"]].to_numpy(), axis=0))
    out: dict[str, Any] = {
        "ie_excess_step_deg": float(np.sqrt(np.mean(braced**2)) - np.sqrt(np.mean(reference**2))),
        "force_step_n": float(steps.max()) if steps.size else 0.0,
        "sign_alternating_pct": float(
            100.0
            * sign_alternating_steps(
                series[["medial_n", "lateral_n"]].to_numpy(), ALTERNATION_THRESHOLD_N
            ).mean()
        ),
    }
    for dof in DOFS:
        mask = ilc_alternation(series[f"learned_{dof}_n"].to_numpy(), stride)
        out[f"ilc_{dof}_alternating_pct"] = float(100.0 * mask.mean())
        out[f"ilc_{dof}_alternating_phase_pct"] = phase_windows(mask)
    return out
