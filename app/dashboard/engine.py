"""The one adapter between the dashboard and the science package.

Each dashboard session drives one :class:`LiveEngine`: a :class:`kneebrace.simulation.ClosedLoop`
(thesis controller -> safety supervisor -> PAM model -> static plant, one sample at a time with a
one-sample-old sensor, exactly like :func:`kneebrace.simulation.simulate`) fed with one periodic
gait cycle (:func:`kneebrace.gait.normative_gait` or an upload read by
:func:`kneebrace.gait_import.read_gait_csv`). Nothing in ``app/`` controls, saturates or learns
by itself: the controller is :class:`kneebrace.control.controller.ThesisController` (Eq. 4.1-4.5,
Appendix E), every force passes :class:`kneebrace.safety.SafetySupervisor`.
"""

from __future__ import annotations

import dataclasses
import io
import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

from kneebrace.actuators import PamActuators, PamLimits
from kneebrace.control.controller import ControllerSettings, ThesisController
from kneebrace.control.inverse_plant import (
    InversePlantFeedforward,
    InversePlantTables,
    identify_inverse_plant,
)
from kneebrace.conventions import DEFAULT_BODY_WEIGHT_KG, PAM_MAX_FORCE_N
from kneebrace.datasets import LaxityData, load_default_laxity
from kneebrace.errors import DataProblem, KneebraceDataError, OperatingRangeError
from kneebrace.gait import normative_gait, normative_max_body_weight_kg
from kneebrace.gait_import import read_gait_csv
from kneebrace.geometry import BraceGeometry, pam_endpoints_mm, tibia_pose
from kneebrace.laxity import KneeLaxityModel
from kneebrace.model import build_plant, default_plant, fit_knee_pair
from kneebrace.plant import KneeBracePlant, check_operating_range
from kneebrace.safety import (
    MAX_SLEW_RATE_N_PER_S,
    MIN_SLEW_RATE_N_PER_S,
    SafetyLimits,
    SafetySupervisor,
    SoftLimits,
)
from kneebrace.simulation import ClosedLoop

Array = npt.NDArray[np.float64]
KneeSide = Literal["left", "right"]

#: Control rate of the simulated brace, Hz (one controller + supervisor + plant step per sample).
CONTROL_RATE_HZ = 1000.0
#: Stride of the normative gait, s (natural walking speed, ``kneebrace.gait``).
NORMATIVE_STRIDE_S = 1.1
NORMATIVE_GAIT_NAME = "normative level walking"
#: Cycle length an uploaded gait may have, s.
GAIT_CYCLE_RANGE_S = (0.5, 3.0)
#: Ramp to zero after a supervisor fault, N/s (the supervisor's default, 16 N_max/s); never
#: faster than the clinician's fall rate (the supervisor requires ramp <= fall).
FAULT_RAMP_N_PER_S = 16.0 * PAM_MAX_FORCE_N

#: Valid range of every numeric :class:`ControlSettings` field. Each range lies within the
#: engine's (``ControllerSettings``: gains 0-50; ``SafetyLimits``: slew 80-5120 N/s, f_max
#: (0, 80]) and the profile schema's (``app.schemas.ControllerSettings``: gains 0-20,
#: ``ProfileData.body_weight_kg`` 20-300), so a value the dashboard applies can also be saved.
SETTING_RANGES: dict[str, tuple[float, float]] = {
    "priority_r": (0.0, 1.0),
    "gamma_ap": (0.0, 20.0),
    "gamma_ie": (0.0, 20.0),
    "slew_rate_n_per_s": (MIN_SLEW_RATE_N_PER_S, MAX_SLEW_RATE_N_PER_S),
    "f_max_n": (1.0, PAM_MAX_FORCE_N),
    "body_weight_kg": (30.0, 200.0),
}


@dataclass(frozen=True)
class ControlSettings:
    """What the clinician can change while the loop runs (each takes effect at the next sample).

    Attributes
    ----------
    priority_r:
        AP-IE prioritization weight r of the saturation handler (Sec. 4.5.1, App. E), 0 (IE)
        to 1 (AP).
    gamma_ap:
        AP learning gain of the Arimoto ILC (Eq. 4.3), N/mm, 0 to 20 (thesis default 4.0).
    gamma_ie:
        IE learning gain, N/deg, 0 to 20 (thesis default 1.0, oscillatory above 2; Sec. 5.2).
    slew_rate_n_per_s:
        Rise and fall slew limit of each PAM (Sec. 3.4.1, 5.5), N/s, 80 to 5120 (1-64 N_max/s);
        enforced by the supervisor and modelled by the PAMs.
    f_max_n:
        Maximum PAM force, N, 1 to 80 (the PAM's rating, Sec. 2.6.1).
    inverse_plant:
        Use the inverse-plant feedforward (Sec. 4.4.1) under the ILC.
    body_weight_kg:
        Patient body weight scaling the gait loads (Sec. 4.3), kg, 30 to 200 (and the gait's
        loads must stay inside the operating range, Sec. 3.7).
    """

    priority_r: float = 1.0
    gamma_ap: float = 4.0
    gamma_ie: float = 1.0
    slew_rate_n_per_s: float = 16.0 * PAM_MAX_FORCE_N
    f_max_n: float = PAM_MAX_FORCE_N
    inverse_plant: bool = True
    body_weight_kg: float = DEFAULT_BODY_WEIGHT_KG

    def __post_init__(self) -> None:
        for name, (low, high) in SETTING_RANGES.items():
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError(f"{name} must be a number, got {value!r}")
            if not (math.isfinite(value) and low <= value <= high):
                raise ValueError(f"{name} = {value!r} outside [{low:g}, {high:g}]")
        if not isinstance(self.inverse_plant, bool):
            raise ValueError("inverse_plant must be a bool")

    def controller_settings(self) -> ControllerSettings:
        """The thesis controller's settings. The ILC memory is bounded to what the PAMs can
        deliver (``anti_windup``, thesis Ch. 7), since a live session runs without end."""
        return ControllerSettings(
            priority_r=self.priority_r,
            gamma_ap_n_per_mm=self.gamma_ap,
            gamma_ie_n_per_deg=self.gamma_ie,
            inverse_plant=self.inverse_plant,
            f_max_n=self.f_max_n,
            anti_windup=True,
        )

    def safety_limits(self, soft_limits: SoftLimits | None) -> SafetyLimits:
        """The supervisor's limits: the clinician's f_max, slew and soft limits (Sec. 2.4.2).

        The simulated sensor is noise-free, so bit-identical readings are not taken as frozen
        (a stuck sequence number still is), as in ``kneebrace.simulation``.
        """
        return SafetyLimits(
            f_max_n=self.f_max_n,
            rise_rate_n_per_s=self.slew_rate_n_per_s,
            fall_rate_n_per_s=self.slew_rate_n_per_s,
            fault_ramp_rate_n_per_s=min(FAULT_RAMP_N_PER_S, self.slew_rate_n_per_s),
            watchdog_identical_values=False,
            soft_limits=soft_limits,
        )

    def pam_limits(self) -> PamLimits:
        """The PAM model: hardware range 0-80 N (the supervisor caps at f_max and ramps a
        lowered f_max down), rise and fall at the slew setting (Sec. 5.5, N_max = 80 N)."""
        rate = self.slew_rate_n_per_s / PAM_MAX_FORCE_N
        return PamLimits(
            f_max_n=PAM_MAX_FORCE_N, rise_rate_nmax_per_s=rate, fall_rate_nmax_per_s=rate
        )


@dataclass(frozen=True)
class GaitCycle:
    """One periodic gait cycle at the control rate (thesis Sec. 4.3), inside the operating range.

    Attributes
    ----------
    name:
        Shown in the GUI (``NORMATIVE_GAIT_NAME`` or the uploaded file's name).
    flexion_deg, ap_force_n, ie_torque_nmm:
        One sample per control sample of the cycle (deg, N + anterior, N*mm + internal).
    source:
        The uploaded CSV (loads in %BW are rescaled from it when the body weight changes), or
        ``None`` for the normative gait.
    """

    name: str
    flexion_deg: Array
    ap_force_n: Array
    ie_torque_nmm: Array
    source: bytes | None = None

    @property
    def samples(self) -> int:
        return int(self.flexion_deg.shape[0])


def normative_cycle(body_weight_kg: float) -> GaitCycle:
    """One stride of :func:`kneebrace.gait.normative_gait` at ``body_weight_kg`` (kg).

    Raises
    ------
    OperatingRangeError
        Above :func:`kneebrace.gait.normative_max_body_weight_kg` (the -400 N posterior peak
        scales with body weight and leaves the range of Sec. 3.7); the message names that weight.
    """
    gait = normative_gait(
        body_weight_kg=body_weight_kg,
        duration_s=NORMATIVE_STRIDE_S,
        rate_hz=CONTROL_RATE_HZ,
        stride_time_s=NORMATIVE_STRIDE_S,
    )
    n = int(round(NORMATIVE_STRIDE_S * CONTROL_RATE_HZ))
    cycle = GaitCycle(
        NORMATIVE_GAIT_NAME, gait.flexion_deg[:n], gait.ap_force_n[:n], gait.ie_torque_nmm[:n]
    )
    try:
        _check_cycle(cycle)
    except OperatingRangeError as error:
        raise OperatingRangeError(
            f"body weight {body_weight_kg:g} kg: the normative gait loads fit up to "
            f"{normative_max_body_weight_kg():.1f} kg ({error})"
        ) from None
    return cycle


def _check_cycle(cycle: GaitCycle) -> None:
    check_operating_range(
        cycle.flexion_deg, cycle.ap_force_n, cycle.ie_torque_nmm, what=f"gait {cycle.name!r}"
    )


def uploaded_cycle(content: bytes, *, file_name: str, body_weight_kg: float) -> GaitCycle:
    """One gait cycle from a CSV (``kneebrace.gait_import.read_gait_csv``): ``time_s``,
    ``flexion_deg`` and the loads in N / N*mm or in %BW / %BW*m (OrthoLoad's units, Sec. 4.3).

    The file holds one cycle; it repeats with period ``last time - first time + median step``
    and is resampled (linear, periodic) to the control rate.

    Raises
    ------
    KneebraceDataError
        With file, row and column of every problem, including loads that leave the operating
        range at this body weight.
    """
    text = content.decode("utf-8-sig", errors="replace")
    times = _first_column_times(text)
    if times is not None and len(times) >= 2:
        steps = np.diff(times)
        period_s = float(times[-1] - times[0] + np.median(steps))
    else:
        period_s = 1.0  # read_gait_csv reports what is wrong with the time column
    profile = read_gait_csv(
        io.BytesIO(content),
        file_name=file_name,
        rate_hz=CONTROL_RATE_HZ,
        body_weight_kg=body_weight_kg,
        stride_time_s=period_s,
    )
    low, high = GAIT_CYCLE_RANGE_S
    if not low <= period_s <= high:
        raise KneebraceDataError(
            DataProblem(
                f"one gait cycle must last {low:g}-{high:g} s, this one lasts {period_s:.3g} s",
                file=file_name,
                column="time_s",
            )
        )
    n = int(round(period_s * CONTROL_RATE_HZ))
    t = np.arange(n) / CONTROL_RATE_HZ
    start = float(profile.time_s[0])

    def periodic(values: Array) -> Array:
        return np.interp(t, profile.time_s - start, values, period=period_s)

    return GaitCycle(
        file_name,
        periodic(profile.flexion_deg),
        periodic(profile.ap_force_n),
        periodic(profile.ie_torque_nmm),
        source=content,
    )


def _first_column_times(text: str) -> list[float] | None:
    """The ``time_s`` values of a CSV if they all parse (else None; the reader explains)."""
    lines = [line for line in text.splitlines() if line.strip()]
    if not lines:
        return None
    header = [h.strip() for h in lines[0].split(",")]
    if "time_s" not in header:
        return None
    i = header.index("time_s")
    out = []
    for line in lines[1:]:
        cells = line.split(",")
        try:
            value = float(cells[i])
        except (ValueError, IndexError):
            return None
        if not math.isfinite(value):
            return None
        out.append(value)
    return out


def rescaled_cycle(cycle: GaitCycle, body_weight_kg: float) -> GaitCycle:
    """``cycle`` at another body weight (normative: regenerated; upload: re-read)."""
    if cycle.source is None:
        return normative_cycle(body_weight_kg)
    return uploaded_cycle(cycle.source, file_name=cycle.name, body_weight_kg=body_weight_kg)


def patient_plant(
    knee_side: KneeSide, deficient: LaxityData | None = None
) -> tuple[KneeBracePlant, BraceGeometry]:
    """The cadaver C926B_R knees (``kneebrace.model.default_plant``) with the brace drawn on the
    patient's side; an uploaded ACL-deficient table is refitted against the intact knee
    (``kneebrace.model.fit_knee_pair``, Sec. 3.3.5-3.3.6)."""
    base_plant, base_geometry = default_plant()
    geometry = dataclasses.replace(base_geometry, knee_side=knee_side)
    if deficient is None:
        intact, injured = base_plant.intact, base_plant.deficient
    else:
        knees = fit_knee_pair(load_default_laxity("intact"), deficient)
        intact, injured = knees["intact"], knees["deficient"]
    assert isinstance(intact, KneeLaxityModel) and isinstance(injured, KneeLaxityModel)
    return build_plant(intact=intact, deficient=injured, geometry=geometry), geometry


@dataclass(frozen=True)
class StepBatch:
    """Consecutive samples of the closed loop (arrays of one length; units in the names).

    ``f_medial_n``/``f_lateral_n`` are the forces the PAMs delivered (after the supervisor and
    the PAM model); ``intact_*`` is the reference (the ACL-intact knee under the same loads).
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

    def __len__(self) -> int:
        return int(self.time_s.shape[0])


class LiveEngine:
    """One session's closed loop (``kneebrace.simulation.ClosedLoop``) over a repeating cycle.

    Parameters
    ----------
    settings:
        The clinician's settings.
    knee_side:
        Side of the patient's knee (mirrors the drawing, ``kneebrace.geometry``).
    soft_limits:
        The clinician's soft limits for the supervisor (Sec. 2.4.2), or None.
    gait:
        The gait cycle (default: normative at ``settings.body_weight_kg``).
    """

    sample_rate_hz = CONTROL_RATE_HZ

    def __init__(
        self,
        settings: ControlSettings,
        *,
        knee_side: KneeSide = "right",
        soft_limits: SoftLimits | None = None,
        gait: GaitCycle | None = None,
    ) -> None:
        self.settings = settings
        self.knee_side: KneeSide = knee_side
        self.soft_limits = soft_limits
        self.gait = gait if gait is not None else normative_cycle(settings.body_weight_kg)
        self.deficient_data: LaxityData | None = None
        self.plant, self.geometry = patient_plant(knee_side)
        self._build_reference()
        self.reset()

    # ----------------------------------------------------------------- building
    def _tables(self) -> InversePlantTables:
        grid = tuple(float(a) for a in self.plant.deficient.fitted_flexion_deg)  # type: ignore[attr-defined]
        return identify_inverse_plant(self.plant, flexion_deg=grid, f_max_n=PAM_MAX_FORCE_N)

    def _build_reference(self) -> None:
        """Intact (the reference, Sec. 4.3) and deficient knee over one cycle (unbraced)."""
        g = self.gait
        state = self.plant.solve(g.flexion_deg, g.ap_force_n, g.ie_torque_nmm, 0.0, 0.0)
        self._cycle = [
            g.flexion_deg.tolist(),
            g.ap_force_n.tolist(),
            g.ie_torque_nmm.tolist(),
            state.intact_ap_mm.tolist(),
            state.intact_ie_deg.tolist(),
        ]
        self._intact = (np.asarray(state.intact_ap_mm), np.asarray(state.intact_ie_deg))
        self._deficient = (np.asarray(state.deficient_ap_mm), np.asarray(state.deficient_ie_deg))

    @property
    def cycle_samples(self) -> int:
        return self.gait.samples

    def reset(self) -> None:
        """t = 0, nothing learned, a fresh supervisor and PAMs (a new loop state)."""
        s = self.settings
        self.controller = ThesisController(
            self._tables(),
            period_samples=self.cycle_samples,
            settings=s.controller_settings(),
        )
        self.supervisor = SafetySupervisor(s.safety_limits(self.soft_limits), dt_s=self.dt_s)
        self.loop = ClosedLoop(
            plant=self.plant,
            geometry=self.geometry,
            controller=self.controller,
            supervisor=self.supervisor,
            actuators=PamActuators(s.pam_limits()),
            dt_s=self.dt_s,
        )
        self.sample_index = 0
        self.phase = 0
        self.cycle = 0
        self.delivered_n = (0.0, 0.0)

    @property
    def dt_s(self) -> float:
        return 1.0 / self.sample_rate_hz

    # ----------------------------------------------------------------- settings
    def configure(self, settings: ControlSettings) -> None:
        """New settings from the next sample on; the learned ILC signal is kept.

        A body weight change regenerates the gait loads first; if they leave the operating
        range this raises :class:`OperatingRangeError` and nothing changes.
        """
        old = self.settings
        if settings.body_weight_kg != old.body_weight_kg:
            self.set_gait(rescaled_cycle(self.gait, settings.body_weight_kg))
        self.controller.update(settings.controller_settings())
        if (settings.f_max_n, settings.slew_rate_n_per_s) != (old.f_max_n, old.slew_rate_n_per_s):
            self.supervisor.update_limits(settings.safety_limits(self.soft_limits))
            self.loop.actuators = PamActuators(
                settings.pam_limits(), self.loop.actuators.model, initial_n=self.delivered_n
            )
        self.settings = settings

    def set_soft_limits(self, soft_limits: SoftLimits | None) -> None:
        self.supervisor.update_limits(self.settings.safety_limits(soft_limits))
        self.soft_limits = soft_limits

    def reset_learning(self) -> None:
        """Forget the learned ILC signals (Eq. 4.3) and the feedforward state; time goes on.

        The ILC restarts at phase 0, so it is stepped (playback, no learning) to the current
        point of the gait cycle: iteration k of the ILC stays one gait cycle (Sec. 4.4.2).
        """
        self.controller.reset_learning()
        self._align_ilc()

    def _align_ilc(self) -> None:
        for ilc in (self.controller.ilc_ap, self.controller.ilc_ie):
            while ilc.phase != self.phase:
                ilc.step(None)

    def set_plant(self, deficient: LaxityData | None) -> None:
        """Swap the ACL-deficient knee (refit); learning, time and the supervisor go on."""
        plant, geometry = patient_plant(self.knee_side, deficient)
        self.plant, self.geometry = plant, geometry
        self.loop.plant, self.loop.geometry = plant, geometry
        self._build_reference()
        self._swap_feedforward()
        self.deficient_data = deficient

    def _swap_feedforward(self) -> None:
        """The inverse plant identified on the new plant (Sec. 4.4.1), same relaxation."""
        old = self.controller.feedforward
        self.controller.feedforward = InversePlantFeedforward(
            self._tables(),
            relaxation=old.relaxation,
            enabled=old.enabled,
        )

    def set_gait(self, gait: GaitCycle) -> None:
        """Use another gait cycle; the learned signal is re-sampled to its length (same shape
        over the cycle) and the gait continues from the same point of the cycle."""
        _check_cycle(gait)
        self.gait = gait
        self._build_reference()
        if self.controller.ilc_ap.period_samples != gait.samples:
            self.controller.set_period(gait.samples)
        self.phase = self.controller.ilc_ap.phase
        self._align_ilc()

    # ------------------------------------------------------------------- safety
    def reset_fault(self) -> bool:
        """The clinician's fault reset (``SafetySupervisor.reset``); True if it cleared."""
        return self.supervisor.reset()

    @property
    def fault(self) -> str | None:
        fault = self.supervisor.fault
        return None if fault is None else f"{fault.kind}: {fault.detail}"

    # ----------------------------------------------------------------- stepping
    def step(self, n_samples: int) -> StepBatch:
        """Advance ``n_samples`` control samples through ``ClosedLoop.step`` (Sec. 4.2-4.5)."""
        if n_samples < 1:
            raise ValueError("n_samples must be >= 1")
        flexion, ap_force, ie_torque, ref_ap, ref_ie = self._cycle
        n_cycle = len(flexion)
        # Plain lists in the per-sample loop (numpy item writes cost ~1 us each); arrays after.
        phases: list[int] = []
        cycles: list[int] = []
        braced_ap: list[float] = []
        braced_ie: list[float] = []
        medial: list[float] = []
        lateral: list[float] = []
        loop_step = self.loop.step
        phase, cycle = self.phase, self.cycle
        for _ in range(n_samples):
            result = loop_step(
                flexion_deg=flexion[phase],
                ap_force_n=ap_force[phase],
                ie_torque_nmm=ie_torque[phase],
                reference_ap_mm=ref_ap[phase],
                reference_ie_deg=ref_ie[phase],
            )
            phases.append(phase)
            cycles.append(cycle)
            braced_ap.append(result.braced_ap_mm)
            braced_ie.append(result.braced_ie_deg)
            medial.append(result.delivered_medial_n)
            lateral.append(result.delivered_lateral_n)
            phase += 1
            if phase == n_cycle:
                phase, cycle = 0, cycle + 1
        self.phase, self.cycle = phase, cycle
        self.delivered_n = (float(medial[-1]), float(lateral[-1]))
        index = self.sample_index + np.arange(n_samples)
        self.sample_index += n_samples
        at = np.asarray(phases, dtype=np.int64)
        g = self.gait
        return StepBatch(
            time_s=index / self.sample_rate_hz,
            cycle=np.asarray(cycles, dtype=np.int64),
            flexion_deg=g.flexion_deg[at],
            ap_force_n=g.ap_force_n[at],
            ie_torque_nmm=g.ie_torque_nmm[at],
            intact_ap_mm=self._intact[0][at],
            intact_ie_deg=self._intact[1][at],
            deficient_ap_mm=self._deficient[0][at],
            deficient_ie_deg=self._deficient[1][at],
            braced_ap_mm=np.asarray(braced_ap, dtype=np.float64),
            braced_ie_deg=np.asarray(braced_ie, dtype=np.float64),
            f_medial_n=np.asarray(medial, dtype=np.float64),
            f_lateral_n=np.asarray(lateral, dtype=np.float64),
        )

    # ------------------------------------------------------------------ drawing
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
        """(3x3 rotation, origin in mm) of the tibia in the body frame (``kneebrace.geometry``:
        internal rotation about the tibia's proximal axis, mirrored for a left knee)."""
        pose = tibia_pose(
            self.geometry, flexion_deg, ap_displacement_mm, ie_rotation_deg, frame="body"
        )
        return pose.rotation, pose.origin_mm
