"""PAM actuators: force limits, slew-rate limits and the Daerden-Lefeber pressure model.

The thesis models each PAM as an ideal force-controlled prismatic joint limited to
``[0, f_max]`` with ``f_max = 80 N`` (Sec. 2.6.1, 3.4.1, Ganesh 2020b), optionally behind a rising
and falling slew-rate limiter (Sec. 3.4.1, 4.5.2) whose rate is stated in ``N_max/s``: at
``2 N_max/s`` the PAM goes from 0 to 80 N and back in 1 s (Sec. 5.5). The ideal actuator (no slew
limit) is the thesis default and the default here.

The thesis assumes the force-to-pressure mapping is linear and ideal (Sec. 4.5.2). We add the
static Daerden-Lefeber model it quotes (Sec. 2.5, Eq. 2.1-2.2; Daerden and Lefeber 2002),

.. math::

    F = \\frac{\\pi D_0^2 p}{4} \\left(\\frac{3}{\\tan^2\\theta_0} (1 - \\epsilon)^2
        - \\frac{1}{\\sin^2\\theta_0}\\right), \\qquad \\epsilon = \\frac{\\ell_0 - \\ell}{\\ell_0},

which is linear in pressure at a given length, so it refines the thesis's assumption instead of
contradicting it: the pressure needed for a force depends on how far the PAM is contracted, and
the geometry (:func:`kneebrace.geometry.pam_lengths_mm`) gives the length. A force the PAM cannot
reach (pressure above :attr:`PamModel.max_pressure_kpa`, or contraction at or beyond
:attr:`PamModel.max_contraction` where the bracket is <= 0) is never delivered silently:
:func:`pam_output` delivers the largest reachable force and clears the ``reachable`` flag.

Examples
--------
>>> limits = PamLimits(rise_rate_n_per_s=160.0, fall_rate_n_per_s=160.0)  # 2 N_max/s
>>> limits.rise_rate_n_per_s / limits.f_max_n
2.0
>>> out = pam_output(80.0, 90.0)  # the default muscle at a 90 mm line: 10 % contraction
>>> bool(out.reachable), round(float(out.pressure_kpa), 1)
(True, 71.4)
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import numpy.typing as npt

from kneebrace.conventions import PAM_MAX_FORCE_N

ArrayLike = npt.ArrayLike
Array = npt.NDArray[np.float64]

_KPA_TO_N_PER_MM2 = 1e-3


def _finite(values: ArrayLike, name: str) -> Array:
    array = np.asarray(values, dtype=float)
    if not np.isfinite(array).all():
        raise ValueError(f"{name} contains non-finite values")
    return array


def _positive_rate(value: float, name: str) -> None:
    if isinstance(value, bool) or not isinstance(value, int | float) or not value > 0:
        raise ValueError(f"{name} must be a rate > 0 N/s (inf = no limit), got {value!r}")


@dataclass(frozen=True, kw_only=True)
class PamLimits:
    """Force range and slew-rate limits of one PAM (thesis Sec. 3.4.1, 5.5).

    Attributes
    ----------
    f_max_n:
        Maximum PAM force, N, finite and > 0 (thesis: 80 N, Ganesh 2020b).
    rise_rate_n_per_s:
        Largest rate of force increase, N/s, > 0; ``inf`` (the default) for no limit, the
        thesis's ideal actuator. The thesis states rates in N_max/s (Sec. 5.5): multiply by
        ``f_max_n``.
    fall_rate_n_per_s:
        Largest rate of force decrease, N/s, > 0; ``inf`` for no limit.
    """

    f_max_n: float = PAM_MAX_FORCE_N
    rise_rate_n_per_s: float = math.inf
    fall_rate_n_per_s: float = math.inf

    def __post_init__(self) -> None:
        if not (np.isfinite(self.f_max_n) and self.f_max_n > 0):
            raise ValueError(f"f_max_n must be finite and > 0, got {self.f_max_n!r}")
        _positive_rate(self.rise_rate_n_per_s, "rise_rate_n_per_s")
        _positive_rate(self.fall_rate_n_per_s, "fall_rate_n_per_s")
        object.__setattr__(self, "rise_rate_n_per_s", float(self.rise_rate_n_per_s))
        object.__setattr__(self, "fall_rate_n_per_s", float(self.fall_rate_n_per_s))

    @property
    def is_ideal(self) -> bool:
        """True when neither slew rate is limited."""
        return math.isinf(self.rise_rate_n_per_s) and math.isinf(self.fall_rate_n_per_s)

    def clip(self, command_n: ArrayLike) -> Array:
        """Force commands clipped to ``[0, f_max_n]``, N.

        Raises
        ------
        ValueError
            If a command is NaN or infinite.
        """
        return np.clip(_finite(command_n, "command_n"), 0.0, self.f_max_n)


def _check_dt(dt_s: float) -> float:
    dt = float(dt_s)
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt_s must be finite and > 0, got {dt_s!r}")
    return dt


def _check_initial(limits: PamLimits, initial_n: ArrayLike) -> Array:
    initial = _finite(initial_n, "initial_n")
    if initial.min(initial=0.0) < 0 or initial.max(initial=0.0) > limits.f_max_n:
        raise ValueError(f"initial_n must lie in [0, {limits.f_max_n}] N")
    return initial


def _snap_n(limits: PamLimits) -> float:
    # Accumulated rounding of rate * dt must not cost an extra sample to reach a target.
    return 1e-9 * limits.f_max_n


class SlewLimiter:
    """Stateful per-sample force limiter for the PAM channels (default: medial, lateral).

    Each :meth:`step` clips the command to ``[0, f_max]`` and moves the delivered force towards
    it by at most ``rise_rate * dt`` up or ``fall_rate * dt`` down, like Simulink's Rate Limiter
    block (thesis Fig. 3.12).

    Parameters
    ----------
    limits:
        Force range and slew rates.
    initial_n:
        Delivered force before the first step, N, in ``[0, f_max]``; its shape sets the number
        of channels (default two channels at 0 N).
    """

    def __init__(self, limits: PamLimits, *, initial_n: ArrayLike = (0.0, 0.0)) -> None:
        self.limits = limits
        self._state = _check_initial(limits, initial_n).copy()

    @property
    def delivered_n(self) -> Array:
        """Force currently delivered per channel, N (a copy)."""
        return self._state.copy()

    def reset(self, initial_n: ArrayLike = (0.0, 0.0)) -> None:
        """Restart from ``initial_n`` (N)."""
        self._state = _check_initial(self.limits, initial_n).copy()

    def step(self, command_n: ArrayLike, dt_s: float) -> Array:
        """Advance one sample.

        Parameters
        ----------
        command_n:
            Commanded force per channel, N, same shape as the state.
        dt_s:
            Sample time, s, > 0.

        Returns
        -------
        delivered_n:
            Delivered force per channel, N, in ``[0, f_max]``.

        Raises
        ------
        ValueError
            On a non-finite command, a shape mismatch or a bad ``dt_s``.
        """
        dt = _check_dt(dt_s)
        command = np.asarray(command_n, dtype=float)
        if command.shape != self._state.shape:
            raise ValueError(f"command shape {command.shape} != channel shape {self._state.shape}")
        # Plain Python over the (two) channels: several times cheaper than numpy calls on tiny
        # arrays, and this runs once per control sample.
        limits = self.limits
        f_max, snap = limits.f_max_n, _snap_n(limits)
        rise, fall = limits.rise_rate_n_per_s * dt, limits.fall_rate_n_per_s * dt
        new = []
        for goal, state in zip(command.ravel().tolist(), self._state.ravel().tolist(), strict=True):
            if not math.isfinite(goal):
                raise ValueError("command_n contains non-finite values")
            goal = min(max(goal, 0.0), f_max)
            delta = goal - state
            state += rise if delta > rise else (-fall if delta < -fall else delta)
            new.append(goal if abs(goal - state) <= snap else state)
        self._state = np.array(new).reshape(self._state.shape)
        return self._state.copy()


def apply_slew_limits(
    commands_n: ArrayLike, dt_s: float, limits: PamLimits, *, initial_n: ArrayLike = 0.0
) -> Array:
    """Force limits and slew rates applied to a whole open-loop command profile.

    Same result as calling :meth:`SlewLimiter.step` once per sample.

    Parameters
    ----------
    commands_n:
        Commanded forces, N, time along axis 0 (shape ``(n_samples, ...)``).
    dt_s:
        Uniform sample time, s, > 0.
    limits:
        Force range and slew rates.
    initial_n:
        Delivered force before the first sample, N, broadcast to ``commands_n.shape[1:]``.

    Returns
    -------
    Delivered forces, N, shape of ``commands_n``.

    Raises
    ------
    ValueError
        On a non-finite command or initial value, or a bad ``dt_s``.

    Examples
    --------
    >>> limits = PamLimits(rise_rate_n_per_s=160.0, fall_rate_n_per_s=160.0)
    >>> apply_slew_limits([80.0] * 6, 0.1, limits).tolist()
    [16.0, 32.0, 48.0, 64.0, 80.0, 80.0]
    """
    dt = _check_dt(dt_s)
    target = limits.clip(commands_n)
    if target.ndim == 0:
        raise ValueError("commands_n needs a time axis (axis 0)")
    initial = np.broadcast_to(_check_initial(limits, initial_n), target.shape[1:])
    if limits.is_ideal or target.shape[0] == 0:
        return target
    rise, fall = limits.rise_rate_n_per_s * dt, limits.fall_rate_n_per_s * dt
    steps = np.diff(target, axis=0, prepend=initial[None])
    if np.all(steps <= rise) and np.all(steps >= -fall):
        return target  # the whole profile already respects the rates
    # The limiter is a nonlinear recursion; a plain-Python loop per channel is ~10x faster than
    # per-sample numpy calls on short rows.
    snap = _snap_n(limits)
    flat = target.reshape(target.shape[0], -1)
    out = np.empty_like(flat)
    for channel, start in enumerate(initial.reshape(-1).tolist()):
        state = start
        column = flat[:, channel].tolist()
        result = [0.0] * len(column)
        for k, goal in enumerate(column):
            delta = goal - state
            state = state + (rise if delta > rise else (-fall if delta < -fall else delta))
            if abs(goal - state) <= snap:
                state = goal
            result[k] = state
        out[:, channel] = result
    return out.reshape(target.shape)


@dataclass(frozen=True, kw_only=True)
class PamModel:
    """Static Daerden-Lefeber parameters of one PAM (thesis Eq. 2.1-2.2).

    The thesis gives no PAM dimensions (Sec. 3.4.1: only the 80 N maximum is known). These
    defaults are a plausible braided (McKibben-type) muscle sized for the calibrated default
    brace (:func:`kneebrace.calibration.default_brace_geometry`): over the poses of every
    Chapter-5 run (0-90 deg flexion, gait) its line is about 70-120 mm long; lines up to 100 mm
    mean 0-30 % contraction, inside the 25-40 % a PAM can contract (Sec. 2.5), where 80 N needs
    at most about 400 kPa; longer lines (deep flexion) stretch the muscle and are evaluated at
    rest length. The thesis itself notes that one PAM cannot cover 0-90 deg comfortably
    (Sec. 2.6.1).

    Attributes
    ----------
    rest_length_mm:
        Length ``l_0`` at rest (unpressurised, braid fully extended), mm, > 0. Default 100 mm:
        just longer than the calibrated brace's line over 0-60 deg of gait flexion.
    rest_diameter_mm:
        Diameter ``D_0`` at rest, mm, > 0. Default 16 mm.
    braid_angle_deg:
        Braid (pitch) angle ``theta_0`` at rest, deg, in (0, 54.7) (54.7 deg, where
        ``tan^2 = 2``, is where the bracket of Eq. 2.2 vanishes at rest). Default 25 deg,
        within the 20-30 deg typical of braided muscles (Daerden and Lefeber 2002).
    max_pressure_kpa:
        Highest gauge pressure the supply and bladder allow, kPa, > 0. Default 500 kPa (5 bar,
        below a common 6-8 bar lab supply).
    """

    rest_length_mm: float = 100.0
    rest_diameter_mm: float = 16.0
    braid_angle_deg: float = 25.0
    max_pressure_kpa: float = 500.0

    def __post_init__(self) -> None:
        for name in ("rest_length_mm", "rest_diameter_mm", "max_pressure_kpa"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0, got {value!r}")
        if not (np.isfinite(self.braid_angle_deg) and 0 < self.braid_angle_deg < 54.7):
            raise ValueError(f"braid_angle_deg must lie in (0, 54.7), got {self.braid_angle_deg!r}")

    @property
    def area_mm2(self) -> float:
        """Rest cross-section ``pi D_0^2 / 4``, mm^2."""
        return float(np.pi * self.rest_diameter_mm**2 / 4.0)

    @cached_property
    def _bracket_coefficients(self) -> tuple[float, float]:
        theta = math.radians(self.braid_angle_deg)
        return 3.0 / math.tan(theta) ** 2, 1.0 / math.sin(theta) ** 2

    @property
    def max_contraction(self) -> float:
        """Contraction where the bracket of Eq. 2.2 reaches zero (no force at any pressure)."""
        return float(1.0 - 1.0 / (np.sqrt(3.0) * np.cos(np.deg2rad(self.braid_angle_deg))))


DEFAULT_PAM_MODEL = PamModel()


def contraction_ratio(length_mm: ArrayLike, model: PamModel = DEFAULT_PAM_MODEL) -> Array:
    """Contraction ``epsilon = (l_0 - l) / l_0`` (thesis Eq. 2.1); negative when stretched."""
    length = _finite(length_mm, "length_mm")
    return (model.rest_length_mm - length) / model.rest_length_mm


def _bracket(contraction: Array, model: PamModel) -> Array:
    a, b = model._bracket_coefficients
    return a * (1.0 - contraction) ** 2 - b


def daerden_lefeber_force_n(
    pressure_kpa: ArrayLike, contraction: ArrayLike, model: PamModel = DEFAULT_PAM_MODEL
) -> Array:
    """Static PAM force, Eq. 2.2 exactly as written (thesis Sec. 2.5; Daerden and Lefeber 2002).

    Parameters
    ----------
    pressure_kpa:
        Gauge pressure, kPa.
    contraction:
        Contraction ratio ``epsilon`` (Eq. 2.1), dimensionless.
    model:
        PAM dimensions.

    Returns
    -------
    Force in N. Negative beyond :attr:`PamModel.max_contraction`, where the equation has no
    physical meaning (a PAM cannot push); :func:`pam_output` handles that case.
    """
    pressure = _finite(pressure_kpa, "pressure_kpa")
    eps = _finite(contraction, "contraction")
    return model.area_mm2 * pressure * _KPA_TO_N_PER_MM2 * _bracket(eps, model)


def pressure_for_force_kpa(
    force_n: ArrayLike, contraction: ArrayLike, model: PamModel = DEFAULT_PAM_MODEL
) -> Array:
    """Pressure that Eq. 2.2 needs for ``force_n`` at ``contraction``, kPa (its inverse).

    ``inf`` where the bracket is <= 0 and the force is positive (no pressure suffices); the
    result may exceed :attr:`PamModel.max_pressure_kpa` (see :func:`pam_output`).

    Raises
    ------
    ValueError
        On non-finite input or a negative force.
    """
    force = _finite(force_n, "force_n")
    if force.min(initial=0.0) < 0:
        raise ValueError("force_n must be >= 0: a PAM can only pull")
    gain = model.area_mm2 * _KPA_TO_N_PER_MM2 * _bracket(_finite(contraction, "contraction"), model)
    with np.errstate(divide="ignore", invalid="ignore"):
        pressure = np.where(gain > 0, force / np.where(gain > 0, gain, 1.0), np.inf)
    return np.asarray(np.where(force == 0, 0.0, pressure), dtype=float)


@dataclass(frozen=True)
class PamOutput:
    """What the PAMs deliver, per channel (arrays of one shape).

    Attributes
    ----------
    force_n:
        Delivered force, N (the command if reachable, else the largest reachable force).
    pressure_kpa:
        Pressure that delivers ``force_n`` at the current length (Eq. 2.2), kPa.
    contraction:
        Contraction ratio ``epsilon`` (Eq. 2.1) at the current length.
    reachable:
        False where the command could not be delivered (pressure limit or contraction limit).
    """

    force_n: Array
    pressure_kpa: Array
    contraction: Array
    reachable: npt.NDArray[np.bool_]


def pam_output(
    force_command_n: ArrayLike, length_mm: ArrayLike, model: PamModel = DEFAULT_PAM_MODEL
) -> PamOutput:
    """Force, pressure and reachability of PAMs commanded ``force_command_n`` at ``length_mm``.

    A PAM longer than its rest length is taken as held at rest length (braid fully extended):
    the force law is evaluated at ``max(epsilon, 0)``, which asks for the larger, conservative
    pressure. Arguments broadcast.

    Parameters
    ----------
    force_command_n:
        Commanded force, N, >= 0 (after :class:`PamLimits` and slew limiting).
    length_mm:
        PAM line length, mm, > 0 (:func:`kneebrace.geometry.pam_lengths_mm`).
    model:
        PAM dimensions and pressure limit.

    Raises
    ------
    ValueError
        On non-finite input, a negative command or a non-positive length.
    """
    command = _finite(force_command_n, "force_command_n")
    if command.min(initial=0.0) < 0:
        raise ValueError("force_command_n must be >= 0: a PAM can only pull")
    length = _finite(length_mm, "length_mm")
    if length.min(initial=1.0) <= 0:
        raise ValueError("length_mm must be > 0")
    command, length = np.broadcast_arrays(command, length)
    eps = contraction_ratio(length, model)
    gain = model.area_mm2 * _KPA_TO_N_PER_MM2 * _bracket(np.maximum(eps, 0.0), model)  # N/kPa
    capacity = np.where(gain > 0, gain * model.max_pressure_kpa, 0.0)
    force = np.minimum(command, capacity)
    reachable = command <= capacity * (1.0 + 1e-12)
    with np.errstate(divide="ignore", invalid="ignore"):
        pressure = np.where(gain > 0, force / np.where(gain > 0, gain, 1.0), 0.0)
    return PamOutput(
        force_n=np.asarray(force, dtype=float),
        pressure_kpa=np.asarray(np.minimum(pressure, model.max_pressure_kpa), dtype=float),
        contraction=np.asarray(eps, dtype=float),
        reachable=np.asarray(reachable, dtype=bool),
    )


class PamActuators:
    """Both PAMs per sample: limits and slew (:class:`SlewLimiter`), then Eq. 2.2 pressure.

    The slew state follows the *delivered* force, so a PAM that could not reach its command
    ramps on from what it actually produced.

    Parameters
    ----------
    limits:
        Force range and slew rates.
    model:
        PAM dimensions and pressure limit.
    initial_n:
        Delivered force before the first step per channel, N (default medial, lateral at 0 N).
    """

    def __init__(
        self,
        limits: PamLimits | None = None,
        model: PamModel = DEFAULT_PAM_MODEL,
        *,
        initial_n: ArrayLike = (0.0, 0.0),
    ) -> None:
        self.limits = PamLimits() if limits is None else limits
        self.model = model
        self._limiter = SlewLimiter(self.limits, initial_n=initial_n)

    def set_limits(self, limits: PamLimits) -> None:
        """New force range and slew rates from the next sample on; the delivered force stays
        (clipped into the new range)."""
        state = np.clip(self._limiter.delivered_n, 0.0, limits.f_max_n)
        self.limits = limits
        self._limiter = SlewLimiter(limits, initial_n=state)

    def step(self, command_n: ArrayLike, length_mm: ArrayLike, dt_s: float) -> PamOutput:
        """One sample: commanded forces (N) at the current PAM lengths (mm) over ``dt_s`` (s)."""
        lengths = _finite(length_mm, "length_mm")  # checked first: a bad call changes no state
        channels = self._limiter.delivered_n.shape
        if lengths.shape != channels:
            raise ValueError(f"length shape {lengths.shape} != channel shape {channels}")
        if lengths.min(initial=1.0) <= 0:
            raise ValueError("length_mm must be > 0")
        slewed = self._limiter.step(command_n, dt_s)
        out = pam_output(slewed, lengths, self.model)
        self._limiter.reset(out.force_n)
        return out


__all__ = [
    "DEFAULT_PAM_MODEL",
    "PamActuators",
    "PamLimits",
    "PamModel",
    "PamOutput",
    "SlewLimiter",
    "apply_slew_limits",
    "contraction_ratio",
    "daerden_lefeber_force_n",
    "pam_output",
    "pressure_for_force_kpa",
]
