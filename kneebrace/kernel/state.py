"""The kernel's state: struct-of-arrays with a leading run dimension.

Everything one run carries from one sample to the next (the measured pose, the controller's
feedforward and learned signals, the supervisor's output, fault, watchdog and event log, the
PAMs' slew state) is a row of these arrays, so ``R`` runs step together and a live run keeps its
state between calls. The memory of one run is fixed when it is allocated
(:func:`bytes_per_run`): the ILC memory (two signals of the longest period) and the two event
rings dominate.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from kneebrace.kernel.events import N_ACTIVE, N_FAULTS, NO_FAULT, RECORD_SIZE
from kneebrace.kernel.phase_learning import N_BINS
from kneebrace.safety import UnsupervisedCommandError

__all__ = [
    "PLANT_NOT_CONVERGED",
    "RUNNING",
    "UNSUPERVISED",
    "ControllerStateArrays",
    "PamStateArrays",
    "PlantStateArrays",
    "StateArrays",
    "SupervisorStateArrays",
    "bytes_per_run",
    "new_controller_state",
    "new_state",
    "new_supervisor_state",
    "raise_for_status",
    "reset_phase_learning",
]

Array = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

#: Run status codes (0 = running).
RUNNING = 0
PLANT_NOT_CONVERGED = 1
#: The PAMs were asked to step without a fresh supervised command (a supervisor bypass).
UNSUPERVISED = 2


class PlantStateArrays(NamedTuple):
    """The braced knee as last solved, and the loop's sample counter."""

    pose: Array
    """[R, 2] braced AP (mm) and IE (deg) at the end of the previous sample."""
    has_pose: BoolArray
    """[R] False before the first sample (the knee then starts unbraced)."""
    sequence: IntArray
    """[R] samples stepped (the sensor's sequence number)."""
    status: IntArray
    """[R] :data:`RUNNING` or the failure code that stopped the run."""
    status_sample: IntArray
    """[R] sample (of the call) at which the run stopped."""
    extrapolated_samples: IntArray
    """[R] samples with a laxity curve evaluated outside the measured load range
    (:mod:`kneebrace.extrapolation`), since the run started."""


class ControllerStateArrays(NamedTuple):
    """Inverse-plant feedforward and the two Arimoto ILCs (index 0 AP, 1 IE) of the thesis
    controller; the ``phase_*`` fields are the phase-learning controller's
    (:mod:`kneebrace.kernel.phase_learning`). Both exist for every run; a run uses its kind's."""

    feedforward: Array
    """[R, 2] last relaxed feedforward components, N."""
    previous_reference: Array
    """[R, 2] last sample's reference (AP mm, IE deg), for the learning error."""
    has_previous_reference: BoolArray
    """[R]"""
    ilc_signal: Array
    """[R, 2, P] learned signals u over one iteration, N (the first ``ilc_period`` used)."""
    ilc_period: IntArray
    """[R] samples per ILC iteration (gait cycle)."""
    ilc_phase: IntArray
    """[R, 2] sample of the iteration the next step outputs."""
    ilc_pending: IntArray
    """[R, 2] stored sample the next error is credited to (-1: none)."""
    ilc_iteration: IntArray
    """[R, 2] completed iterations."""
    phase_memory: Array
    """[R, 2, B] learned medial (0) and lateral (1) force per phase bin, N."""
    phase_value: Array
    """[R] gait phase of the last output, in [0, 1)."""
    phase_rate: Array
    """[R] estimated phase advance per sample (1 / stride samples)."""
    phase_nominal_rate: Array
    """[R] 1 / the loop's nominal period (the phase's rate before any crossing)."""
    phase_pending: Array
    """[R] phase the next measurement is credited to (-1: none)."""
    phase_previous_flexion: Array
    """[R] measured flexion of the last output, deg."""
    phase_template: Array
    """[R, B] learned flexion per phase bin, deg (the phase estimator's template)."""
    phase_armed: BoolArray
    """[R] the template covers a stride: the phase is corrected by the measured flexion."""
    phase_samples: IntArray
    """[R] samples the phase estimator has seen."""
    phase_strides: IntArray
    """[R] strides (phase cycles) completed, for the gain schedule."""
    phase_error_scale: Array
    """[R, 2] sums of the unbraced knee's absolute AP and IE error (controller's model)."""
    phase_scale_count: IntArray
    """[R] samples in those sums."""
    phase_filtered_error: Array
    """[R, 2] low-passed learning error (AP mm, IE deg)."""
    phase_previous_request: Array
    """[R, 2] medial and lateral force requested in the last sample, N."""
    phase_previous_command: Array
    """[R, 2] the supervisor's command the last learning step saw, N."""


class SupervisorStateArrays(NamedTuple):
    """The safety supervisor (the reference ``SafetySupervisor``'s private state)."""

    output_n: Array
    """[R, 2] last supervised medial and lateral force, N."""
    sample_index: IntArray
    """[R] samples supervised."""
    fault_kind: IntArray
    """[R] latched fault kind (:mod:`kneebrace.kernel.events`), -1 = none."""
    fault_reason: IntArray
    fault_sample_index: IntArray
    fault_time_s: Array
    fault_values: Array
    """[R, 2] numbers of the latched fault's detail text."""
    stale_samples: IntArray
    stale_kind: IntArray
    last_sequence: Array
    """[R] largest sequence number seen (NaN: none yet)."""
    has_last_values: BoolArray
    last_values: Array
    """[R, 3] last reading's flexion, AP, IE (NaN for a missing channel)."""
    has_held: BoolArray
    held: Array
    """[R, 5] last fresh reading: sequence, time_s, flexion, AP, IE."""
    inputs_valid: BoolArray
    active: BoolArray
    """[R, 6] limit conditions currently on."""
    faults_previous: BoolArray
    """[R, 6] fault conditions seen in the previous sample."""
    faults_now: BoolArray
    restraint_n: Array
    """[R, 2] lagged soft-limit restraint (AP, IE), N."""
    n_events: IntArray
    """[R] events logged so far (the next event's ordinal)."""
    log: Array
    """[R, 2, capacity, record] the two event rings (faults and info; limits)."""
    log_written: IntArray
    """[R, 2] records ever written to each ring."""


class PamStateArrays(NamedTuple):
    """The PAMs' slew state, and how many supervised commands they have taken."""

    delivered_n: Array
    """[R, 2] force delivered in the previous sample, N."""
    commands_taken: IntArray
    """[R] supervised commands the PAMs have taken: a PAM step takes the supervisor's output
    only if the supervisor has issued exactly one command since (``docs/safety.md``)."""


class StateArrays(NamedTuple):
    """The whole closed loop's state."""

    plant: PlantStateArrays
    controller: ControllerStateArrays
    supervisor: SupervisorStateArrays
    pam: PamStateArrays

    @property
    def n_runs(self) -> int:
        return int(self.plant.has_pose.shape[0])


def new_supervisor_state(n_runs: int, *, log_size: int) -> SupervisorStateArrays:
    """A fresh supervisor (no fault, zero output, empty logs of ``log_size`` per ring)."""
    if not 1 <= log_size <= 100_000:
        raise ValueError(f"log_size must be in [1, 100000], got {log_size}")
    b = np.zeros
    return SupervisorStateArrays(
        output_n=b((n_runs, 2)),
        sample_index=b(n_runs, dtype=np.int64),
        fault_kind=np.full(n_runs, NO_FAULT, dtype=np.int64),
        fault_reason=b(n_runs, dtype=np.int64),
        fault_sample_index=b(n_runs, dtype=np.int64),
        fault_time_s=b(n_runs),
        fault_values=b((n_runs, 2)),
        stale_samples=b(n_runs, dtype=np.int64),
        stale_kind=np.full(n_runs, 4, dtype=np.int64),  # watchdog_missing
        last_sequence=np.full(n_runs, np.nan),
        has_last_values=b(n_runs, dtype=np.bool_),
        last_values=b((n_runs, 3)),
        has_held=b(n_runs, dtype=np.bool_),
        held=b((n_runs, 5)),
        inputs_valid=b(n_runs, dtype=np.bool_),
        active=b((n_runs, N_ACTIVE), dtype=np.bool_),
        faults_previous=b((n_runs, N_FAULTS), dtype=np.bool_),
        faults_now=b((n_runs, N_FAULTS), dtype=np.bool_),
        restraint_n=b((n_runs, 2)),
        n_events=b(n_runs, dtype=np.int64),
        log=b((n_runs, 2, log_size, RECORD_SIZE)),
        log_written=b((n_runs, 2), dtype=np.int64),
    )


def new_controller_state(period_samples: npt.ArrayLike) -> ControllerStateArrays:
    """Nothing learned yet: zero signals, phase 0, no pending update, no feedforward."""
    periods = np.asarray(period_samples, dtype=np.int64)
    n_runs = periods.size
    if n_runs and periods.min() < 1:
        raise ValueError("ILC periods must be >= 1 sample")
    width = int(periods.max()) if n_runs else 1
    return ControllerStateArrays(
        feedforward=np.zeros((n_runs, 2)),
        previous_reference=np.zeros((n_runs, 2)),
        has_previous_reference=np.zeros(n_runs, dtype=np.bool_),
        ilc_signal=np.zeros((n_runs, 2, width)),
        ilc_period=periods.copy(),
        ilc_phase=np.zeros((n_runs, 2), dtype=np.int64),
        ilc_pending=np.full((n_runs, 2), -1, dtype=np.int64),
        ilc_iteration=np.zeros((n_runs, 2), dtype=np.int64),
        phase_memory=np.zeros((n_runs, 2, N_BINS)),
        phase_value=np.zeros(n_runs),
        phase_rate=1.0 / periods,
        phase_nominal_rate=1.0 / periods,
        phase_pending=np.full(n_runs, -1.0),
        phase_previous_flexion=np.zeros(n_runs),
        phase_template=np.zeros((n_runs, N_BINS)),
        phase_armed=np.zeros(n_runs, dtype=np.bool_),
        phase_samples=np.zeros(n_runs, dtype=np.int64),
        phase_strides=np.zeros(n_runs, dtype=np.int64),
        phase_error_scale=np.zeros((n_runs, 2)),
        phase_scale_count=np.zeros(n_runs, dtype=np.int64),
        phase_filtered_error=np.zeros((n_runs, 2)),
        phase_previous_request=np.zeros((n_runs, 2)),
        phase_previous_command=np.zeros((n_runs, 2)),
    )


def reset_phase_learning(state: ControllerStateArrays, r: int) -> None:
    """Run ``r``'s phase-learning controller as new: nothing learned, phase 0 at the nominal
    rate, no flexion template."""
    for name in ControllerStateArrays._fields:
        if name.startswith("phase_") and name != "phase_nominal_rate":
            getattr(state, name)[r] = 0
    state.phase_rate[r] = state.phase_nominal_rate[r]
    state.phase_pending[r] = -1.0


def new_state(period_samples: npt.ArrayLike, *, log_size: int) -> StateArrays:
    """A fresh closed loop for each run (one ILC period per run)."""
    controller = new_controller_state(period_samples)
    n_runs = controller.ilc_period.size
    return StateArrays(
        plant=PlantStateArrays(
            pose=np.zeros((n_runs, 2)),
            has_pose=np.zeros(n_runs, dtype=np.bool_),
            sequence=np.zeros(n_runs, dtype=np.int64),
            status=np.zeros(n_runs, dtype=np.int64),
            status_sample=np.zeros(n_runs, dtype=np.int64),
            extrapolated_samples=np.zeros(n_runs, dtype=np.int64),
        ),
        controller=controller,
        supervisor=new_supervisor_state(n_runs, log_size=log_size),
        pam=PamStateArrays(
            delivered_n=np.zeros((n_runs, 2)), commands_taken=np.zeros(n_runs, dtype=np.int64)
        ),
    )


def bytes_per_run(state: StateArrays) -> int:
    """Memory of one run's state, bytes (every array's share of its leading dimension)."""
    total = 0
    for part in state:
        for array in part:
            total += array.nbytes // max(1, array.shape[0])
    return total


def raise_for_status(status: int, sample: int, *, max_iterations: int) -> None:
    """The reference's exception for a run that stopped with ``status`` at ``sample``."""
    if status == RUNNING:
        return
    if status == UNSUPERVISED:
        raise UnsupervisedCommandError(
            f"the PAMs were stepped without a fresh supervised command (sample {sample})"
        )
    raise RuntimeError(
        f"braced-knee equilibrium did not converge in {max_iterations} iterations "
        f"(sample {sample} of this step)"
    )
