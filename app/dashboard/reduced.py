"""Reduced science parts the dashboard runs on until their :mod:`kneebrace` modules land.

Each piece follows the thesis and the shared data, kept small enough to step five sessions at
1 kHz on two cores; :mod:`app.dashboard.engine` is the only user and swaps them for
``kneebrace.laxity`` / ``geometry`` / ``gait`` / ``control`` as those appear.

* :func:`normative_gait_cycle`: a smooth periodic flexion / AP-force / IE-torque cycle scaled by
  body weight (shape after thesis Fig. 4.3; not OrthoLoad data).
* :class:`ThesisControllerLite`: inverse plant from the App. J data (Eq. 4.1-4.2), Arimoto ILC
  (Eq. 4.3), Eq. 4.4-4.5 split, r-weighted saturation handler (Sec. 4.5.1) and slew limiter.
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass
from importlib import resources
from typing import TYPE_CHECKING, Literal

import numpy as np
import numpy.typing as npt

from kneebrace.conventions import (
    AP_LOAD_LIMIT_N,
    FLEXION_MAX_DEG,
    FLEXION_MIN_DEG,
    GRAVITY_M_PER_S2,
    IE_TORQUE_LIMIT_NMM,
)
from kneebrace.errors import DataProblem, KneebraceDataError

if TYPE_CHECKING:
    from app.dashboard.engine import ControlSettings

Array = npt.NDArray[np.float64]
Dof = Literal["ap", "ie"]

#: Column names of a laxity CSV per degree of freedom (same as ``kneebrace/data/laxity``).
LAXITY_COLUMNS: dict[Dof, tuple[str, str, str]] = {
    "ap": ("flexion_deg", "ap_force_n", "ap_displacement_mm"),
    "ie": ("flexion_deg", "ie_torque_nmm", "ie_rotation_deg"),
}
_LOAD_LIMIT = {"ap": AP_LOAD_LIMIT_N, "ie": IE_TORQUE_LIMIT_NMM}
#: Smallest compliance kept when making a measured curve monotone (mm/N or deg/(N*mm)).
_MIN_COMPLIANCE = 1e-6


@dataclass(frozen=True)
class GaitCycle:
    """One periodic gait cycle sampled on a fine grid (interpolated at any time).

    Attributes
    ----------
    duration_s:
        Cycle duration, s, 0.5-3.
    time_s, flexion_deg, ap_force_n, ie_torque_nmm:
        Samples over one cycle (same length, time strictly increasing from 0).
    name:
        Shown in the gait dropdown.
    """

    duration_s: float
    time_s: Array
    flexion_deg: Array
    ap_force_n: Array
    ie_torque_nmm: Array
    name: str

    def __post_init__(self) -> None:
        if not 0.5 <= self.duration_s <= 3.0:
            raise ValueError("gait cycle duration must be 0.5-3 s")

    def sample(self, t_s: Array) -> tuple[Array, Array, Array]:
        """Flexion (deg), AP force (N), IE torque (N*mm) at times within the cycle."""
        t = np.mod(t_s, self.duration_s)
        period = self.duration_s
        return tuple(  # type: ignore[return-value]
            np.interp(t, self.time_s, y, period=period)
            for y in (self.flexion_deg, self.ap_force_n, self.ie_torque_nmm)
        )


def normative_gait_cycle(
    *, body_weight_kg: float, duration_s: float = 1.1, n_points: int = 200
) -> GaitCycle:
    """A smooth level-walking cycle: flexion 5 -> 18 (loading) -> 5 -> 60 (swing) deg; AP shear
    up to ~20 %BW anterior in stance; IE torque ~ +-0.5 %BW*m. Shape after thesis Fig. 4.3."""
    phase = np.linspace(0.0, 1.0, n_points, endpoint=False)

    def bump(centre: float, width: float) -> Array:
        d = (phase - centre + 0.5) % 1.0 - 0.5
        return np.exp(-0.5 * (d / width) ** 2)

    weight_n = body_weight_kg * GRAVITY_M_PER_S2
    flexion = 5.0 + 13.0 * bump(0.15, 0.06) + 55.0 * bump(0.72, 0.09)
    stance = 1.0 / (1.0 + np.exp(-(0.6 - phase) / 0.02))
    ap_force = weight_n * stance * (0.20 * bump(0.18, 0.07) + 0.12 * bump(0.45, 0.07) - 0.04)
    ie_torque = weight_n * 1000.0 * stance * (0.005 * bump(0.2, 0.06) - 0.004 * bump(0.45, 0.06))
    return GaitCycle(
        duration_s=duration_s,
        time_s=phase * duration_s,
        flexion_deg=np.clip(flexion, FLEXION_MIN_DEG, FLEXION_MAX_DEG),
        ap_force_n=np.clip(ap_force, -AP_LOAD_LIMIT_N, AP_LOAD_LIMIT_N),
        ie_torque_nmm=np.clip(ie_torque, -IE_TORQUE_LIMIT_NMM, IE_TORQUE_LIMIT_NMM),
        name="normative level walking",
    )


def read_gait_cycle(content: bytes, *, file_name: str, body_weight_kg: float) -> GaitCycle:
    """Parse an uploaded gait CSV: ``time_s,flexion_deg,ap_force_pct_bw,ie_torque_pct_bw_m``
    (one cycle; loads in % body weight, as OrthoLoad publishes them; thesis Sec. 4.3)."""
    columns = ("time_s", "flexion_deg", "ap_force_pct_bw", "ie_torque_pct_bw_m")
    text = content.decode("utf-8-sig", errors="replace")
    reader = csv.reader(io.StringIO(text))
    header = [h.strip() for h in next(reader, [])]
    missing = [c for c in columns if c not in header]
    if missing:
        raise KneebraceDataError(
            DataProblem(f"missing column(s) {', '.join(missing)}", file=file_name, row=0)
        )
    problems: list[DataProblem] = []
    rows: list[list[float]] = []
    for row_number, row in enumerate(reader, start=1):
        if not any(c.strip() for c in row):
            continue
        parsed = []
        for name in columns:
            i = header.index(name)
            cell = row[i].strip() if i < len(row) else ""
            try:
                value = float(cell)
                if not np.isfinite(value):
                    raise ValueError
                parsed.append(value)
            except ValueError:
                problems.append(
                    DataProblem(f"{cell!r} is not a finite number", file_name, row_number, name)
                )
        if len(parsed) == 4:
            rows.append(parsed)
    if not problems and len(rows) < 4:
        problems.append(DataProblem("needs at least 4 samples", file=file_name))
    if problems:
        raise KneebraceDataError(problems)
    data = np.asarray(rows)
    weight_n = body_weight_kg * GRAVITY_M_PER_S2
    ap = data[:, 2] / 100.0 * weight_n
    ie = data[:, 3] / 100.0 * weight_n * 1000.0
    checks = [
        (np.diff(data[:, 0]) > 0, "time must increase", "time_s", 1),
        (
            (data[:, 1] >= FLEXION_MIN_DEG) & (data[:, 1] <= FLEXION_MAX_DEG),
            "flexion outside 0-90 deg",
            "flexion_deg",
            0,
        ),
        (
            np.abs(ap) <= AP_LOAD_LIMIT_N,
            "AP load outside +-400 N at this body weight",
            "ap_force_pct_bw",
            0,
        ),
        (
            np.abs(ie) <= IE_TORQUE_LIMIT_NMM,
            "IE torque outside +-12 500 N*mm at this body weight",
            "ie_torque_pct_bw_m",
            0,
        ),
    ]
    for ok, reason, column, offset in checks:
        for i in np.flatnonzero(~ok)[:5]:
            problems.append(DataProblem(reason, file_name, int(i) + 1 + offset, column))
    if problems:
        raise KneebraceDataError(problems)
    t = data[:, 0] - data[0, 0]
    duration = float(t[-1] + np.median(np.diff(t)))
    try:
        return GaitCycle(duration, t, data[:, 1], ap, ie, name=file_name)
    except ValueError as error:
        raise KneebraceDataError(DataProblem(str(error), file=file_name, column="time_s")) from None


def _inverse_plant_table(dof: Dof) -> tuple[Array, list[Array], list[Array]]:
    """App. J data: per flexion, output (mm or deg) increasing -> force component (N)."""
    name = f"{dof}.csv"
    content = resources.files("kneebrace").joinpath("data", "inverse_plant", name).read_text()
    data = np.genfromtxt(io.StringIO(content), delimiter=",", names=True)
    force_col = "ap_force_component_n" if dof == "ap" else "ie_force_component_n"
    out_col = "ap_displacement_mm" if dof == "ap" else "ie_rotation_deg"
    angles = np.unique(data["flexion_deg"])
    outputs, forces = [], []
    for angle in angles:
        block = data[data["flexion_deg"] == angle]
        order = np.argsort(block[out_col])
        outputs.append(np.asarray(block[out_col][order], float))
        forces.append(np.asarray(block[force_col][order], float))
    return angles, outputs, forces


class InversePlantLite:
    """Static inverse plant f(x) (AP) and g(theta) (IE) from the App. J data, interpolated
    linearly in the output and across flexion; outputs beyond the data clamp (Eq. 4.1-4.2)."""

    def __init__(self) -> None:
        self._tables = {dof: _inverse_plant_table(dof) for dof in ("ap", "ie")}

    def force_component_n(self, dof: Dof, output: Array, flexion_deg: Array) -> Array:
        angles, outputs, forces = self._tables[dof]
        output, flexion = np.broadcast_arrays(
            np.asarray(output, float), np.asarray(flexion_deg, float)
        )
        per_angle = np.stack(
            [np.interp(output, o, f) for o, f in zip(outputs, forces, strict=True)]
        )
        k = np.clip(np.searchsorted(angles, flexion, side="right") - 1, 0, angles.size - 2)
        w = np.clip((flexion - angles[k]) / (angles[k + 1] - angles[k]), 0.0, 1.0)
        cols = np.arange(output.size)
        flat_k = k.reshape(-1)
        lo = per_angle.reshape(angles.size, -1)[flat_k, cols]
        hi = per_angle.reshape(angles.size, -1)[flat_k + 1, cols]
        return ((1 - w.reshape(-1)) * lo + w.reshape(-1) * hi).reshape(output.shape)


def saturation_handler(
    f_medial_n: Array, f_lateral_n: Array, r: float, f_min_n: float, f_max_n: float
) -> tuple[Array, Array]:
    """Actuator saturation handler (thesis Sec. 4.5.1, Appendix E), vectorized.

    In range: unchanged. Otherwise the r = 1 solution keeps the average (AP) and the r = 0
    solution keeps the difference (IE), each saturating to the nearest limits when it cannot;
    a weight 0 < r < 1 blends the two linearly and clips.
    """
    m, lat = np.asarray(f_medial_n, float), np.asarray(f_lateral_n, float)
    inside = (m >= f_min_n) & (m <= f_max_n) & (lat >= f_min_n) & (lat <= f_max_n)
    # Keep the average: shift the saturated actuator's excess onto the other.
    avg = np.clip((m + lat) / 2.0, f_min_n, f_max_n)
    half = np.minimum(np.abs(m - lat) / 2.0, np.minimum(avg - f_min_n, f_max_n - avg))
    sign = np.sign(m - lat)
    ap_m, ap_l = avg + sign * half, avg - sign * half
    # Keep the difference: slide both until inside, saturating the difference if too big.
    diff = np.clip(m - lat, -(f_max_n - f_min_n), f_max_n - f_min_n)
    centre = np.clip((m + lat) / 2.0, f_min_n + np.abs(diff) / 2.0, f_max_n - np.abs(diff) / 2.0)
    ie_m, ie_l = centre + diff / 2.0, centre - diff / 2.0
    out_m = np.clip(r * ap_m + (1 - r) * ie_m, f_min_n, f_max_n)
    out_l = np.clip(r * ap_l + (1 - r) * ie_l, f_min_n, f_max_n)
    return np.where(inside, m, out_m), np.where(inside, lat, out_l)


class ThesisControllerLite:
    """Inverse plant + Arimoto ILC + saturation handler + slew limiter (thesis Ch. 4)."""

    def __init__(self, *, cycle_samples: int) -> None:
        self.cycle_samples = cycle_samples
        self.inverse_plant = InversePlantLite()
        self.reset()

    def reset_learning(self) -> None:
        """Forget the learned ILC signal u_k (Eq. 4.3)."""
        self.u_ap_n = np.zeros(self.cycle_samples)
        self.u_ie_n = np.zeros(self.cycle_samples)

    def reset(self) -> None:
        self.reset_learning()
        self.f_medial_n = 0.0
        self.f_lateral_n = 0.0

    def command(
        self,
        phase: npt.NDArray[np.int64],
        flexion_deg: Array,
        reference_ap_mm: Array,
        reference_ie_deg: Array,
        feedback: tuple[float, float],
        settings: ControlSettings,
        *,
        dt_s: float,
    ) -> tuple[Array, Array]:
        """PAM forces (N) for the batch's samples."""
        f_ap = self.u_ap_n[phase].copy()
        f_ie = self.u_ie_n[phase].copy()
        if settings.inverse_plant:
            ip = self.inverse_plant
            f_ap += ip.force_component_n("ap", reference_ap_mm, flexion_deg) - ip.force_component_n(
                "ap", np.full_like(flexion_deg, feedback[0]), flexion_deg
            )
            f_ie += ip.force_component_n(
                "ie", reference_ie_deg, flexion_deg
            ) - ip.force_component_n("ie", np.full_like(flexion_deg, feedback[1]), flexion_deg)
        medial = f_ap + f_ie / 2.0  # Eq. 4.4
        lateral = f_ap - f_ie / 2.0  # Eq. 4.5
        medial, lateral = saturation_handler(
            medial, lateral, settings.priority_r, 0.0, settings.f_max_n
        )
        max_step = settings.slew_rate_n_per_s * dt_s
        out_m, out_l = np.empty_like(medial), np.empty_like(lateral)
        fm, fl = self.f_medial_n, self.f_lateral_n
        for i in range(medial.size):
            fm = min(max(medial[i], fm - max_step), fm + max_step)
            fl = min(max(lateral[i], fl - max_step), fl + max_step)
            out_m[i], out_l[i] = fm, fl
        self.f_medial_n, self.f_lateral_n = fm, fl
        return np.clip(out_m, 0.0, settings.f_max_n), np.clip(out_l, 0.0, settings.f_max_n)

    def learn(
        self,
        phase: npt.NDArray[np.int64],
        intact_ap_mm: Array,
        braced_ap_mm: Array,
        intact_ie_deg: Array,
        braced_ie_deg: Array,
        settings: ControlSettings,
    ) -> None:
        """Arimoto update u_{k+1}(t) = u_k(t) + gamma e_k(t+1) (Eq. 4.3): the error seen at
        phase t+1 corrects the command stored for phase t. A braced knee more anterior than the
        intact one needs more AP pull; less internal rotation needs more medial force."""
        previous = (phase - 1) % self.cycle_samples
        limit = 2.0 * settings.f_max_n  # anti-windup: u cannot exceed what the PAMs can give
        self.u_ap_n[previous] = np.clip(
            self.u_ap_n[previous] + settings.gamma_ap * (braced_ap_mm - intact_ap_mm), -limit, limit
        )
        self.u_ie_n[previous] = np.clip(
            self.u_ie_n[previous] + settings.gamma_ie * (intact_ie_deg - braced_ie_deg),
            -limit,
            limit,
        )
