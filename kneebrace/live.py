"""A patient's closed loop run live, without end: the engine behind a dashboard session.

:class:`LiveRun` steps the loop of :func:`kneebrace.loop.build_closed_loop` through the patient's
gait cycle (:meth:`kneebrace.patient.Patient.gait_cycle`) a chunk of samples at a time, exactly
as :func:`kneebrace.simulation.simulate_patient` steps it in one go: the same plant, inverse
plant, settings, inputs and unbraced reference, so sample ``k`` of a live run is sample ``k`` of
the batch run. On top it keeps what a clinician looks at, in bounded memory: the recent samples
(a ring buffer), the recovery of every recent gait cycle (:class:`kneebrace.metrics.
RecoveryAccumulator`) and the settings history. Settings, the knees, the gait and the body
weight change between chunks without losing what was learned.

It knows nothing of browsers or threads beyond one lock; ``app.dashboard`` wraps it.

>>> from kneebrace.patient import Patient
>>> run = LiveRun(Patient(), BraceSettings())
>>> batch = run.step(100)
>>> len(batch), run.sample_index
(100, 100)
"""

from __future__ import annotations

import dataclasses
import threading
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from kneebrace.control.inverse_plant import InversePlantTables
from kneebrace.extrapolation import ExtrapolationCount
from kneebrace.gait import CONTROL_RATE_HZ, GaitCycle
from kneebrace.geometry import (
    BraceGeometry,
    TibiaPose,
    pam_endpoints_mm,
    pam_endpoints_on,
    tibia_pose,
)
from kneebrace.loop import (
    ClosedLoop,
    build_closed_loop,
    identify_patient_inverse_plant,
    patient_plant,
)
from kneebrace.metrics import CycleRecovery, RecoveryAccumulator
from kneebrace.patient import DataSource, Patient
from kneebrace.plant import KneeBracePlant, check_operating_range
from kneebrace.settings import BraceSettings

__all__ = [
    "HISTORY_SAMPLES",
    "KEEP_CYCLES",
    "Drawing",
    "LiveRun",
    "SettingsChange",
    "StepBatch",
]

Array = npt.NDArray[np.float64]

#: Samples kept for plots and reports (30 s at 1 kHz).
HISTORY_SAMPLES = 30_000
#: Completed gait cycles whose recovery is kept (about 18 min of walking).
KEEP_CYCLES = 1000
#: Settings changes kept in the history.
KEEP_SETTINGS_CHANGES = 1000
#: What a live run records of the loop per sample.
_RECORDED = ("braced_ap_mm", "braced_ie_deg", "medial_n", "lateral_n", "extrapolated")


@dataclass(frozen=True)
class StepBatch:
    """Consecutive samples of the loop (arrays of one length; units in the names).

    ``f_medial_n``/``f_lateral_n`` are the forces the PAMs delivered (after the supervisor and
    the PAM model); ``intact_*`` is the reference (the ACL-intact knee under the same loads);
    ``extrapolated`` flags the samples where the knee model extrapolated beyond the measured
    laxity data (:mod:`kneebrace.extrapolation`).
    """

    time_s: Array
    cycle: npt.NDArray[np.int64]
    flexion_deg: Array
    ap_force_n: Array
    ie_torque_nmm: Array
    intact_ap_mm: Array
    intact_ie_deg: Array
    deficient_ap_mm: Array
    deficient_ie_deg: Array
    braced_ap_mm: Array
    braced_ie_deg: Array
    f_medial_n: Array
    f_lateral_n: Array
    extrapolated: npt.NDArray[np.bool_]

    def __len__(self) -> int:
        return int(self.time_s.shape[0])


FIELDS = tuple(f.name for f in dataclasses.fields(StepBatch))


@dataclass(frozen=True)
class SettingsChange:
    """One applied change: when (run time, gait cycle), what, and from/to which values."""

    time_s: float
    cycle: int
    what: str
    old: Any
    new: Any


@dataclass(frozen=True)
class _Prepared:
    """Everything a run derives from its patient."""

    patient: Patient
    plant: KneeBracePlant
    geometry: BraceGeometry
    cycle: GaitCycle
    tables: InversePlantTables
    reference: dict[str, np.ndarray]


class _Ring:
    """Fixed-capacity ring buffer of :class:`StepBatch` columns."""

    def __init__(self, capacity: int) -> None:
        self.capacity = capacity
        self._data = {name: np.zeros(capacity) for name in FIELDS}
        self._data["cycle"] = np.zeros(capacity, dtype=np.int64)
        self._data["extrapolated"] = np.zeros(capacity, dtype=np.bool_)
        self._end = 0
        self._count = 0

    def clear(self) -> None:
        self._end = 0
        self._count = 0

    def append(self, batch: StepBatch) -> None:
        n = len(batch)
        if n >= self.capacity:
            for name in FIELDS:
                self._data[name][:] = getattr(batch, name)[-self.capacity :]
            self._end, self._count = 0, self.capacity
            return
        at = (self._end + np.arange(n)) % self.capacity
        for name in FIELDS:
            self._data[name][at] = getattr(batch, name)
        self._end = (self._end + n) % self.capacity
        self._count = min(self.capacity, self._count + n)

    @property
    def nbytes(self) -> int:
        return sum(column.nbytes for column in self._data.values())

    def last(self, n: int | None) -> dict[str, np.ndarray]:
        count = self._count if n is None else min(max(n, 0), self._count)
        at = (self._end - count + np.arange(count)) % self.capacity
        return {name: self._data[name][at] for name in FIELDS}


class LiveRun:
    """One patient's loop, stepped live (see the module docstring).

    Parameters
    ----------
    patient:
        The patient (knees, gait, body weight, knee side).
    settings:
        The clinician's settings.
    history_samples, keep_cycles:
        Memory bounds: samples kept for plots, completed cycles kept for the recovery table.

    Raises
    ------
    KneebraceDataError, OperatingRangeError
        If the patient's stored data cannot be used, or its loads are beyond the knee model's
        hard limit (the message says why); loads beyond the measured range inside it are
        extrapolated and counted (:meth:`extrapolation`).
    """

    sample_rate_hz = CONTROL_RATE_HZ

    def __init__(
        self,
        patient: Patient,
        settings: BraceSettings,
        *,
        history_samples: int = HISTORY_SAMPLES,
        keep_cycles: int = KEEP_CYCLES,
    ) -> None:
        self.lock = threading.RLock()
        self.patient = patient
        self.settings = settings
        self._history = _Ring(history_samples)
        self._keep_cycles = keep_cycles
        self.changes: deque[SettingsChange] = deque(maxlen=KEEP_SETTINGS_CHANGES)
        self._archived_log: list[dict[str, Any]] = []
        self._install(self._prepare(patient, self.sample_rate_hz))
        self.reset()

    # ------------------------------------------------------------------- building
    @staticmethod
    def _prepare(patient: Patient, rate_hz: float) -> _Prepared:
        """Plant, cycle, reference and inverse plant of ``patient`` (the slow part: fits and
        identification), checked before anything of the run changes."""
        plant, geometry = patient_plant(patient)
        cycle = patient.gait_cycle(rate_hz)
        check_operating_range(
            cycle.flexion_deg, cycle.ap_force_n, cycle.ie_torque_nmm, what=f"gait {cycle.name!r}"
        )
        unbraced = plant.solve(cycle.flexion_deg, cycle.ap_force_n, cycle.ie_torque_nmm, 0.0, 0.0)
        reference = {
            "intact_ap_mm": np.asarray(unbraced.intact_ap_mm),
            "intact_ie_deg": np.asarray(unbraced.intact_ie_deg),
            "deficient_ap_mm": np.asarray(unbraced.deficient_ap_mm),
            "deficient_ie_deg": np.asarray(unbraced.deficient_ie_deg),
        }
        return _Prepared(
            patient, plant, geometry, cycle, identify_patient_inverse_plant(plant), reference
        )

    def _install(self, prepared: _Prepared) -> None:
        self.patient = prepared.patient
        self.plant: KneeBracePlant = prepared.plant
        self.geometry: BraceGeometry = prepared.geometry
        self.cycle_data: GaitCycle = prepared.cycle
        self.tables: InversePlantTables = prepared.tables
        self._reference = prepared.reference
        cycle = prepared.cycle
        self._inputs = ClosedLoop.inputs(
            flexion_deg=cycle.flexion_deg,
            ap_force_n=cycle.ap_force_n,
            ie_torque_nmm=cycle.ie_torque_nmm,
            reference_ap_mm=self._reference["intact_ap_mm"],
            reference_ie_deg=self._reference["intact_ie_deg"],
        )
        # Cycle counting per sample: a stride starts at these phases (one cycle array's length).
        self._stride_start = np.zeros(cycle.n_samples, dtype=np.int64)
        self._stride_start[list(cycle.stride_starts)] = 1

    def reset(self) -> None:
        """t = 0, nothing learned, a fresh supervisor and PAMs; history cleared."""
        with self.lock:
            if getattr(self, "loop", None) is not None:
                self._archived_log.extend(self.loop.supervisor.fault_log())
            self.loop: ClosedLoop = build_closed_loop(
                plant=self.plant,
                geometry=self.geometry,
                settings=self.settings,
                period_samples=self.cycle_data.stride_samples,
                dt_s=self.dt_s,
                tables=self.tables,
            )
            self.sample_index = 0
            self.phase = 0
            self.cycle = 0
            self._history.clear()
            self.recovery = RecoveryAccumulator(keep_cycles=self._keep_cycles)
            self._extrapolation = ExtrapolationCount(0, 0, 0)
            self.latest: StepBatch | None = None

    @property
    def dt_s(self) -> float:
        return 1.0 / self.sample_rate_hz

    @property
    def time_s(self) -> float:
        return self.sample_index * self.dt_s

    # ------------------------------------------------------------------- changes
    def apply_settings(self, settings: BraceSettings) -> None:
        """New settings from the next sample on (learning kept); recorded in :attr:`changes`.

        A change of controller kind restarts learning (a new controller). Raises ValueError if
        the supervisor refuses the limits; nothing changes then.
        """
        with self.lock:
            old = self.settings
            if settings.controller != old.controller:
                self.settings = settings
                self._rebuild_controller()
            else:
                self.loop.apply_settings(settings)
                self.settings = settings
            self._record_changes(old.to_dict(), settings.to_dict())

    def _rebuild_controller(self) -> None:
        self.loop.restart_controller(self.settings)
        self._align_learning()

    def set_patient(self, patient: Patient) -> None:
        """Run another version of the patient (new knees, gait, body weight or knee side) from
        the next sample on; learning, time and the supervisor go on.

        Raises
        ------
        KneebraceDataError, OperatingRangeError
            If the new data cannot be used; nothing changes then.
        """
        prepared = self._prepare(patient, self.sample_rate_hz)
        with self.lock:
            old = self.patient
            old_period = self.cycle_data.stride_samples
            old_fraction = self.phase / self.cycle_data.n_samples
            self._install(prepared)
            self.loop.set_plant(self.plant, self.geometry, self.tables)
            self.phase = int(round(old_fraction * self.cycle_data.n_samples)) % (
                self.cycle_data.n_samples
            )
            if self.cycle_data.stride_samples != old_period:
                self.loop.set_period(self.cycle_data.stride_samples)
            self._align_learning()
            self._record_changes(_patient_view(old), _patient_view(patient))

    def _align_learning(self) -> None:
        """Step the ILCs (playback, no learning) to this point of the gait cycle, so one ILC
        iteration stays one gait cycle (thesis Sec. 4.4.2)."""
        self.loop.play_back_to_phase(self.phase % self.loop.period_samples)

    def _record_changes(self, old: dict[str, Any], new: dict[str, Any]) -> None:
        for name in new:
            if old.get(name) != new[name]:
                self.changes.append(
                    SettingsChange(self.time_s, self.cycle, name, old.get(name), new[name])
                )

    def reset_learning(self) -> None:
        """Forget the learned signals and the inverse-plant state; time goes on."""
        with self.lock:
            self.loop.reset_learning()
            self._align_learning()

    def reset_fault(self) -> bool:
        """The clinician's fault reset (``SafetySupervisor.reset``); True if it cleared."""
        with self.lock:
            return self.loop.supervisor.reset()

    @property
    def fault(self) -> str | None:
        fault = self.loop.supervisor.fault
        return None if fault is None else f"{fault.kind}: {fault.detail}"

    def fault_log(self) -> list[dict[str, Any]]:
        """The supervisor's log, earlier runs of this session (before a reset) first."""
        with self.lock:
            return [*self._archived_log, *self.loop.supervisor.fault_log()]

    # ------------------------------------------------------------------- stepping
    def step(self, n_samples: int) -> StepBatch:
        """Advance ``n_samples`` control samples through ``ClosedLoop.step`` (Sec. 4.2-4.5): one
        call of the compiled loop for the whole chunk."""
        if n_samples < 1:
            raise ValueError("n_samples must be >= 1")
        with self.lock:
            return self._step(n_samples)

    def try_step(self, n_samples: int) -> StepBatch | None:
        """:meth:`step`, or None at once if another thread holds the run (a change being
        applied): a scheduler skips the run for one round instead of waiting."""
        if not self.lock.acquire(blocking=False):
            return None
        try:
            return self._step(n_samples)
        finally:
            self.lock.release()

    def _step(self, n_samples: int) -> StepBatch:
        c = self.cycle_data
        at = (self.phase + np.arange(n_samples)) % c.n_samples
        starts = self._stride_start[at]
        if self.sample_index == 0:
            starts[0] = 0  # the first sample of a run opens cycle 0
        cycles = self.cycle + np.cumsum(starts)
        recorded = self.loop.step(self._inputs, n_samples, start=self.phase, record=_RECORDED)
        self.phase = int(at[-1] + 1) % c.n_samples
        self.cycle = int(cycles[-1])
        index = self.sample_index + np.arange(n_samples)
        self.sample_index += n_samples
        ref = self._reference
        batch = StepBatch(
            time_s=index / self.sample_rate_hz,
            cycle=cycles,
            flexion_deg=c.flexion_deg[at],
            ap_force_n=c.ap_force_n[at],
            ie_torque_nmm=c.ie_torque_nmm[at],
            intact_ap_mm=ref["intact_ap_mm"][at],
            intact_ie_deg=ref["intact_ie_deg"][at],
            deficient_ap_mm=ref["deficient_ap_mm"][at],
            deficient_ie_deg=ref["deficient_ie_deg"][at],
            braced_ap_mm=recorded["braced_ap_mm"],  # type: ignore[arg-type]
            braced_ie_deg=recorded["braced_ie_deg"],  # type: ignore[arg-type]
            f_medial_n=recorded["medial_n"],  # type: ignore[arg-type]
            f_lateral_n=recorded["lateral_n"],  # type: ignore[arg-type]
            extrapolated=recorded["extrapolated"],  # type: ignore[arg-type]
        )
        self._extrapolation += ExtrapolationCount.from_flags(
            batch.extrapolated, batch.ap_force_n, batch.ie_torque_nmm
        )
        self.latest = batch
        self._history.append(batch)
        self.recovery.add(
            batch.cycle,
            braced_ap=batch.braced_ap_mm,
            intact_ap=batch.intact_ap_mm,
            deficient_ap=batch.deficient_ap_mm,
            braced_ie=batch.braced_ie_deg,
            intact_ie=batch.intact_ie_deg,
            deficient_ie=batch.deficient_ie_deg,
        )
        return batch

    # ------------------------------------------------------------------- reading
    def history(self, *, last_samples: int | None = None) -> dict[str, np.ndarray]:
        """The most recent samples (all kept, or the last ``last_samples``), oldest first."""
        with self.lock:
            return self._history.last(last_samples)

    def extrapolation(self, *, last_samples: int | None = None) -> ExtrapolationCount:
        """How much the knee model extrapolated (:mod:`kneebrace.extrapolation`): over the whole
        run since the last reset, or over the last ``last_samples`` kept samples."""
        with self.lock:
            if last_samples is None:
                return self._extrapolation
            h = self._history.last(last_samples)
            return ExtrapolationCount.from_flags(
                h["extrapolated"], h["ap_force_n"], h["ie_torque_nmm"]
            )

    def completed_cycles(self) -> list[CycleRecovery]:
        """Recovery of every kept completed gait cycle, oldest first."""
        with self.lock:
            return self.recovery.completed()

    def memory_bytes(self) -> dict[str, int]:
        """The run's fixed-size memory, bytes: the loop's state (the ILC memory and the
        supervisor's two event logs) and the history ring (``history_samples`` of every
        :class:`StepBatch` column). The recovery table and the settings history add at most
        ``keep_cycles`` and 1000 small records."""
        return {"kernel_state": self.loop.state_bytes, "history": self._history.nbytes}

    def sources(self) -> dict[str, DataSource]:
        """Where the knee data and the gait of this run come from."""
        return self.patient.sources()

    # ------------------------------------------------------------------- drawing
    def pam_endpoints_mm(
        self, flexion_deg: float, ap_displacement_mm: float, ie_rotation_deg: float
    ) -> tuple[Array, Array]:
        """[femur end, tibia end] (2, 3) of the medial and lateral PAM, body frame, mm, from the
        same :class:`BraceGeometry` the plant uses."""
        ends = pam_endpoints_mm(
            self.geometry, flexion_deg, ap_displacement_mm, ie_rotation_deg, frame="body"
        )
        return (
            np.stack([ends.medial_femur_mm, ends.medial_tibia_mm]),
            np.stack([ends.lateral_femur_mm, ends.lateral_tibia_mm]),
        )

    def tibia_pose(
        self, flexion_deg: float, ap_displacement_mm: float, ie_rotation_deg: float
    ) -> tuple[Array, Array]:
        """(3x3 rotation, origin in mm) of the tibia in the body frame (``kneebrace.geometry``)."""
        pose = tibia_pose(
            self.geometry, flexion_deg, ap_displacement_mm, ie_rotation_deg, frame="body"
        )
        return pose.rotation, pose.origin_mm

    def drawing(self, *, magnification: float) -> Drawing | None:
        """The latest sample as a 3D drawing (body frame, mm): the braced and the intact tibia
        (AP and IE times ``magnification``) and the PAM lines at the drawn braced pose; one
        geometry evaluation for all of it. None before the first sample."""
        with self.lock:
            batch = self.latest
            if batch is None:
                return None
            flexion = float(batch.flexion_deg[-1])
            ap = np.array([batch.braced_ap_mm[-1], batch.intact_ap_mm[-1]]) * magnification
            ie = np.array([batch.braced_ie_deg[-1], batch.intact_ie_deg[-1]]) * magnification
            forces = (float(batch.f_medial_n[-1]), float(batch.f_lateral_n[-1]))
        pose = tibia_pose(self.geometry, flexion, ap, ie, frame="body")
        braced = TibiaPose(rotation=pose.rotation[0], origin_mm=pose.origin_mm[0])
        ends = pam_endpoints_on(self.geometry, braced, frame="body")
        return Drawing(
            rotation=pose.rotation,
            origin_mm=pose.origin_mm,
            medial_mm=np.stack([ends.medial_femur_mm, ends.medial_tibia_mm]),
            lateral_mm=np.stack([ends.lateral_femur_mm, ends.lateral_tibia_mm]),
            forces_n=forces,
        )


@dataclass(frozen=True)
class Drawing:
    """One sample drawn (:meth:`LiveRun.drawing`): body frame, mm, AP and IE magnified."""

    rotation: Array
    """[2, 3, 3] tibia rotation of the braced (0) and the intact (1) knee."""
    origin_mm: Array
    """[2, 3] tibia origin of the braced (0) and the intact (1) knee, mm."""
    medial_mm: Array
    """[2, 3] femur and tibia end of the medial PAM line, mm."""
    lateral_mm: Array
    """[2, 3] femur and tibia end of the lateral PAM line, mm."""
    forces_n: tuple[float, float]
    """Medial and lateral PAM force delivered, N."""


def _patient_view(patient: Patient) -> dict[str, Any]:
    """What a change log shows of a patient: body, side and the input sources."""
    view: dict[str, Any] = {
        "body_weight_kg": patient.body_weight_kg,
        "knee_side": patient.knee_side,
    }
    view.update({name: source.describe() for name, source in patient.sources().items()})
    return view
