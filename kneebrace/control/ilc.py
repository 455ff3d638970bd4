"""Arimoto iterative learning controller, one call per control sample (thesis Sec. 4.4.2).

Eq. 4.3: ``u_{k+1}(t) = u_k(t) + gamma * e_k(t + 1)``. One iteration ``k`` is one gait cycle of
``N = period_samples`` control samples. The learned signal ``u`` is stored for one iteration;
at sample ``t`` of iteration ``k`` the output is ``u_k(t)``, and the error measured at the next
sample, ``e_k(t + 1)``, updates the stored value to ``u_{k+1}(t)``, which is played at sample
``t`` of the next iteration. The error measured at the first sample of an iteration is
``e_k(N)`` and updates the last stored sample.

Timing contract for callers (closed-loop simulation and live dashboard alike): once per
control sample, measure, form the error, call :meth:`ArimotoILC.step` with it, and apply the
returned force until the next sample. The error passed at a sample is therefore the response to
the force returned at the *previous* call, which is exactly the one-sample shift of Eq. 4.3.

Sign convention (the thesis leaves the sign of ``e = y_d - y`` implicit). The ILC adds
``gamma * error`` with ``gamma >= 0``, so the error must be positive when *more* of the force
component is needed:

* AP: ``F_AP >= 0`` is the pull of each PAM (Eq. 4.4), moving the tibia **posterior**, while AP
  displacement is anterior-positive. Braced tibia too anterior needs more pull, so
  ``e_AP = x_braced - x_reference`` in mm (:func:`ap_learning_error_mm`), ``gamma_AP`` in N/mm.
* IE: ``F_IE > 0`` (medial > lateral) gives an internal torque, and IE rotation is
  internal-positive. Braced tibia too internal needs less ``F_IE``, so
  ``e_IE = phi_reference - phi_braced`` in deg (:func:`ie_learning_error_deg`), ``gamma_IE`` in
  N/deg.

Stability on a static plant. If the measured error responds to the force as
``e(t + 1) = c(t + 1) - b * u(t)`` (``b`` > 0 the plant gain in the error's unit per N), every
stored sample evolves per iteration as ``u_{k+1} - u* = (1 - gamma * b) * (u_k - u*)`` with
``u* = c / b``: monotone convergence for ``0 < gamma * b <= 1``, alternating (oscillating) but
convergent for ``1 < gamma * b < 2``, and growing oscillation for ``gamma * b > 2``. That is the
"large gamma oscillates" of thesis Sec. 5.2.

The thesis ILC is unbounded and winds up when the error persists (thesis Ch. 7). The optional
``bounds`` clamp the learned signal to what the actuators can deliver (e.g. ``(0, 80)`` N for
AP, ``(-80, 80)`` N for IE); ``None`` is thesis-faithful.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

__all__ = ["ArimotoILC", "ap_learning_error_mm", "ie_learning_error_deg"]


def ap_learning_error_mm(braced_ap_mm: npt.ArrayLike, reference_ap_mm: npt.ArrayLike) -> float:
    """AP learning error in mm for an ILC on ``F_AP`` (positive: more posterior pull needed).

    Parameters
    ----------
    braced_ap_mm:
        Measured AP displacement of the braced knee, mm, anterior positive.
    reference_ap_mm:
        Reference (ACL-intact) AP displacement, mm, anterior positive.

    Returns
    -------
    float
        ``braced_ap_mm - reference_ap_mm``.

    Examples
    --------
    >>> ap_learning_error_mm(5.0, 3.0)  # braced 2 mm too anterior: pull harder
    2.0
    """
    return float(np.asarray(braced_ap_mm, dtype=float) - np.asarray(reference_ap_mm, dtype=float))


def ie_learning_error_deg(braced_ie_deg: npt.ArrayLike, reference_ie_deg: npt.ArrayLike) -> float:
    """IE learning error in deg for an ILC on ``F_IE`` (positive: more internal torque needed).

    Parameters
    ----------
    braced_ie_deg:
        Measured IE rotation of the braced knee, deg, internal positive.
    reference_ie_deg:
        Reference (ACL-intact) IE rotation, deg, internal positive.

    Returns
    -------
    float
        ``reference_ie_deg - braced_ie_deg``.

    Examples
    --------
    >>> ie_learning_error_deg(12.0, 9.0)  # braced 3 deg too internal: less medial force
    -3.0
    """
    return float(np.asarray(reference_ie_deg, dtype=float) - np.asarray(braced_ie_deg, dtype=float))


def _check_period(period_samples: int) -> int:
    if isinstance(period_samples, bool) or not isinstance(period_samples, int | np.integer):
        raise TypeError(f"period_samples must be an int, got {type(period_samples).__name__}")
    if period_samples < 1:
        raise ValueError(f"period_samples must be >= 1, got {period_samples}")
    return int(period_samples)


def _check_gamma(gamma: float) -> float:
    gamma = float(gamma)
    if not math.isfinite(gamma) or gamma < 0.0:
        raise ValueError(f"learning gain gamma must be finite and >= 0, got {gamma}")
    return gamma


def _check_bounds(bounds: tuple[float, float] | None) -> tuple[float, float] | None:
    if bounds is None:
        return None
    lo, hi = (float(b) for b in bounds)
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise ValueError(f"bounds must be finite with lo < hi, got {bounds!r}")
    return lo, hi


class ArimotoILC:
    """Per-sample Arimoto ILC of thesis Eq. 4.3 for one force component (AP or IE).

    Parameters
    ----------
    period_samples:
        Samples per iteration (gait cycle), int >= 1.
    gamma:
        Learning gain in N per unit of error (N/mm for AP, N/deg for IE), finite, >= 0
        (0 freezes learning). Thesis values: ``gamma_AP = 4``, ``gamma_IE = 1`` (Sec. 5.2).
    bounds:
        Optional ``(lo, hi)`` in N keeping the learned signal (the initial zero signal included)
        inside the range after every update (anti-windup, not in the thesis); ``None``
        (default) leaves it unbounded as in the thesis.

    Examples
    --------
    Static plant ``e(t + 1) = 6 - 2 * u(t)``: the fixed point is ``u* = 3`` N; with
    ``gamma * b = 0.5`` the distance to it halves every iteration.

    >>> ilc = ArimotoILC(period_samples=4, gamma=0.25)
    >>> u = 0.0
    >>> for _ in range(4 * 10 + 1):
    ...     u = ilc.step(6.0 - 2.0 * u)
    >>> round(float(ilc.learned_signal[0]), 6), ilc.iteration
    (2.99707, 10)
    """

    def __init__(
        self,
        period_samples: int,
        gamma: float,
        *,
        bounds: tuple[float, float] | None = None,
    ) -> None:
        self._signal = np.zeros(_check_period(period_samples))
        self._gamma = _check_gamma(gamma)
        self._bounds = _check_bounds(bounds)
        self._phase = 0
        self._iteration = 0
        self._pending: int | None = None  # stored sample the next error is credited to
        self._clamp_all()

    @property
    def period_samples(self) -> int:
        """Samples per iteration (gait cycle)."""
        return int(self._signal.size)

    @property
    def gamma(self) -> float:
        """Learning gain (N per error unit); a new value applies from the next update on."""
        return self._gamma

    @gamma.setter
    def gamma(self, value: float) -> None:
        self._gamma = _check_gamma(value)

    @property
    def bounds(self) -> tuple[float, float] | None:
        """Clamp ``(lo, hi)`` in N on the learned signal, or ``None`` (unbounded)."""
        return self._bounds

    @bounds.setter
    def bounds(self, value: tuple[float, float] | None) -> None:
        self._bounds = _check_bounds(value)
        self._clamp_all()

    @property
    def phase(self) -> int:
        """Index ``t`` (0 .. period_samples - 1) of the sample the next :meth:`step` outputs."""
        return self._phase

    @property
    def iteration(self) -> int:
        """Number of completed iterations ``k`` since construction or :meth:`reset`."""
        return self._iteration

    @property
    def learned_signal(self) -> npt.NDArray[np.float64]:
        """Read-only copy of the stored signal ``u`` in N, one value per sample of the cycle."""
        view = self._signal.copy()
        view.flags.writeable = False
        return view

    def step(self, error: float | None) -> float:
        """Advance one control sample: learn from ``error``, return this sample's output.

        Parameters
        ----------
        error:
            Learning error measured now (see the module docstring for sign and unit), i.e.
            ``e_k(t + 1)`` for the output returned by the previous call. It updates that
            previous sample (Eq. 4.3). ``None`` means no measurement: play back without
            learning (the thesis's open-loop use after learning, Sec. 4.2).

        Returns
        -------
        float
            The learned output ``u_k(t)`` in N for the current sample ``t = phase``.

        Raises
        ------
        ValueError
            If ``error`` is NaN or infinite (the state is left unchanged).
        """
        if error is not None:
            e = float(error)
            if not math.isfinite(e):
                raise ValueError(f"ILC error must be finite, got {error!r}")
            if self._pending is not None:
                updated = self._signal[self._pending] + self._gamma * e
                if self._bounds is not None:
                    updated = min(max(updated, self._bounds[0]), self._bounds[1])
                self._signal[self._pending] = updated
        output = float(self._signal[self._phase])
        self._pending = self._phase
        self._phase += 1
        if self._phase == self._signal.size:
            self._phase = 0
            self._iteration += 1
        return output

    def set_period(self, period_samples: int) -> None:
        """Change the samples per iteration, keeping the learned shape over the cycle.

        The stored signal is treated as periodic over the normalised cycle phase [0, 1) and
        linearly re-sampled onto the new grid; the current phase and the pending update move to
        the same point of the cycle. Iteration count and gain are kept.

        Parameters
        ----------
        period_samples:
            New samples per iteration, int >= 1.
        """
        new_n = _check_period(period_samples)
        old_n = self._signal.size
        if new_n == old_n:
            return
        old_phase = np.arange(old_n) / old_n
        new_phase = np.arange(new_n) / new_n
        self._signal = np.interp(new_phase, old_phase, self._signal, period=1.0)
        self._clamp_all()
        self._phase = round(self._phase * new_n / old_n) % new_n
        if self._pending is not None:
            self._pending = (self._phase - 1) % new_n

    def reset(self) -> None:
        """Forget everything learned: zero signal (clamped to ``bounds``), phase 0, iteration 0,
        no pending update."""
        self._signal = np.zeros(self._signal.size)
        self._clamp_all()
        self._phase = 0
        self._iteration = 0
        self._pending = None

    def _clamp_all(self) -> None:
        if self._bounds is not None:
            np.clip(self._signal, self._bounds[0], self._bounds[1], out=self._signal)
