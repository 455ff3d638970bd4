"""Packing: the Python model and settings objects as the plain arrays the kernel reads.

This is the one place that knows both sides. Model data (the deficient knee's fitted laxity
tables, the brace geometry, the identified inverse plant, the PAM's Daerden-Lefeber constants,
the plant's Newton settings) are copied, not re-derived, from the existing objects into float64
arrays with a leading *model* dimension (one model per patient). Settings (controller, safety
supervisor, PAM limits) are arrays with a leading *run* dimension, so every run of a batch can
have its own, and a live run's settings are rewritten in place between calls. Each array is a
field of a small ``NamedTuple``; the compiled functions read fields by name.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from kneebrace.actuators import DEFAULT_PAM_MODEL, PamLimits, PamModel
from kneebrace.control.ilc import _check_period  # the ILC's own period validation
from kneebrace.control.inverse_plant import InversePlantTables, check_relaxation
from kneebrace.conventions import AP_LOAD_LIMIT_N, IE_TORQUE_LIMIT_NMM
from kneebrace.conventions import DOFS as KNEE_DOFS
from kneebrace.geometry import BraceGeometry, GeometricBrace
from kneebrace.kernel.control import PHASE_LEARNING, THESIS
from kneebrace.kernel.inverse_plant import InversePlantArrays, pack_inverse_plant
from kneebrace.laxity import KneeLaxityModel
from kneebrace.plant import _QUADRATIC_STEP, KneeBracePlant
from kneebrace.safety import SafetyLimits
from kneebrace.settings import BraceSettings

__all__ = [
    "DOFS",
    "CONTROLLER_CODES",
    "BraceArrays",
    "ControllerSettingsArrays",
    "LaxityArrays",
    "LoopModel",
    "ModelArrays",
    "NewtonArrays",
    "PamModelArrays",
    "PamSettingsArrays",
    "RunConfig",
    "SettingsArrays",
    "SupervisorSettingsArrays",
    "new_settings",
    "pack_models",
    "pack_settings",
    "soft_limit_points",
    "write_controller_settings",
    "write_pam_settings",
    "write_supervisor_settings",
]

Array = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

DOFS = ("ap", "ie")  # index 0 and 1 of every per-DoF axis


# -- model data --------------------------------------------------------------------------------


class LaxityArrays(NamedTuple):
    """Displacement-mode tables of one knee per model ``m`` and DoF (0 AP, 1 IE), zero-padded."""

    angles_deg: Array
    """[M, 2, A] fitted flexion angles, deg, increasing (the first ``n_angles`` are used)."""
    n_angles: IntArray
    """[M, 2] number of fitted angles (>= 2)."""
    knots_load: Array
    """[M, 2, K] load knots, N (AP) or N*mm (IE), increasing."""
    n_knots: IntArray
    """[M, 2] number of knots."""
    displacement: Array
    """[M, 2, A, K] displacement at the knots, mm (AP) or deg (IE)."""
    compliance: Array
    """[M, 2, A, K] compliance at the knots, mm/N or deg/(N*mm)."""
    load_limit: Array
    """[2] the knot tables' load range, N and N*mm (the thesis's operating range, Sec. 3.7)."""
    measured_load: Array
    """[M, 2, 2] lowest and highest load of the plant's measured range per DoF, N and N*mm
    (:meth:`~kneebrace.plant.KneeBracePlant.measured_load_range`: both knees)."""


class BraceArrays(NamedTuple):
    """:class:`~kneebrace.geometry.BraceGeometry` per model, mm (fields of the same names)."""

    femur_anterior_mm: Array
    femur_proximal_mm: Array
    femur_half_width_mm: Array
    tibia_anterior_mm: Array
    tibia_distal_mm: Array
    tibia_half_width_mm: Array


class PamModelArrays(NamedTuple):
    """:class:`~kneebrace.actuators.PamModel` per model, with the Eq. 2.2 constants it derives."""

    rest_length_mm: Array
    area_mm2: Array
    """Rest cross-section ``pi D_0^2 / 4``, mm^2."""
    bracket_a: Array
    """``3 / tan^2(theta_0)`` of Eq. 2.2."""
    bracket_b: Array
    """``1 / sin^2(theta_0)`` of Eq. 2.2."""
    max_pressure_kpa: Array


class NewtonArrays(NamedTuple):
    """The plant's equilibrium solve per model (:class:`~kneebrace.plant.KneeBracePlant`)."""

    tolerance_mm: Array
    tolerance_deg: Array
    max_iterations: IntArray
    quadratic_step: Array
    """Newton step (mm, deg) below which the solve stops without a confirming iteration."""


class ModelArrays(NamedTuple):
    """Everything physical the kernel needs, for ``M`` models (patients): the plant's
    (``deficient``, ``brace``) and the controller's own model of it (``control_deficient``,
    ``control_brace``: the same unless a run models mismatch)."""

    deficient: LaxityArrays
    brace: BraceArrays
    inverse: InversePlantArrays
    pam: PamModelArrays
    newton: NewtonArrays
    control_deficient: LaxityArrays
    control_brace: BraceArrays

    @property
    def n_models(self) -> int:
        return int(self.brace.femur_anterior_mm.shape[0])


@dataclass(frozen=True, kw_only=True)
class LoopModel:
    """One patient's closed-loop model: the plant, its brace, its inverse plant, its PAMs.

    Attributes
    ----------
    plant:
        The knee plant; its deficient knee must be a :class:`~kneebrace.laxity.KneeLaxityModel`
        in ``"displacement"`` interpolation with at least two fitted angles per DoF, and its
        brace the :class:`~kneebrace.geometry.GeometricBrace` of ``geometry``.
    geometry:
        The brace geometry (PAM lines of action).
    tables:
        The thesis controller's inverse plant, identified on the controller's model
        (:func:`~kneebrace.control.inverse_plant.identify_inverse_plant`).
    pam_model:
        PAM dimensions and pressure limit (Eq. 2.2).
    controller_plant, controller_geometry:
        The controller's model of the knee and brace (the phase-learning controller's
        Jacobian); None (default) = ``plant`` and ``geometry``. Another fit or the uncalibrated
        brace geometry models mismatch. Both or neither.
    """

    plant: KneeBracePlant
    geometry: BraceGeometry
    tables: InversePlantTables
    pam_model: PamModel = field(default=DEFAULT_PAM_MODEL)
    controller_plant: KneeBracePlant | None = None
    controller_geometry: BraceGeometry | None = None

    def __post_init__(self) -> None:
        if (self.controller_plant is None) != (self.controller_geometry is None):
            raise ValueError("give both controller_plant and controller_geometry, or neither")
        _check_kernel_plant(self.plant, self.geometry)
        _check_kernel_plant(self.control_plant, self.control_geometry)

    @property
    def control_plant(self) -> KneeBracePlant:
        """The controller's plant (``controller_plant``, else ``plant``)."""
        return self.plant if self.controller_plant is None else self.controller_plant

    @property
    def control_geometry(self) -> BraceGeometry:
        """The controller's brace geometry (``controller_geometry``, else ``geometry``)."""
        return self.geometry if self.controller_geometry is None else self.controller_geometry


def _check_kernel_plant(plant: KneeBracePlant, geometry: BraceGeometry) -> None:
    knee = plant.deficient
    if not isinstance(knee, KneeLaxityModel) or knee.interpolation != "displacement":
        raise ValueError(
            "the kernel models a deficient KneeLaxityModel in 'displacement' interpolation"
        )
    for dof in DOFS:
        if len(knee.flexion_deg_by_dof[dof]) < 2:
            raise ValueError(f"the deficient knee needs >= 2 fitted {dof.upper()} angles")
    brace = plant.brace
    if not isinstance(brace, GeometricBrace) or brace.geometry != geometry:
        raise ValueError("the plant's brace must be GeometricBrace(geometry)")


def _padded(rows: Sequence[npt.ArrayLike], width: int) -> Array:
    out = np.zeros((len(rows), width))
    for i, row in enumerate(rows):
        values = np.asarray(row, dtype=float)
        out[i, : values.size] = values
    return out


def _pack_laxity(plants: Sequence[KneeBracePlant]) -> LaxityArrays:
    """The deficient knees' displacement tables of ``plants`` (model ``m`` is ``plants[m]``)."""
    tables = [[p.deficient.displacement_tables(dof) for dof in DOFS] for p in plants]  # type: ignore[attr-defined]
    n_angles = max(len(t[0]) for per_dof in tables for t in per_dof)
    n_knots = max(len(t[1]) for per_dof in tables for t in per_dof)
    n_models = len(plants)
    laxity = LaxityArrays(
        angles_deg=np.zeros((n_models, 2, n_angles)),
        n_angles=np.zeros((n_models, 2), dtype=np.int64),
        knots_load=np.zeros((n_models, 2, n_knots)),
        n_knots=np.zeros((n_models, 2), dtype=np.int64),
        displacement=np.zeros((n_models, 2, n_angles, n_knots)),
        compliance=np.zeros((n_models, 2, n_angles, n_knots)),
        load_limit=np.array([AP_LOAD_LIMIT_N, IE_TORQUE_LIMIT_NMM]),
        measured_load=np.array(
            [[p.measured_load_range(dof) for dof in KNEE_DOFS] for p in plants],
            dtype=np.float64,
        ),
    )
    for m, per_dof in enumerate(tables):
        for d, (angles, knots, disp, comp) in enumerate(per_dof):
            a, k = disp.shape
            laxity.angles_deg[m, d, :a] = angles
            laxity.n_angles[m, d] = a
            laxity.knots_load[m, d, :k] = knots
            laxity.n_knots[m, d] = k
            laxity.displacement[m, d, :a, :k] = disp
            laxity.compliance[m, d, :a, :k] = comp
    return laxity


def _pack_brace(geometries: Sequence[BraceGeometry]) -> BraceArrays:
    return BraceArrays(
        *(
            np.array([getattr(g, name) for g in geometries], dtype=float)
            for name in BraceArrays._fields
        )
    )


def pack_models(models: Sequence[LoopModel]) -> ModelArrays:
    """The models' data as :class:`ModelArrays` (model ``m`` is ``models[m]``)."""
    if not models:
        raise ValueError("need at least one model")
    n_models = len(models)
    laxity = _pack_laxity([m.plant for m in models])
    inverse = pack_inverse_plant([m.tables for m in models])
    brace = _pack_brace([m.geometry for m in models])
    pams = [m.pam_model for m in models]
    # The bracket constants are the PamModel's own cached values (the same floats Eq. 2.2 uses).
    brackets = np.array([p._bracket_coefficients for p in pams], dtype=float)
    pam = PamModelArrays(
        rest_length_mm=np.array([p.rest_length_mm for p in pams], dtype=float),
        area_mm2=np.array([p.area_mm2 for p in pams], dtype=float),
        bracket_a=np.ascontiguousarray(brackets[:, 0]),
        bracket_b=np.ascontiguousarray(brackets[:, 1]),
        max_pressure_kpa=np.array([p.max_pressure_kpa for p in pams], dtype=float),
    )
    plants = [m.plant for m in models]
    newton = NewtonArrays(
        tolerance_mm=np.array([p.tolerance_mm for p in plants], dtype=float),
        tolerance_deg=np.array([p.tolerance_deg for p in plants], dtype=float),
        max_iterations=np.array([p.max_iterations for p in plants], dtype=np.int64),
        quadratic_step=np.full(n_models, _QUADRATIC_STEP),
    )
    return ModelArrays(
        deficient=laxity,
        brace=brace,
        inverse=inverse,
        pam=pam,
        newton=newton,
        control_deficient=_pack_laxity([m.control_plant for m in models]),
        control_brace=_pack_brace([m.control_geometry for m in models]),
    )


# -- settings ----------------------------------------------------------------------------------


class ControllerSettingsArrays(NamedTuple):
    """The controller's part of :class:`~kneebrace.settings.BraceSettings` per run (same field
    names): ``kind`` (:data:`~kneebrace.kernel.control.THESIS` or
    :data:`~kneebrace.kernel.control.PHASE_LEARNING`), the settings each controller reads, and the
    thesis controller's research option ``relaxation`` (the inverse-plant relaxation alpha)."""

    kind: IntArray
    priority_r: Array
    gamma_ap_n_per_mm: Array
    gamma_ie_n_per_deg: Array
    inverse_plant: BoolArray
    f_max_n: Array
    anti_windup: BoolArray
    learning_speed: Array
    relaxation: Array


#: Kernel code of each :data:`~kneebrace.settings.CONTROLLER_KINDS` value.
CONTROLLER_CODES = {"thesis": THESIS, "phase_learning": PHASE_LEARNING}


class SupervisorSettingsArrays(NamedTuple):
    """:class:`~kneebrace.safety.SafetyLimits` per run; the soft-limit table zero-padded to
    ``P`` points (``soft_n_points`` used)."""

    f_max_n: Array
    rise_rate_n_per_s: Array
    fall_rate_n_per_s: Array
    fault_ramp_rate_n_per_s: Array
    watchdog_samples: IntArray
    watchdog_identical_values: BoolArray
    soft_on: BoolArray
    soft_n_points: IntArray
    soft_flexion_deg: Array
    """[R, P] table flexion angles, deg."""
    soft_ap_on: BoolArray
    soft_max_ap_mm: Array
    """[R, P] maximum anterior AP displacement, mm."""
    soft_ie_on: BoolArray
    soft_max_ie_deg: Array
    """[R, P] maximum internal IE rotation, deg."""
    soft_ap_gain_n: Array
    soft_ap_length_mm: Array
    soft_ie_gain_n: Array
    soft_ie_length_deg: Array
    soft_time_constant_s: Array


class PamSettingsArrays(NamedTuple):
    """:class:`~kneebrace.actuators.PamLimits` per run, rates in N/s (inf = ideal actuator)."""

    f_max_n: Array
    rise_rate_n_per_s: Array
    fall_rate_n_per_s: Array


class SettingsArrays(NamedTuple):
    """Per-run settings: which model, the sample period, and each stage's settings."""

    model_index: IntArray
    dt_s: Array
    controller: ControllerSettingsArrays
    supervisor: SupervisorSettingsArrays
    pam: PamSettingsArrays

    @property
    def n_runs(self) -> int:
        return int(self.model_index.shape[0])


@dataclass(frozen=True, kw_only=True)
class RunConfig:
    """One run's settings.

    Attributes
    ----------
    settings:
        The clinician's settings; the controller reads r, the gains, inverse plant on/off,
        anti-windup and ``f_max_n`` from them.
    safety:
        Supervisor limits (f_max, slew, fault ramp, watchdog, soft limits); what the settings
        mean for the supervisor is :func:`kneebrace.loop.safety_limits_for`.
    pam_limits:
        PAM force range and slew in N/s (:func:`kneebrace.loop.pam_limits_for`).
    period_samples:
        ILC iteration length (the gait cycle), samples, an int >= 1.
    relaxation:
        Inverse-plant relaxation alpha in (0, 1] (research option; 1 = literal Eq. 4.1).
    model:
        Index of the run's :class:`LoopModel` in the models packed with it, >= 0.
    """

    settings: BraceSettings
    safety: SafetyLimits
    pam_limits: PamLimits
    period_samples: int
    relaxation: float = 0.5
    model: int = 0

    def __post_init__(self) -> None:
        _check_period(self.period_samples)
        check_relaxation(self.relaxation)
        if isinstance(self.model, bool) or not isinstance(self.model, int) or self.model < 0:
            raise ValueError(f"model must be an index >= 0, got {self.model!r}")


def soft_limit_points(limits: SafetyLimits) -> int:
    """Points of the soft-limit table (0 without soft limits)."""
    return 0 if limits.soft_limits is None else len(limits.soft_limits.flexion_deg)


def new_settings(n_runs: int, *, dt_s: float, soft_points: int = 1) -> SettingsArrays:
    """Zeroed settings for ``n_runs`` runs (fill them with the ``write_*`` functions)."""
    if not (math.isfinite(dt_s) and 0.0 < dt_s <= 0.1):
        raise ValueError(f"dt_s must be in (0, 0.1] s, got {dt_s!r}")
    width = max(1, soft_points)

    def zeros(cls: type, bools: tuple[str, ...] = (), ints: tuple[str, ...] = ()) -> dict:
        out: dict[str, np.ndarray] = {}
        for name in cls._fields:  # type: ignore[attr-defined]
            dtype = np.bool_ if name in bools else np.int64 if name in ints else np.float64
            shape = (n_runs, width) if name.startswith(("soft_flexion", "soft_max")) else (n_runs,)
            out[name] = np.zeros(shape, dtype=dtype)
        return out

    return SettingsArrays(
        model_index=np.zeros(n_runs, dtype=np.int64),
        dt_s=np.full(n_runs, float(dt_s)),
        controller=ControllerSettingsArrays(
            **zeros(
                ControllerSettingsArrays, bools=("inverse_plant", "anti_windup"), ints=("kind",)
            )
        ),
        supervisor=SupervisorSettingsArrays(
            **zeros(
                SupervisorSettingsArrays,
                bools=("watchdog_identical_values", "soft_on", "soft_ap_on", "soft_ie_on"),
                ints=("watchdog_samples", "soft_n_points"),
            )
        ),
        pam=PamSettingsArrays(**zeros(PamSettingsArrays)),
    )


def write_controller_settings(
    arrays: ControllerSettingsArrays, r: int, settings: BraceSettings, relaxation: float
) -> None:
    """Row ``r`` := the controller's part of ``settings`` (validated on their construction)
    and ``relaxation``."""
    if not isinstance(settings, BraceSettings):
        raise TypeError("settings must be kneebrace.settings.BraceSettings")
    if settings.controller not in CONTROLLER_CODES:
        raise ValueError(f"the kernel has no controller {settings.controller!r}")
    arrays.kind[r] = CONTROLLER_CODES[settings.controller]
    for name in ControllerSettingsArrays._fields[1:-1]:
        getattr(arrays, name)[r] = getattr(settings, name)
    arrays.relaxation[r] = check_relaxation(relaxation)


def write_supervisor_settings(
    arrays: SupervisorSettingsArrays, r: int, limits: SafetyLimits
) -> SupervisorSettingsArrays:
    """Row ``r`` := ``limits``; returns the arrays, widened if the soft-limit table is longer."""
    if not isinstance(limits, SafetyLimits):
        raise TypeError("limits must be SafetyLimits")
    points = soft_limit_points(limits)
    if points > arrays.soft_flexion_deg.shape[1]:
        grown = {}
        for name in ("soft_flexion_deg", "soft_max_ap_mm", "soft_max_ie_deg"):
            old = getattr(arrays, name)
            new = np.zeros((old.shape[0], points))
            new[:, : old.shape[1]] = old
            grown[name] = new
        arrays = arrays._replace(**grown)
    for name in ("f_max_n", "rise_rate_n_per_s", "fall_rate_n_per_s", "fault_ramp_rate_n_per_s"):
        getattr(arrays, name)[r] = getattr(limits, name)
    arrays.watchdog_samples[r] = limits.watchdog_samples
    arrays.watchdog_identical_values[r] = limits.watchdog_identical_values
    soft = limits.soft_limits
    arrays.soft_on[r] = soft is not None
    arrays.soft_n_points[r] = points
    for name in ("soft_flexion_deg", "soft_max_ap_mm", "soft_max_ie_deg"):
        getattr(arrays, name)[r] = 0.0
    if soft is not None:
        arrays.soft_flexion_deg[r, :points] = soft.flexion_deg
        arrays.soft_ap_on[r] = soft.max_anterior_ap_mm is not None
        arrays.soft_ie_on[r] = soft.max_internal_ie_deg is not None
        if soft.max_anterior_ap_mm is not None:
            arrays.soft_max_ap_mm[r, :points] = soft.max_anterior_ap_mm
        if soft.max_internal_ie_deg is not None:
            arrays.soft_max_ie_deg[r, :points] = soft.max_internal_ie_deg
        arrays.soft_ap_gain_n[r] = soft.ap_gain_n
        arrays.soft_ap_length_mm[r] = soft.ap_length_mm
        arrays.soft_ie_gain_n[r] = soft.ie_gain_n
        arrays.soft_ie_length_deg[r] = soft.ie_length_deg
        arrays.soft_time_constant_s[r] = soft.restraint_time_constant_s
    else:
        arrays.soft_ap_on[r] = False
        arrays.soft_ie_on[r] = False
    return arrays


def write_pam_settings(arrays: PamSettingsArrays, r: int, limits: PamLimits) -> None:
    """Row ``r`` := ``limits`` (rates converted to N/s; ideal = inf)."""
    if not isinstance(limits, PamLimits):
        raise TypeError("pam_limits must be PamLimits")
    arrays.f_max_n[r] = limits.f_max_n
    arrays.rise_rate_n_per_s[r] = limits.rise_rate_n_per_s
    arrays.fall_rate_n_per_s[r] = limits.fall_rate_n_per_s


def pack_settings(configs: Sequence[RunConfig], *, dt_s: float, n_models: int) -> SettingsArrays:
    """The runs' settings as :class:`SettingsArrays` (run ``r`` is ``configs[r]``)."""
    if not configs:
        raise ValueError("need at least one run")
    for r, config in enumerate(configs):
        if config.model >= n_models:
            raise ValueError(f"run {r} uses model {config.model}, only {n_models} packed")
    points = max(soft_limit_points(c.safety) for c in configs)
    settings = new_settings(len(configs), dt_s=dt_s, soft_points=points)
    for r, config in enumerate(configs):
        settings.model_index[r] = config.model
        write_controller_settings(settings.controller, r, config.settings, config.relaxation)
        write_supervisor_settings(settings.supervisor, r, config.safety)
        write_pam_settings(settings.pam, r, config.pam_limits)
    return settings
