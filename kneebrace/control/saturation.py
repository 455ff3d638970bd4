"""Actuator saturation handler: AP/IE force components to medial/lateral PAM forces.

Thesis Sec. 4.5.1. The AP and IE actuator force components from the ILC are first split into
pre-saturation medial and lateral PAM forces (Eq. 4.4-4.5), then a state machine (the MATLAB
function ``StateMachineForceRegulator`` of Appendix E) brings them into the PAM operating range
``[f_min, f_max]``. When one or both PAMs saturate it keeps the *average* force (AP, ``r = 1``),
the *difference* (IE, ``r = 0``) or a linear blend of the two, set by the AP-IE prioritization
weight ``r``.

The states, in the priority order of the Appendix E ``if/elseif`` chain (``M``, ``L``: medial and
lateral input; "in" means ``f_min <= F <= f_max``):

====== ======================================= ===================================
state  condition                               saturated PAM / free PAM
====== ======================================= ===================================
0      M in, L in                              none (pass through)
1      M > max, L in                           M = max / L free
2      M < min, L in                           M = min / L free
3      M > max, L < min, M-max >= min-L        M = max / L free
4      M > max, L < min, otherwise             L = min / M free
5      L > max, M in                           L = max / M free
6      L < min, M in                           L = min / M free
7      L > max, M < min, L-max >= min-M        L = max / M free
8      L > max, M < min, otherwise             M = min / L free
9      M > max, L > max, M > L                 M = max / L free
10     M > max, L > max, L > M                 L = max / M free
11     M > max, L > max, M == L                both = max
12     M < min, L < min, M < L                 M = min / L free
13     M < min, L < min, L < M                 L = min / M free
14     M < min, L < min, M == L                both = min
-1     none of the above (error)               both = 0
====== ======================================= ===================================

The free PAM gets, with ``avg = (M + L) / 2`` and ``diff = |M - L|`` of the *inputs* and ``S`` the
saturated PAM's output, ``(1 - r) * (S - diff) + r * (avg - |S - avg|)`` when ``S`` is the upper
limit and ``(1 - r) * (S + diff) + r * (avg + |S - avg|)`` when ``S`` is the lower limit, then
clamped to ``[f_min, f_max]``. With ``r = 1`` this is ``2 * avg - S`` (the average is kept);
with ``r = 0`` it is ``S -/+ diff`` (the difference is kept).

Reachability of the error state ``-1``: every finite ``M`` lies in exactly one of
``M < min``, ``min <= M <= max``, ``M > max``, and likewise ``L``; the nine combinations are
exactly the conditions of states 0, 1, 2, 3/4, 5, 6, 7/8, 9-11 and 12-14, and each sub-split
(3/4, 7/8, 9/10/11, 12/13/14) ends in an unconditional ``else``. So with finite inputs and
``f_min < f_max`` the error state is unreachable; only NaN (every comparison false) reaches it.
The public function rejects NaN and inf, so it never returns state -1; the branch is kept for
fidelity to Appendix E.
"""

from __future__ import annotations

import math
from typing import overload

import numpy as np
import numpy.typing as npt

from kneebrace.conventions import PAM_MAX_FORCE_N

__all__ = [
    "ERROR_STATE",
    "N_STATES",
    "actuator_saturation_handler",
    "split_components",
]

#: State returned by the Appendix E error branch (unreachable with finite inputs).
ERROR_STATE = -1
#: Number of regular states (0-14) of the Appendix E state machine.
N_STATES = 15

FloatArray = npt.NDArray[np.float64]


def split_components(f_ap_n: npt.ArrayLike, f_ie_n: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Pre-saturation medial and lateral PAM forces from AP and IE force components.

    Thesis Eq. 4.4-4.5: ``F*_MPAM = F*_AP + F*_IE / 2`` and ``F*_LPAM = F*_AP - F*_IE / 2``. The
    average of the two is ``F_AP`` (AP, posterior pull) and the difference ``F_IE`` (medial
    minus lateral; positive gives an internal tibial torque).

    Parameters
    ----------
    f_ap_n:
        AP actuator force component in N (>= 0 pulls the tibia posteriorly).
    f_ie_n:
        IE actuator force component in N (medial minus lateral; > 0 internal).

    Returns
    -------
    f_medial_n, f_lateral_n:
        Pre-saturation PAM forces in N, broadcast to a common shape (may be outside the PAM
        range; pass them to :func:`actuator_saturation_handler`).

    Examples
    --------
    >>> m, lat = split_components(30.0, 20.0)
    >>> float(m), float(lat)
    (40.0, 20.0)
    """
    ap = np.asarray(f_ap_n, dtype=np.float64)
    ie = np.asarray(f_ie_n, dtype=np.float64)
    half_ie = ie / 2.0
    return ap + half_ie, ap - half_ie


def _blend(r: FloatArray, keep_diff: FloatArray, keep_avg: FloatArray) -> FloatArray:
    """``(1 - r) * keep_diff + r * keep_avg`` without ``0 * inf = NaN`` at ``r`` in {0, 1}.

    Only matters for astronomically large inputs, where ``diff`` can overflow to inf.
    """
    blended = (1.0 - r) * keep_diff + r * keep_avg
    blended = np.where(r == 0.0, keep_diff, blended)
    return np.where(r == 1.0, keep_avg, blended)


def _state_machine(
    m_in: FloatArray, l_in: FloatArray, r: FloatArray, f_min: float, f_max: float
) -> tuple[FloatArray, FloatArray, npt.NDArray[np.int8]]:
    """Appendix E ``StateMachineForceRegulator`` on broadcast float arrays, no validation.

    Each state is a boolean mask; ``unassigned`` removes the rows an earlier branch of the
    ``if/elseif`` chain has taken, so the priority order is exactly that of the MATLAB code.
    """
    m_in, l_in, r = np.broadcast_arrays(m_in, l_in, r)
    shape = m_in.shape
    m_out = np.zeros(shape)
    l_out = np.zeros(shape)
    state = np.full(shape, ERROR_STATE, dtype=np.int8)
    unassigned = np.ones(shape, dtype=bool)

    with np.errstate(over="ignore", invalid="ignore"):
        # Halving first keeps the average finite for any finite inputs (same value otherwise).
        avg = m_in / 2.0 + l_in / 2.0
        diff = np.abs(m_in - l_in)

        # The free PAM's force when the other one is held at f_max (states 1, 3, 5, 7, 9, 10)
        # or at f_min (states 2, 4, 6, 8, 12, 13); the same two formulas serve every state.
        free_vs_max = np.clip(_blend(r, f_max - diff, avg - np.abs(f_max - avg)), f_min, f_max)
        free_vs_min = np.clip(_blend(r, f_min + diff, avg + np.abs(f_min - avg)), f_min, f_max)

        m_ok = (m_in >= f_min) & (m_in <= f_max)
        l_ok = (l_in >= f_min) & (l_in <= f_max)
        m_hi, m_lo = m_in > f_max, m_in < f_min
        l_hi, l_lo = l_in > f_max, l_in < f_min

        def assign(code: int, mask: npt.NDArray[np.bool_], med: object, lat: object) -> None:
            take = mask & unassigned
            m_out[take] = np.broadcast_to(np.asarray(med, dtype=np.float64), shape)[take]
            l_out[take] = np.broadcast_to(np.asarray(lat, dtype=np.float64), shape)[take]
            state[take] = code
            unassigned[take] = False

        # state 0: both in range, pass through
        assign(0, m_ok & l_ok, m_in, l_in)
        # state 1: medial above max, lateral in range
        assign(1, m_hi & l_ok, f_max, free_vs_max)
        # state 2: medial below min, lateral in range
        assign(2, m_lo & l_ok, f_min, free_vs_min)
        # state 3/4: medial above max, lateral below min; the larger violation saturates
        opposite = m_hi & l_lo
        medial_first = np.abs(m_in - f_max) >= np.abs(l_in - f_min)
        assign(3, opposite & medial_first, f_max, free_vs_max)
        assign(4, opposite, free_vs_min, f_min)
        # state 5: lateral above max, medial in range
        assign(5, l_hi & m_ok, free_vs_max, f_max)
        # state 6: lateral below min, medial in range
        assign(6, l_lo & m_ok, free_vs_min, f_min)
        # state 7/8: lateral above max, medial below min
        opposite = l_hi & m_lo
        lateral_first = np.abs(l_in - f_max) >= np.abs(m_in - f_min)
        assign(7, opposite & lateral_first, free_vs_max, f_max)
        assign(8, opposite, f_min, free_vs_min)
        # state 9/10/11: both above max
        both_hi = m_hi & l_hi
        assign(9, both_hi & (m_in > l_in), f_max, free_vs_max)
        assign(10, both_hi & (l_in > m_in), free_vs_max, f_max)
        assign(11, both_hi, f_max, f_max)
        # state 12/13/14: both below min
        both_lo = m_lo & l_lo
        assign(12, both_lo & (m_in < l_in), f_min, free_vs_min)
        assign(13, both_lo & (l_in < m_in), free_vs_min, f_min)
        assign(14, both_lo, f_min, f_min)
        # error state: whatever is left keeps (0, 0, -1) from the initialisation
    return m_out, l_out, state


def _state_machine_scalar(
    m_in: float, l_in: float, r: float, f_min: float, f_max: float
) -> tuple[float, float, int]:
    """Appendix E for one sample in plain Python (the per-sample control loop's fast path).

    Same branches and formulas as :func:`_state_machine`; the tests check both agree.
    """
    avg = m_in / 2.0 + l_in / 2.0
    diff = abs(m_in - l_in)

    def blend(keep_diff: float, keep_avg: float) -> float:
        raw = (
            keep_diff if r == 0.0 else keep_avg if r == 1.0 else (1 - r) * keep_diff + r * keep_avg
        )
        return min(f_max, max(f_min, raw))

    def free_vs_max() -> float:
        return blend(f_max - diff, avg - abs(f_max - avg))

    def free_vs_min() -> float:
        return blend(f_min + diff, avg + abs(f_min - avg))

    m_ok = f_min <= m_in <= f_max
    l_ok = f_min <= l_in <= f_max
    if m_ok and l_ok:
        return m_in, l_in, 0
    if m_in > f_max and l_ok:
        return f_max, free_vs_max(), 1
    if m_in < f_min and l_ok:
        return f_min, free_vs_min(), 2
    if m_in > f_max and l_in < f_min:
        if abs(m_in - f_max) >= abs(l_in - f_min):
            return f_max, free_vs_max(), 3
        return free_vs_min(), f_min, 4
    if l_in > f_max and m_ok:
        return free_vs_max(), f_max, 5
    if l_in < f_min and m_ok:
        return free_vs_min(), f_min, 6
    if l_in > f_max and m_in < f_min:
        if abs(l_in - f_max) >= abs(m_in - f_min):
            return free_vs_max(), f_max, 7
        return f_min, free_vs_min(), 8
    if m_in > f_max and l_in > f_max:
        if m_in > l_in:
            return f_max, free_vs_max(), 9
        if l_in > m_in:
            return free_vs_max(), f_max, 10
        return f_max, f_max, 11
    if m_in < f_min and l_in < f_min:
        if m_in < l_in:
            return f_min, free_vs_min(), 12
        if l_in < m_in:
            return free_vs_min(), f_min, 13
        return f_min, f_min, 14
    return 0.0, 0.0, ERROR_STATE


def _check_finite_and_weight(
    f_medial: npt.ArrayLike, f_lateral: npt.ArrayLike, r: npt.ArrayLike
) -> None:
    for name, values in (("f_medial", f_medial), ("f_lateral", f_lateral), ("r", r)):
        if not np.all(np.isfinite(values)):
            raise ValueError(f"{name} contains NaN or inf; refusing to command the PAMs")
    if np.any((np.asarray(r) < 0.0) | (np.asarray(r) > 1.0)):
        raise ValueError(f"AP-IE prioritization weight r must be in [0, 1], got {r!r}")


@overload
def actuator_saturation_handler(
    f_medial: float, f_lateral: float, r: float, f_min: float = ..., f_max: float = ...
) -> tuple[float, float, int]: ...


@overload
def actuator_saturation_handler(
    f_medial: npt.ArrayLike,
    f_lateral: npt.ArrayLike,
    r: npt.ArrayLike,
    f_min: float = ...,
    f_max: float = ...,
) -> tuple[FloatArray, FloatArray, npt.NDArray[np.int8]]: ...


def actuator_saturation_handler(
    f_medial: npt.ArrayLike,
    f_lateral: npt.ArrayLike,
    r: npt.ArrayLike,
    f_min: float = 0.0,
    f_max: float = PAM_MAX_FORCE_N,
) -> tuple[FloatArray, FloatArray, npt.NDArray[np.int8]] | tuple[float, float, int]:
    """Bring pre-saturation PAM forces into ``[f_min, f_max]`` (thesis Sec. 4.5.1, App. E).

    Vectorized transcription of the Appendix E state machine (see the module docstring for the
    states table). Inputs inside the range pass unchanged (state 0).

    Parameters
    ----------
    f_medial, f_lateral:
        Pre-saturation medial and lateral PAM forces in N (Eq. 4.4-4.5), any finite value.
    r:
        AP-IE prioritization weight in [0, 1]: 1 keeps the average force (AP), 0 the
        difference (IE), values between blend linearly. Broadcasts with the forces.
    f_min, f_max:
        PAM force range in N, finite, ``f_min < f_max`` (thesis: 0 and 80 N).

    Returns
    -------
    f_medial_n, f_lateral_n, state:
        Saturated forces in N, always within ``[f_min, f_max]``, and the Appendix E state
        (0-14). Python ``float, float, int`` when all of ``f_medial``, ``f_lateral`` and ``r``
        are scalars; otherwise float64 arrays and an int8 array of the broadcast shape.

    Raises
    ------
    ValueError
        If any force or ``r`` is NaN or infinite, ``r`` is outside [0, 1], or the range is
        not finite with ``f_min < f_max``. No NaN ever reaches an actuator.

    Examples
    --------
    AP priority: the medial PAM saturates at 80 N and the lateral one keeps the average 60 N.

    >>> actuator_saturation_handler(90.0, 30.0, 1.0)
    (80.0, 40.0, 1)
    >>> actuator_saturation_handler(90.0, 30.0, 0.0)  # IE priority keeps the 60 N difference
    (80.0, 20.0, 1)
    """
    f_min = float(f_min)
    f_max = float(f_max)
    if not (math.isfinite(f_min) and math.isfinite(f_max)):
        raise ValueError(f"PAM force range must be finite, got f_min={f_min}, f_max={f_max}")
    if not f_min < f_max:
        raise ValueError(f"need f_min < f_max, got f_min={f_min} N, f_max={f_max} N")
    if all(isinstance(v, int | float) for v in (f_medial, f_lateral, r)):
        # Per-sample control loop: plain Python, no array overhead.
        m_s, l_s, r_s = float(f_medial), float(f_lateral), float(r)  # type: ignore[arg-type]
        if not (math.isfinite(m_s) and math.isfinite(l_s) and 0.0 <= r_s <= 1.0):
            _check_finite_and_weight(m_s, l_s, r_s)  # raises with the precise message
        m_out, l_out, state = _state_machine_scalar(m_s, l_s, r_s, f_min, f_max)
        return float(m_out), float(l_out), state
    m_in = np.asarray(f_medial, dtype=np.float64)
    l_in = np.asarray(f_lateral, dtype=np.float64)
    r_arr = np.asarray(r, dtype=np.float64)
    _check_finite_and_weight(m_in, l_in, r_arr)
    if m_in.ndim == 0 and l_in.ndim == 0 and r_arr.ndim == 0:
        m_out, l_out, state = _state_machine_scalar(
            float(m_in), float(l_in), float(r_arr), f_min, f_max
        )
        return float(m_out), float(l_out), state
    return _state_machine(m_in, l_in, r_arr, f_min, f_max)
