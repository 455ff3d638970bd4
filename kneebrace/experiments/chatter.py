"""Restlessness of a closed loop: where the learned signal zig-zags from cycle to cycle, how much
the braced knee jitters beyond the healthy one, the largest force step (docs/controller.md)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd

from kneebrace.conventions import DOFS

__all__ = [
    "ALTERNATION_THRESHOLD_N",
    "chatter_metrics",
    "ilc_alternation",
    "phase_windows",
    "sign_alternating_steps",
]

#: A force step counts towards :func:`sign_alternating_steps` when it is larger than this, N
#: (1/800 of the PAM's 80 N range; the chatter of an unstable loop steps at the slew ceiling,
#: 1.28-5.12 N per sample at 1280-5120 N/s).
ALTERNATION_THRESHOLD_N = 0.1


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


def sign_alternating_steps(forces: np.ndarray, threshold_n: float) -> np.ndarray:
    """Per sample: does the force oscillate from sample to sample without decaying?

    ``forces`` has shape ``(n,)`` or ``(n, k)`` (one column per PAM). With the steps
    ``d_j = F(j) - F(j - 1)``, sample ``t`` is flagged, in any column, when the four steps
    ``d_{t-1} .. d_{t+2}`` alternate in sign (+ - + - or - + - +), each is larger than
    ``threshold_n`` in magnitude, and none is smaller than the one two samples before
    (``|d_{t+1}| >= |d_{t-1}|``, ``|d_{t+2}| >= |d_t|``): a sample-rate oscillation that has not
    shrunk over two periods, the signature of a one-sample loop at or beyond its stability limit
    (a command flipping at the slew ceiling every sample is flagged at every sample but the
    first two and the last three). A stable loop's ring after a sharp input decays (two samples
    shrink it by ``rho^2`` with the loop's spectral radius ``rho < 1``); a smooth signal
    reverses its step only at extrema, once; a slew-limited ramp meeting its request reverses
    once or twice. None of these is flagged. Returns a boolean array of ``n`` samples.

    Examples
    --------
    >>> sign_alternating_steps(np.array([0.0, 5.0, 0.0, 5.0, 0.0, 5.0, 5.0]), 1.0).tolist()
    [False, False, True, True, False, False, False]
    >>> ring = 2.0 + (-0.5) ** np.arange(8)  # a stable loop's decaying ring
    >>> bool(sign_alternating_steps(ring, 0.01).any())
    False
    """
    f = np.asarray(forces, dtype=float)
    if f.ndim == 1:
        f = f[:, None]
    d = np.diff(f, axis=0)  # d[i] = F(i + 1) - F(i)
    size = np.abs(d)
    big = size > threshold_n
    reversal = (d[1:] * d[:-1] < 0) & big[1:] & big[:-1]  # reversal[i]: d[i] -> d[i + 1]
    growing = size[2:] >= size[:-2]  # growing[i]: |d[i + 2]| >= |d[i]|
    # sustained[i]: the steps d[i] .. d[i + 3], i.e. d_{t-1} .. d_{t+2} of sample t = i + 2.
    sustained = reversal[:-2] & reversal[1:-1] & reversal[2:] & growing[:-1] & growing[1:]
    out = np.zeros(f.shape[0], dtype=bool)
    out[2 : 2 + sustained.shape[0]] = np.any(sustained, axis=1)
    return out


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
