"""The one closed loop of the brace, and the one place it is built from a patient and settings.

One module of about 580 lines on purpose: the translation of settings into limits, plant and
inverse plant and the loop they run in are the one place where settings become a running
brace; split, a reader could not check in one sitting that every interface runs what the
profile says.

One sample of :class:`ClosedLoop` is the same for a batch run (:func:`kneebrace.simulation.
simulate`), a REST job, the CLI, the Chapter 5 experiments and the live dashboard
(:class:`kneebrace.live.LiveRun`), because they all step the one compiled implementation of it,
:mod:`kneebrace.kernel` (``docs/architecture.md``, "Compiled kernel"):

1. the sensors report the braced knee as it was at the end of the previous sample (a real sensor
   is one sample old) and the flexion now; a :data:`Sensor` model adds noise (to AP, IE and
   flexion: the controller and the supervisor read the measured flexion, the plant bends at the
   true one), NaN or dropouts;
2. the controller of the settings turns the reference (the ACL-intact knee under the same
   loads, thesis Sec. 4.3) and that measurement into a request for both PAMs: the
   phase-learning controller (default, :mod:`kneebrace.control.phase_learning`) or the thesis
   controller (inverse plant, Arimoto ILC, Appendix E; the reference is
   :class:`~kneebrace.control.controller.ThesisController`);
3. the safety supervisor turns the request into the PAM command (limits, slew, faults, watchdog,
   soft limits); the PAM stage reads that command and nothing else (``docs/safety.md``);
4. the PAM model applies the actuator's own force range, slew rates (thesis Sec. 5.5) and the
   pressure it needs (Eq. 2.2);
5. the static plant solves the braced knee's equilibrium under the delivered forces.

:func:`build_closed_loop` makes that loop from :class:`~kneebrace.settings.BraceSettings` (and
:func:`run_config` one run of a cohort batch, :func:`kneebrace.kernel.run_batch`);
:func:`patient_plant` makes the plant from a :class:`~kneebrace.patient.Patient`. What the
settings mean for each part is decided here once:

* the controller and the supervisor use the clinician's ``f_max_n``; the PAM model keeps the
  PAM's rating (80 N) as its hardware range, so a lowered ``f_max_n`` is ramped into by the
  supervisor at the fall rate;
* the clinician's ``slew_rate_n_per_s`` is both the PAM model's rise/fall rate and the
  supervisor's slew limit; after a fault the supervisor ramps down at 16 N_max/s, or at the
  slew rate if that is slower;
* the inverse plant is identified on the controller's model of the braced knee (the patient's,
  unless a ``controller_model`` models mismatch) over the PAM's full range (so a live change of
  ``f_max_n`` needs no new identification) at every fitted flexion angle of the knee (or only at
  the fixed angle of a discrete-flexion run); the phase-learning controller's Jacobian comes
  from the same controller model;
* the simulated sensor is noise-free, so bit-identical readings are not taken as frozen (a
  stuck sequence number still is).
"""

from __future__ import annotations

import dataclasses
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Final

import numpy as np
import numpy.typing as npt

from kneebrace.actuators import PamLimits
from kneebrace.control.ilc import _check_period  # the ILC's own period validation
from kneebrace.control.inverse_plant import (
    FINE_AP_EXTENSION_N,
    FINE_FLEXION_GRID_DEG,
    INVERSE_PLANT_VARIANTS,
    InversePlantTables,
    InversePlantVariant,
    identify_inverse_plant,
)
from kneebrace.conventions import PAM_MAX_FORCE_N
from kneebrace.geometry import BraceGeometry
from kneebrace.kernel.batch import step_runs
from kneebrace.kernel.control import AP, IE
from kneebrace.kernel.io import (
    PERFECT_SENSOR,
    column_slots,
    loop_inputs,
    sensor_arrays,
    typed_columns,
)
from kneebrace.kernel.loop import COLUMNS, LoopInputs, SensorArrays
from kneebrace.kernel.pack import (
    LoopModel,
    RunConfig,
    SettingsArrays,
    new_settings,
    pack_models,
    write_controller_settings,
    write_pam_settings,
)
from kneebrace.kernel.phase_learning import MARGIN_N
from kneebrace.kernel.state import (
    ControllerStateArrays,
    StateArrays,
    bytes_per_run,
    new_state,
    raise_for_status,
    reset_phase_learning,
)
from kneebrace.kernel.supervision import KernelSupervisor
from kneebrace.model import build_plant, default_plant
from kneebrace.patient import Patient
from kneebrace.plant import KneeBracePlant
from kneebrace.safety import FaultState, SafetyLimits
from kneebrace.settings import BraceSettings

__all__ = [
    "COLUMNS",
    "ControllerModel",
    "FAULT_RAMP_N_PER_S",
    "ClosedLoop",
    "LoopInputs",
    "Sensor",
    "SensorReadings",
    "StrideHook",
    "build_closed_loop",
    "identify_patient_inverse_plant",
    "pam_limits_for",
    "patient_plant",
    "run_config",
    "safety_limits_for",
]

Array = npt.NDArray[np.float64]

#: Ramp to zero after a supervisor fault, N/s (16 N_max/s, the supervisor's default); never
#: faster than the clinician's slew rate (the supervisor requires ramp <= fall rate).
FAULT_RAMP_N_PER_S = 16.0 * PAM_MAX_FORCE_N


def safety_limits_for(settings: BraceSettings) -> SafetyLimits:
    """The supervisor's limits for these settings (see the module docstring)."""
    return SafetyLimits(
        f_max_n=settings.f_max_n,
        rise_rate_n_per_s=settings.slew_rate_n_per_s,
        fall_rate_n_per_s=settings.slew_rate_n_per_s,
        fault_ramp_rate_n_per_s=min(FAULT_RAMP_N_PER_S, settings.slew_rate_n_per_s),
        watchdog_identical_values=False,
        soft_limits=settings.soft_limits,
    )


def pam_limits_for(settings: BraceSettings) -> PamLimits:
    """The PAM model's limits: the 80 N rating, rise and fall at the clinician's slew rate."""
    return PamLimits(
        f_max_n=PAM_MAX_FORCE_N,
        rise_rate_n_per_s=settings.slew_rate_n_per_s,
        fall_rate_n_per_s=settings.slew_rate_n_per_s,
    )


def patient_plant(patient: Patient) -> tuple[KneeBracePlant, BraceGeometry]:
    """The plant of a patient's fitted knees with the default brace on the patient's side.

    Raises
    ------
    KneebraceDataError
        An uploaded laxity table that cannot be read or fitted.
    """
    _, base_geometry = default_plant()
    geometry = dataclasses.replace(base_geometry, knee_side=patient.knee_side)
    knees = patient.knee_models
    return build_plant(intact=knees["intact"], deficient=knees["deficient"], geometry=geometry), (
        geometry
    )


def identify_patient_inverse_plant(
    plant: KneeBracePlant,
    *,
    flexion_deg: Sequence[float] | None = None,
    variant: InversePlantVariant = "fine",
) -> InversePlantTables:
    """The inverse plant of this braced knee (thesis Sec. 4.4.1) over the PAM's 0-80 N range.

    ``variant`` (:mod:`kneebrace.control.inverse_plant`): ``"fine"`` (default) identifies every
    1 deg of flexion, blends the displacement between angles and extends the AP sweep beyond the
    PAMs' range, which keeps the Eq. 4.1 loop's gain below its stability limit;
    ``"thesis"`` identifies only at the injured knee's fitted flexion angles and blends the
    force, as the thesis's set-up (its loop gain exceeds 3 between 3 and
    28 deg and under load: the PAM commands chatter). ``flexion_deg``
    replaces the variant's grid (a fixed-flexion run identifies at its own angle).
    """
    if variant not in INVERSE_PLANT_VARIANTS:
        raise ValueError(f"variant must be one of {INVERSE_PLANT_VARIANTS}, got {variant!r}")
    if flexion_deg is not None:
        grid = tuple(flexion_deg)
    elif variant == "fine":
        grid = FINE_FLEXION_GRID_DEG
    else:
        grid = plant.deficient.fitted_flexion_deg  # type: ignore[attr-defined]
    return identify_inverse_plant(
        plant,
        flexion_deg=tuple(float(a) for a in grid),
        f_max_n=PAM_MAX_FORCE_N,
        extrapolation="linear",
        between_angles="displacement" if variant == "fine" else "force",
        extend_to_n=FINE_AP_EXTENSION_N if variant == "fine" else None,
    )


def run_config(
    settings: BraceSettings,
    *,
    period_samples: int,
    relaxation: float = 0.5,
    model: int = 0,
) -> RunConfig:
    """One run of a cohort batch (:func:`kneebrace.kernel.run_batch`) with these settings: the
    same supervisor and PAM limits as :func:`build_closed_loop`."""
    return RunConfig(
        settings=settings,
        safety=safety_limits_for(settings),
        pam_limits=pam_limits_for(settings),
        period_samples=period_samples,
        relaxation=relaxation,
        model=model,
    )


@dataclass(frozen=True)
class SensorReadings:
    """What a :data:`Sensor` reports over ``n`` samples, relative to the true pose.

    Each field is a scalar (every sample) or an array of ``n`` values.

    Attributes
    ----------
    ap_offset_mm:
        Added to the true AP displacement, mm (noise, a bias); NaN or inf makes that reading
        non-finite (the supervisor latches a fault).
    ie_offset_deg:
        Added to the true IE rotation, deg.
    flexion_offset_deg:
        Added to the true flexion the controller and the supervisor read, deg (the plant bends at
        the true flexion; a missing sample reports no flexion either).
    missing:
        True where the sensor reports nothing (a dropout: the watchdog's path).
    """

    ap_offset_mm: npt.ArrayLike = 0.0
    ie_offset_deg: npt.ArrayLike = 0.0
    missing: npt.ArrayLike = False
    flexion_offset_deg: npt.ArrayLike = 0.0


#: A sensor model: ``sensor(first_sample, n)`` says what the sensors report over samples
#: ``first_sample .. first_sample + n - 1`` of the run (counted from 0 since the loop was built).
Sensor = Callable[[int, int], SensorReadings]

#: Called after the last sample of each stride (ILC iteration) and before the next is stepped,
#: with the loop: a controller that updates its memory once per stride in Python (for example by
#: solving a small optimisation) does so here, on :attr:`ClosedLoop.controller_state`.
StrideHook = Callable[["ClosedLoop"], None]

#: The controller's own model of the knee and brace, ``(plant, geometry)`` (another fit, the
#: uncalibrated geometry: model mismatch); None = the patient's plant.
ControllerModel = tuple[KneeBracePlant, BraceGeometry]

#: Columns a loop records by default (everything :func:`kneebrace.simulation.simulate` keeps).
SIMULATION_COLUMNS: Final = COLUMNS


def build_closed_loop(
    *,
    plant: KneeBracePlant,
    geometry: BraceGeometry,
    settings: BraceSettings,
    period_samples: int,
    dt_s: float,
    tables: InversePlantTables | None = None,
    inverse_plant_relaxation: float = 0.5,
    controller_model: ControllerModel | None = None,
) -> ClosedLoop:
    """The closed loop for these settings: controller -> supervisor -> PAMs -> plant.

    Parameters
    ----------
    plant, geometry:
        The knee plant and the brace geometry it was built with (:func:`patient_plant`).
    settings:
        The clinician's settings.
    period_samples:
        The gait cycle in samples (the ILC iteration, thesis Sec. 4.4.2).
    dt_s:
        Sample period, s.
    tables:
        The thesis controller's identified inverse plant (default
        :func:`identify_patient_inverse_plant` on the controller's model).
    inverse_plant_relaxation:
        Research option of the thesis controller (0.5 default, 1 = literal Eq. 4.1).
    controller_model:
        The controller's model ``(plant, geometry)`` when it differs from the patient's (model
        mismatch); default the patient's ``plant`` and ``geometry``.
    """
    if tables is None:
        tables = identify_patient_inverse_plant(
            plant if controller_model is None else controller_model[0]
        )
    return ClosedLoop(
        plant=plant,
        geometry=geometry,
        tables=tables,
        settings=settings,
        period_samples=period_samples,
        dt_s=dt_s,
        relaxation=inverse_plant_relaxation,
        controller_model=controller_model,
    )


class ClosedLoop:
    """One closed loop (see the module docstring), stepped ``n`` samples per call.

    The state is the kernel's struct-of-arrays with one run (:mod:`kneebrace.kernel.state`);
    its size is fixed by the ILC period and the supervisor's log size (:attr:`state_bytes`).
    Settings change between calls; the rare operations (reset the learning or a fault, a new
    ILC period when the gait changes, a new knee) work on the state arrays in Python.

    Parameters
    ----------
    plant, geometry, tables:
        The patient's plant, the brace geometry it was built with and its identified inverse
        plant (:class:`kneebrace.kernel.LoopModel` checks that the kernel models them).
    settings:
        The clinician's settings.
    period_samples:
        ILC iteration length (the gait cycle), samples.
    dt_s:
        Sample period, s.
    relaxation:
        Inverse-plant relaxation alpha in (0, 1] (research option; 1 = literal Eq. 4.1).
    log_size:
        Supervisor events kept per log.
    controller_model:
        The controller's own model ``(plant, geometry)`` (None: ``plant`` and ``geometry``).
    """

    def __init__(
        self,
        *,
        plant: KneeBracePlant,
        geometry: BraceGeometry,
        tables: InversePlantTables,
        settings: BraceSettings,
        period_samples: int,
        dt_s: float,
        relaxation: float = 0.5,
        log_size: int = 1000,
        controller_model: ControllerModel | None = None,
    ) -> None:
        self._lock = threading.RLock()
        state = new_state([_check_period(period_samples)], log_size=1)
        self._plant_state = state.plant
        self._controller_state = state.controller
        self._pam_state = state.pam
        self._error_sums = np.zeros((1, 2))
        self.set_plant(plant, geometry, tables, controller_model=controller_model)
        arrays = new_settings(1, dt_s=dt_s)
        write_controller_settings(arrays.controller, 0, settings, relaxation)
        write_pam_settings(arrays.pam, 0, pam_limits_for(settings))
        self._arrays = arrays
        self._settings = settings
        self.dt_s = float(dt_s)
        self.relaxation = float(arrays.controller.relaxation[0])
        self.supervisor = KernelSupervisor(
            safety_limits_for(settings), dt_s=dt_s, log_size=log_size
        )
        #: What the sensors report (None: the true pose, exactly); see :data:`Sensor`.
        self.sensor: Sensor | None = None
        #: Python work between strides (None: none); see :data:`StrideHook`.
        self.stride_hook: StrideHook | None = None

    @staticmethod
    def inputs(
        *,
        flexion_deg: npt.ArrayLike,
        ap_force_n: npt.ArrayLike,
        ie_torque_nmm: npt.ArrayLike,
        reference_ap_mm: npt.ArrayLike,
        reference_ie_deg: npt.ArrayLike,
    ) -> LoopInputs:
        """Checked inputs for :meth:`step` (deg, N, N*mm, mm, deg per sample), read cyclically.

        Raises
        ------
        OperatingRangeError
            If flexion is outside 0-90 deg or a load beyond the hard limit
            (:func:`kneebrace.plant.check_operating_range`).
        """
        return loop_inputs(
            1,
            flexion_deg=flexion_deg,
            ap_force_n=ap_force_n,
            ie_torque_nmm=ie_torque_nmm,
            reference_ap_mm=reference_ap_mm,
            reference_ie_deg=reference_ie_deg,
        )

    # -- stepping ---------------------------------------------------------------------------
    def step(
        self,
        inputs: LoopInputs,
        n_samples: int,
        *,
        start: int = 0,
        record: Sequence[str] = SIMULATION_COLUMNS,
    ) -> dict[str, npt.NDArray[np.generic]]:
        """Advance ``n_samples`` samples; the recorded columns (:data:`COLUMNS`), ``[n]`` each.

        Sample ``j`` takes its inputs from column ``(start + j) % L`` of ``inputs``
        (:meth:`inputs`): a live run passes its gait cycle and the phase it is at.

        Raises
        ------
        RuntimeError
            If the braced knee's equilibrium does not converge (the loop stops there for good).
        UnsupervisedCommandError
            If the PAMs were stepped without a fresh supervised command.
        """
        record = tuple(record)
        recorded = np.zeros((1, len(record), n_samples))
        with self._lock:
            done = 0
            while done < n_samples:
                piece = n_samples - done
                if self.stride_hook is not None:
                    piece = min(piece, self.period_samples - self.ilc_phase)
                self._step_piece(inputs, start + done, piece, record, recorded[:, :, done:])
                done += piece
                if self.stride_hook is not None and self.ilc_phase == 0:
                    self.stride_hook(self)
        return typed_columns(record, recorded[0])

    def _step_piece(
        self,
        inputs: LoopInputs,
        start: int,
        n: int,
        record: tuple[str, ...],
        recorded: Array,
    ) -> None:
        first = self.sample_count
        sensor = PERFECT_SENSOR if self.sensor is None else self._sensor_arrays(first, n)
        out = recorded if recorded.flags.c_contiguous else np.zeros(recorded.shape)
        done = step_runs(
            self._model, self._settings_arrays(), self._state_arrays(), 0, 1, inputs, int(start),
            int(n), sensor, out, column_slots(record), self._error_sums, int(n),
        )  # fmt: skip
        if out is not recorded:
            recorded[...] = out
        self.supervisor.stepped_by_kernel()
        if done < n:
            raise_for_status(
                int(self._plant_state.status[0]),
                first + done,
                max_iterations=self.plant.max_iterations,
            )

    def _sensor_arrays(self, first: int, n: int) -> SensorArrays:
        assert self.sensor is not None
        readings = self.sensor(first, n)
        return sensor_arrays(
            1,
            n,
            ap_offset_mm=readings.ap_offset_mm,
            ie_offset_deg=readings.ie_offset_deg,
            missing=readings.missing,
            flexion_offset_deg=readings.flexion_offset_deg,
        )

    # -- settings and the knee --------------------------------------------------------------
    @property
    def settings(self) -> BraceSettings:
        return self._settings

    def apply_settings(self, settings: BraceSettings) -> None:
        """New settings from the next sample on (the dashboard's sliders); the learned signal,
        the delivered forces and the supervisor's state are kept. A change of controller kind
        goes through :meth:`restart_controller`.

        Raises
        ------
        ValueError
            If the supervisor refuses the limits (nothing changes then).
        """
        if settings.controller != self._settings.controller:
            raise ValueError("a different controller needs restart_controller")
        with self._lock:
            self.supervisor.update_limits(safety_limits_for(settings))
            write_controller_settings(self._arrays.controller, 0, settings, self.relaxation)
            # The PAM model keeps the 80 N rating: its delivered force stays in range.
            write_pam_settings(self._arrays.pam, 0, pam_limits_for(settings))
            self._settings = settings
            self._clamp_learned()

    def _clamp_learned(self) -> None:
        """Anti-windup (``ArimotoILC.bounds``): the whole learned signal is clamped at once; the
        phase-learning memory always stays within ``f_max_n`` plus its margin."""
        c = self._controller_state
        np.clip(
            c.phase_memory[0], -MARGIN_N, self._settings.f_max_n + MARGIN_N, out=c.phase_memory[0]
        )
        if self._settings.anti_windup:
            c = self._controller_state
            f_max = self._settings.f_max_n
            np.clip(c.ilc_signal[0, AP], 0.0, f_max, out=c.ilc_signal[0, AP])
            np.clip(c.ilc_signal[0, IE], -f_max, f_max, out=c.ilc_signal[0, IE])

    def restart_controller(self, settings: BraceSettings) -> None:
        """Another controller (kind) from the next sample on: nothing learned, the supervisor,
        the PAMs and the knee go on."""
        with self._lock:
            write_controller_settings(self._arrays.controller, 0, settings, self.relaxation)
            self._settings = settings
            self.reset_learning()
            self.apply_settings(settings)

    def set_plant(
        self,
        plant: KneeBracePlant,
        geometry: BraceGeometry,
        tables: InversePlantTables,
        *,
        controller_model: ControllerModel | None = None,
    ) -> None:
        """Run another knee (a new laxity upload): the learned signals, time and the supervisor
        go on; the inverse-plant feedforward starts afresh on the new tables
        (``ThesisController.set_tables``). ``controller_model``: the controller's own model
        (None: this plant)."""
        control_plant, control_geometry = (
            (None, None) if controller_model is None else controller_model
        )
        model = pack_models(
            [
                LoopModel(
                    plant=plant,
                    geometry=geometry,
                    tables=tables,
                    controller_plant=control_plant,
                    controller_geometry=control_geometry,
                )
            ]
        )
        with self._lock:
            self.plant, self.geometry, self.tables = plant, geometry, tables
            self.controller_model = controller_model
            self._model = model
            self._controller_state.feedforward[0] = 0.0

    # -- the rare operations on the state ----------------------------------------------------
    def reset_learning(self) -> None:
        """Forget the learned ILC signals and the feedforward state
        (``ThesisController.reset_learning``): zero signals, phase 0; the phase-learning
        controller starts afresh too (memory, phase estimate, error scales)."""
        with self._lock:
            c = self._controller_state
            reset_phase_learning(c, 0)
            c.ilc_signal[0] = 0.0
            c.ilc_phase[0] = 0
            c.ilc_iteration[0] = 0
            c.ilc_pending[0] = -1
            c.feedforward[0] = 0.0
            c.has_previous_reference[0] = False

    def play_back_to_phase(self, phase: int) -> None:
        """Step the ILC without learning until it outputs sample ``phase`` next (what
        ``ArimotoILC.step(None)`` does), so that one iteration stays one gait cycle."""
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
            # The phase-learning controller's nominal rate (its cadence it estimates itself).
            c.phase_nominal_rate[0] = 1.0 / new_n
            if not c.phase_armed[0]:
                c.phase_rate[0] = 1.0 / new_n
            self._controller_state = c
            self._clamp_learned()

    def reset_fault(self) -> bool:
        """The clinician's fault reset (:meth:`KernelSupervisor.reset`); True if it cleared."""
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
        """Samples stepped since the loop was built."""
        return int(self._plant_state.sequence[0])

    @property
    def extrapolated_samples(self) -> int:
        """Samples stepped so far with the knee model outside its measured load range
        (:mod:`kneebrace.extrapolation`; the ``extrapolated`` column, counted)."""
        return int(self._plant_state.extrapolated_samples[0])

    @property
    def period_samples(self) -> int:
        return int(self._controller_state.ilc_period[0])

    @property
    def ilc_phase(self) -> int:
        """Sample of the ILC iteration the next step plays."""
        return int(self._controller_state.ilc_phase[0, AP])

    def learned_signal_n(self) -> tuple[Array, Array]:
        """Copies of the learned AP and IE signals over one iteration, N (the phase-learning
        controller's memory over one stride from its phase 0, as Eq. 4.4-4.5's AP and IE parts
        ``(m + l) / 2`` and ``m - l``, resampled to the period)."""
        c = self._controller_state
        n = self.period_samples
        if self._settings.controller == "phase_learning":
            memory = c.phase_memory[0]
            bins = memory.shape[1]
            centres = (np.arange(bins) + 0.5) / bins
            phase = np.arange(n) / n
            medial = np.interp(phase, centres, memory[0], period=1.0)
            lateral = np.interp(phase, centres, memory[1], period=1.0)
            return 0.5 * (medial + lateral), medial - lateral
        return c.ilc_signal[0, AP, :n].copy(), c.ilc_signal[0, IE, :n].copy()

    @property
    def delivered_n(self) -> tuple[float, float]:
        """Forces the PAMs delivered in the last sample, N."""
        d = self._pam_state.delivered_n[0]
        return float(d[0]), float(d[1])

    @property
    def controller_state(self) -> ControllerStateArrays:
        """The controller's state arrays (row 0): its memory, for a :data:`StrideHook`."""
        return self._controller_state

    @property
    def state_bytes(self) -> int:
        """Memory of this loop's state arrays, bytes (fixed by the ILC period and log size)."""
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
