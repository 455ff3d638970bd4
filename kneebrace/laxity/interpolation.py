"""Laxity across flexion: the knot tables of one knee's curves, blended between fitted angles.

Thesis Sec. 3.6.2. ``"displacement"`` mode (the fix Sec. 3.6.2 proposes, the default) blends
displacements, x(F, θ) = (1-w) x_a(F) + w x_b(F); ``"load"`` mode is the thesis surface,
F(x, θ) = (1-w) F_a(x) + w F_b(x). Each direction's inverse is a vectorised safeguarded Newton
solve (:func:`_solve_increasing`) bracketed by the two fitted curves.
"""

from __future__ import annotations

from collections.abc import Callable, Collection
from dataclasses import dataclass

import numpy as np

from kneebrace.laxity.curve import MonotoneCurve, _inverse_rows, _segment, _solve_segment

__all__ = []


@dataclass(frozen=True, eq=False)
class _Tables:
    """Knot tables of one DoF of one knee: one row per fitted angle, one column per load knot."""

    angles: np.ndarray
    knots: np.ndarray
    disp: np.ndarray
    comp: np.ndarray

    @classmethod
    def from_curves(cls, angles: Collection[float], curves: Collection[MonotoneCurve]) -> _Tables:
        knots = next(iter(curves)).knots_load
        if any(not np.array_equal(c.knots_load, knots) for c in curves):
            raise ValueError("all curves of one knee must share the load knots")
        return cls(
            np.asarray(list(angles), dtype=float),
            knots,
            np.vstack([c.displacement for c in curves]),
            np.vstack([c.compliance for c in curves]),
        )

    def weights(self, flexion: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Neighbouring fitted angles (a, b) and weight w of b; constant beyond the fitted range."""
        a = np.clip(
            np.searchsorted(self.angles, flexion, side="right") - 1, 0, len(self.angles) - 2
        )
        b = a + 1
        w = np.clip((flexion - self.angles[a]) / (self.angles[b] - self.angles[a]), 0.0, 1.0)
        return a, b, w

    def disp_forward(
        self, load: np.ndarray, a: np.ndarray, b: np.ndarray, w: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """``"displacement"`` mode: x = (1-w) x_a(F) + w x_b(F) and its compliance."""
        k = _segment(self.knots, load)
        h = self.knots[k + 1] - self.knots[k]
        t = load - self.knots[k]
        v = 1.0 - w
        x0 = v * self.disp[a, k] + w * self.disp[b, k]
        c0 = v * self.comp[a, k] + w * self.comp[b, k]
        c1 = v * self.comp[a, k + 1] + w * self.comp[b, k + 1]
        slope = (c1 - c0) / h
        return x0 + t * (c0 + 0.5 * slope * t), c0 + slope * t

    def disp_ends(
        self, a: np.ndarray, b: np.ndarray, w: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        v = 1.0 - w
        return (
            v * self.disp[a, 0] + w * self.disp[b, 0],
            v * self.disp[a, -1] + w * self.disp[b, -1],
        )

    def disp_inverse(
        self, x: np.ndarray, a: np.ndarray, b: np.ndarray, w: np.ndarray
    ) -> np.ndarray:
        """Inverse of :meth:`disp_forward` (x inside the blended table range)."""
        v = 1.0 - w
        # Vectorised binary search for the segment in the blended (monotone) knot row.
        lo = np.zeros(len(x), dtype=np.intp)
        hi = np.full(len(x), len(self.knots) - 1, dtype=np.intp)
        for _ in range(int(np.ceil(np.log2(len(self.knots)))) + 1):
            mid = (lo + hi) // 2
            right = v * self.disp[a, mid] + w * self.disp[b, mid] <= x
            lo = np.where(right, mid, lo)
            hi = np.where(right, hi, mid)
        k = np.clip(lo, 0, len(self.knots) - 2)
        c0 = v * self.comp[a, k] + w * self.comp[b, k]
        c1 = v * self.comp[a, k + 1] + w * self.comp[b, k + 1]
        xk = v * self.disp[a, k] + w * self.disp[b, k]
        h = self.knots[k + 1] - self.knots[k]
        t = _solve_segment(x - xk, c0, c1, h)
        return self.knots[k] + np.clip(t, 0.0, h)

    def curve_inverse(self, j: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Load and compliance of fitted curve ``j`` (per sample) at x, linear beyond the ends."""
        load = np.empty_like(x)
        comp = np.empty_like(x)
        for row in np.unique(j):
            sel = j == row
            disp, cmp_row = self.disp[row], self.comp[row]
            load[sel] = _inverse_rows(self.knots, disp, cmp_row, x[sel])
            inside = np.clip(load[sel], self.knots[0], self.knots[-1])
            k = _segment(self.knots, inside)
            h = self.knots[k + 1] - self.knots[k]
            comp[sel] = cmp_row[k] + (cmp_row[k + 1] - cmp_row[k]) * (inside - self.knots[k]) / h
        return load, comp

    def load_inverse(
        self, x: np.ndarray, a: np.ndarray, b: np.ndarray, w: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """``"load"`` mode (thesis): F = (1-w) F_a(x) + w F_b(x) and its stiffness dF/dx."""
        fa, ca = self.curve_inverse(a, x)
        fb, cb = self.curve_inverse(b, x)
        return (1.0 - w) * fa + w * fb, (1.0 - w) / ca + w / cb

    def load_forward(
        self, load: np.ndarray, a: np.ndarray, b: np.ndarray, w: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """x with :meth:`load_inverse` (x) = F; the root lies between x_a(F) and x_b(F)."""
        xa, _ = self.disp_forward(load, a, a, np.zeros_like(w))
        xb, _ = self.disp_forward(load, b, b, np.zeros_like(w))

        def fun(x: np.ndarray, sel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            return self.load_inverse(x, a[sel], b[sel], w[sel])

        x = _solve_increasing(
            fun, load, np.minimum(xa, xb), np.maximum(xa, xb), (1.0 - w) * xa + w * xb
        )
        _, stiffness = self.load_inverse(x, a, b, w)
        return x, 1.0 / stiffness


def _solve_increasing(
    fun: Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]],
    target: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    start: np.ndarray,
    *,
    max_iterations: int = 100,
) -> np.ndarray:
    """Vectorised safeguarded Newton for increasing ``fun`` with a root in [lo, hi]."""
    x, lo, hi = start.copy(), lo.copy(), hi.copy()
    active = np.flatnonzero(hi > lo)
    scale = np.maximum(np.abs(hi - lo), 1e-12)
    for _ in range(max_iterations):
        if active.size == 0:
            break
        value, slope = fun(x[active], active)
        f = value - target[active]
        xa = x[active]
        lo[active] = np.where(f < 0, xa, lo[active])
        hi[active] = np.where(f > 0, xa, hi[active])
        step = xa - f / slope
        bisect = 0.5 * (lo[active] + hi[active])
        new = np.where((step > lo[active]) & (step < hi[active]), step, bisect)
        done = (np.abs(new - xa) <= 1e-13 * scale[active] + 1e-14) | (f == 0)
        x[active] = np.where(f == 0, xa, new)
        active = active[~done]
    return x


# --------------------------------------------------------------------------------------------
# One knee
# --------------------------------------------------------------------------------------------
