""":class:`KernelLoop`: one live closed loop on the kernel, stepped ``n`` samples at a time.

What the dashboard needs of a loop, in the shape phase 2 of issue 12 will plug in: ``step`` a
chunk of samples and get arrays back, change settings live (controller, supervisor limits, PAM
limits), and the rare operations that stay in Python on the state arrays (reset, reset the
learning, reset a fault, change the ILC period when the gait changes, swap the patient model).
The state is the kernel's struct-of-arrays with one run (:mod:`kneebrace.kernel.state`); its size
is fixed by the ILC period and the log size (:attr:`KernelLoop.state_bytes`).
"""

from __future__ import annotations

import threading
from collections.abc import Mapping, Sequence

import numpy as np
import numpy.typing as npt

from kneebrace.actuators import PamLimits
from kneebrace.control.controller import ControllerSettings
from kneebrace.control.ilc import _check_period  # the ILC's own period validation
from kneebrace.kernel import loop as compiled
from kneebrace.kernel._jit import DirectCall
from kneebrace.kernel.control import AP, IE
from kneebrace.kernel.io import column_slots, loop_inputs, typed_column
from kneebrace.kernel.loop import COLUMNS
from kneebrace.kernel.pack import (
    LoopModel,
    SettingsArrays,
    new_settings,
    pack_models,
    write_controller_settings,
    write_pam_settings,
)
from kneebrace.kernel.state import (
    RUNNING,
    ControllerStateArrays,
    StateArrays,
    bytes_per_run,
    new_state,
)
from kneebrace.kernel.supervision import KernelSupervisor
from kneebrace.safety import FaultState, SafetyLimits

Array = npt.NDArray[np.float64]


run_samples = DirectCall(compiled.run_samples)


class KernelLoop:
    """One closed loop (controller -> supervisor -> PAMs -> plant) on the compiled kernel.

    Parameters
    ----------
    model:
        The patient's plant, brace, inverse plant and PAMs.
    settings:
        Thesis-controller settings.
    safety_limits:
        Supervisor limits.
    pam_limits:
        PAM force range and slew.
    period_samples:
        ILC iteration length (the gait cycle), samples.
    dt_s:
        Sample period, s.
    record:
        Columns :meth:`step` returns (default: all of :data:`kneebrace.kernel.loop.COLUMNS`).
    log_size:
        Supervisor events kept per log.
    """

    def __init__(
        self,
        model: LoopModel,
        *,
        settings: ControllerSettings,
        safety_limits: SafetyLimits,
        pam_limits: PamLimits,
        period_samples: int,
        dt_s: float,
        record: Sequence[str] = COLUMNS,
        log_size: int = 1000,
    ) -> None:
        self._model = pack_models([model])
        self._max_iterations = model.plant.max_iterations
        arrays = new_settings(1, dt_s=dt_s)
        write_controller_settings(arrays.controller, 0, settings)
        write_pam_settings(arrays.pam, 0, pam_limits)
        self._arrays = arrays
        self._settings = settings
        self._pam_limits = pam_limits
        self.supervisor = KernelSupervisor(safety_limits, dt_s=dt_s, log_size=log_size)
        state = new_state([_check_period(period_samples)], log_size=1)
        self._plant_state = state.plant
        self._controller_state = state.controller
        self._pam_state = state.pam
        self._record = tuple(record)
        self._slot = column_slots(self._record)
        self._lock = threading.RLock()

    # -- stepping ---------------------------------------------------------------------------
    def step(
        self,
        flexion_deg: npt.ArrayLike,
        ap_force_n: npt.ArrayLike,
        ie_torque_nmm: npt.ArrayLike,
        reference_ap_mm: npt.ArrayLike,
        reference_ie_deg: npt.ArrayLike,
        *,
        sensor_ap_offset_mm: npt.ArrayLike | None = None,
        sensor_ie_offset_deg: npt.ArrayLike | None = None,
        sensor_missing: npt.ArrayLike | None = None,
    ) -> dict[str, npt.NDArray[np.generic]]:
        """Advance ``n`` samples (the length of ``flexion_deg``); the recorded columns.

        Parameters
        ----------
        flexion_deg, ap_force_n, ie_torque_nmm:
            External conditions per sample (deg, N, N*mm), inside the operating range.
        reference_ap_mm, reference_ie_deg:
            Reference (ACL-intact) motion per sample, mm and deg, finite.
        sensor_ap_offset_mm, sensor_ie_offset_deg:
            Added to the true pose before it is reported (sensor noise, mm and deg; default 0).
            NaN or inf makes that sample's reading non-finite: the supervisor latches a fault.
        sensor_missing:
            True where the sensor reports nothing (default none): the watchdog's path.

        Raises
        ------
        OperatingRangeError
            If an input is outside the operating range (nothing is stepped).
        RuntimeError
            If the braced knee's equilibrium does not converge (the loop stops there).
        """
        inputs = loop_inputs(
            1,
            flexion_deg=flexion_deg,
            ap_force_n=ap_force_n,
            ie_torque_nmm=ie_torque_nmm,
            reference_ap_mm=reference_ap_mm,
            reference_ie_deg=reference_ie_deg,
            sensor_ap_offset_mm=sensor_ap_offset_mm,
            sensor_ie_offset_deg=sensor_ie_offset_deg,
            sensor_missing=sensor_missing,
        )
        n = inputs.flexion_deg.shape[1]
        recorded = np.zeros((1, len(self._record), n))
        with self._lock:
            done = run_samples(
                self._model, self._settings_arrays(), self._state_arrays(), 0, inputs, n,
                recorded, self._slot,
            )  # fmt: skip
            self.supervisor.stepped_by_kernel()
        if done < n:
            raise RuntimeError(
                f"braced-knee equilibrium did not converge in {self._max_iterations} iterations "
                f"(sample {done} of this step)"
            )
        return {name: typed_column(name, recorded[0, i]) for i, name in enumerate(self._record)}

    # -- settings ---------------------------------------------------------------------------
    @property
    def settings(self) -> ControllerSettings:
        return self._settings

    def update(self, settings: ControllerSettings) -> None:
        """New controller settings from the next sample on; the learned signals are kept
        (``ThesisController.update``: a new relaxation restarts the feedforward, anti-windup
        clamps the learned signals at once)."""
        with self._lock:
            write_controller_settings(self._arrays.controller, 0, settings)
            c = self._controller_state
            if settings.relaxation != self._settings.relaxation:
                c.feedforward[0] = 0.0
            self._settings = settings
            if settings.anti_windup:
                f_max = settings.f_max_n
                np.clip(c.ilc_signal[0, AP], 0.0, f_max, out=c.ilc_signal[0, AP])
                np.clip(c.ilc_signal[0, IE], -f_max, f_max, out=c.ilc_signal[0, IE])

    def update_limits(self, limits: SafetyLimits | Mapping[str, object]) -> SafetyLimits:
        """New supervisor limits (:meth:`KernelSupervisor.update_limits`)."""
        with self._lock:
            return self.supervisor.update_limits(limits)

    @property
    def pam_limits(self) -> PamLimits:
        return self._pam_limits

    def update_pam_limits(self, limits: PamLimits) -> None:
        """New PAM range and slew; the PAMs go on from the forces they deliver now.

        Raises
        ------
        ValueError
            If a PAM delivers more than the new ``f_max_n`` now (as ``PamActuators`` refuses such
            an initial force); nothing changes.
        """
        with self._lock:
            delivered = self._pam_state.delivered_n[0]
            if not isinstance(limits, PamLimits):
                raise TypeError("limits must be PamLimits")
            if delivered.max() > limits.f_max_n:
                raise ValueError(
                    f"the PAMs deliver {delivered.max():g} N, more than f_max_n = "
                    f"{limits.f_max_n:g} N; lower f_max through the supervisor first"
                )
            write_pam_settings(self._arrays.pam, 0, limits)
            self._pam_limits = limits

    def set_model(self, model: LoopModel) -> None:
        """Swap the patient model (plant, brace, inverse plant, PAMs); the state goes on."""
        with self._lock:
            self._model = pack_models([model])
            self._max_iterations = model.plant.max_iterations

    # -- rare operations on the state -------------------------------------------------------
    def reset(self) -> None:
        """Back to an unactuated knee (``ClosedLoop.reset``): forget the measured pose, the
        sample count and the PAMs' slew state; the controller and supervisor go on."""
        with self._lock:
            p = self._plant_state
            p.has_pose[0] = False
            p.sequence[0] = 0
            p.status[0] = RUNNING
            self._pam_state.delivered_n[0] = 0.0

    def reset_learning(self) -> None:
        """Forget the learned ILC signals and the feedforward state
        (``ThesisController.reset_learning``): zero signals (clamped), phase 0."""
        with self._lock:
            c = self._controller_state
            c.ilc_signal[0] = 0.0
            c.ilc_phase[0] = 0
            c.ilc_iteration[0] = 0
            c.ilc_pending[0] = -1
            c.feedforward[0] = 0.0
            c.has_previous_reference[0] = False

    def play_back_to_phase(self, phase: int) -> None:
        """Step the ILC without learning until it outputs sample ``phase`` next (what
        ``ArimotoILC.step(None)`` does), e.g. to keep an iteration one gait cycle after
        :meth:`reset_learning`."""
        with self._lock:
            c = self._controller_state
            period = int(c.ilc_period[0])
            if not 0 <= phase < period:
                raise ValueError(f"phase must be in [0, {period}), got {phase}")
            for dof in (AP, IE):
                while c.ilc_phase[0, dof] != phase:
                    c.ilc_pending[0, dof] = c.ilc_phase[0, dof]
                    c.ilc_phase[0, dof] += 1
                    if c.ilc_phase[0, dof] == period:
                        c.ilc_phase[0, dof] = 0
                        c.ilc_iteration[0, dof] += 1

    def set_period(self, period_samples: int) -> None:
        """Change the ILC iteration length, keeping the learned shape over the cycle
        (``ArimotoILC.set_period``: periodic linear re-sampling; phase and pending update move
        to the same point of the cycle)."""
        new_n = _check_period(period_samples)
        with self._lock:
            c = self._controller_state
            old_n = int(c.ilc_period[0])
            if new_n == old_n:
                return
            if new_n > c.ilc_signal.shape[2]:
                grown = np.zeros((1, 2, new_n))
                grown[:, :, : c.ilc_signal.shape[2]] = c.ilc_signal
                c = c._replace(ilc_signal=grown)
            old_phase = np.arange(old_n) / old_n
            new_phase = np.arange(new_n) / new_n
            for dof in (AP, IE):
                signal = np.interp(new_phase, old_phase, c.ilc_signal[0, dof, :old_n], period=1.0)
                c.ilc_signal[0, dof, :new_n] = signal
                phase = round(int(c.ilc_phase[0, dof]) * new_n / old_n) % new_n
                c.ilc_phase[0, dof] = phase
                if c.ilc_pending[0, dof] >= 0:
                    c.ilc_pending[0, dof] = (phase - 1) % new_n
            c.ilc_period[0] = new_n
            self._controller_state = c
            self.update(self._settings)  # re-applies the anti-windup clamp

    def reset_fault(self) -> bool:
        """The clinician's fault reset (:meth:`KernelSupervisor.reset`); True if it cleared."""
        with self._lock:
            return self.supervisor.reset()

    # -- readouts ---------------------------------------------------------------------------
    @property
    def fault(self) -> FaultState | None:
        return self.supervisor.fault

    def fault_log(self) -> list[dict[str, object]]:
        """The supervisor's events, oldest first, JSON-safe."""
        return self.supervisor.fault_log()

    @property
    def sample_count(self) -> int:
        """Samples stepped since construction or :meth:`reset`."""
        return int(self._plant_state.sequence[0])

    @property
    def period_samples(self) -> int:
        return int(self._controller_state.ilc_period[0])

    @property
    def ilc_phase(self) -> int:
        """Sample of the ILC iteration the next step plays."""
        return int(self._controller_state.ilc_phase[0, AP])

    def learned_signal_n(self) -> tuple[Array, Array]:
        """Copies of the learned AP and IE signals over one iteration, N."""
        c = self._controller_state
        n = self.period_samples
        return c.ilc_signal[0, AP, :n].copy(), c.ilc_signal[0, IE, :n].copy()

    @property
    def delivered_n(self) -> tuple[float, float]:
        """Forces the PAMs delivered in the last sample, N."""
        d = self._pam_state.delivered_n[0]
        return float(d[0]), float(d[1])

    @property
    def state_bytes(self) -> int:
        """Memory of this run's state arrays, bytes (fixed by the ILC period and log size)."""
        return bytes_per_run(self._state_arrays())

    # -- internals --------------------------------------------------------------------------
    def _settings_arrays(self) -> SettingsArrays:
        return self._arrays._replace(supervisor=self.supervisor.settings_arrays)

    def _state_arrays(self) -> StateArrays:
        return StateArrays(
            plant=self._plant_state,
            controller=self._controller_state,
            supervisor=self.supervisor.state_arrays,
            pam=self._pam_state,
        )

    @property
    def controller_state(self) -> ControllerStateArrays:
        """The controller's state arrays (row 0), read-only use."""
        return self._controller_state
