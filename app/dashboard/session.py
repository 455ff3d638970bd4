"""One clinician's dashboard session: settings, the live closed loop, history and handlers.

Nothing here knows about websockets or viser: the GUI (``app.dashboard.view``) and the tests call
the same methods. Every value from a browser passes through :meth:`DashboardSession.set_value`,
which clamps it to the documented range before it reaches the science.
"""

from __future__ import annotations

import dataclasses
import io
import json
import threading
import zipfile
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import numpy.typing as npt
import pandas as pd

from app.dashboard.engine import (
    SETTING_RANGES,
    ControlSettings,
    GaitCycle,
    KneeSide,
    LiveEngine,
    StepBatch,
    normative_cycle,
    uploaded_cycle,
)
from kneebrace.conventions import DEFAULT_BODY_WEIGHT_KG
from kneebrace.datasets import LaxityData, load_default_laxity, read_laxity_csv
from kneebrace.errors import DataProblem, KneebraceDataError, OperatingRangeError
from kneebrace.gait import normative_max_body_weight_kg
from kneebrace.safety import SoftLimits

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class SliderSpec:
    """A numeric setting the browser may change: label, range, step and unit."""

    label: str
    low: float
    high: float
    step: float
    unit: str


#: Every numeric setting, in GUI order. The range is the one the server enforces.
SLIDERS: dict[str, SliderSpec] = {
    "priority_r": SliderSpec("AP-IE priority r", 0.0, 1.0, 0.05, ""),
    "gamma_ap": SliderSpec("gamma AP", 0.0, 20.0, 0.1, "N/mm"),
    "gamma_ie": SliderSpec("gamma IE", 0.0, 20.0, 0.1, "N/deg"),
    "slew_rate_n_per_s": SliderSpec("PAM slew rate", 80.0, 5120.0, 10.0, "N/s"),
    "f_max_n": SliderSpec("max PAM force", 1.0, 80.0, 1.0, "N"),
    "body_weight_kg": SliderSpec("body weight", 30.0, 200.0, 0.5, "kg"),
    "speed": SliderSpec("speed", 0.1, 10.0, 0.1, "x real time"),
    "magnification": SliderSpec("magnification", 1.0, 20.0, 0.5, "x"),
}
assert all(SLIDERS[k].low == lo and SLIDERS[k].high == hi for k, (lo, hi) in SETTING_RANGES.items())

#: Samples kept for the plots (two gait cycles are shown) and for the exported report.
HISTORY_SAMPLES = 30_000
PLOT_DECIMATION = 10
MAX_UPLOAD_BYTES = 1_000_000


class SettingRefused(ValueError):
    """A setting the session cannot apply; the message is shown to the clinician."""


@dataclass(frozen=True)
class PatientContext:
    """The patient a session simulates (from the profile store or the built-in demo).

    Attributes
    ----------
    patient_code:
        Opaque code of the patient (never a name).
    body_weight_kg:
        Body weight, kg (the profile allows 20-300; the dashboard runs 30-200 and within the
        gait's operating range).
    settings:
        Saved controller settings, or the thesis defaults.
    knee_side:
        ``"right"`` (default: cadaver C926B_R) or ``"left"``; mirrors the 3D drawing.
    soft_limits:
        The profile's soft-limit table as the supervisor's :class:`SoftLimits`, or None.
    soft_limit_rows:
        The same table as profile rows (``app.schemas.SoftLimitRow`` dicts), saved back as is.
    """

    patient_code: str = "DEMO"
    body_weight_kg: float = DEFAULT_BODY_WEIGHT_KG
    settings: dict[str, Any] = field(default_factory=dict)
    knee_side: KneeSide = "right"
    soft_limits: SoftLimits | None = None
    soft_limit_rows: tuple[dict[str, Any], ...] = ()

    def __post_init__(self) -> None:
        if self.knee_side not in ("left", "right"):
            raise ValueError(f"knee_side must be 'left' or 'right', got {self.knee_side!r}")


@dataclass
class CycleRecovery:
    """Running MAE sums of one gait cycle for recovery (Eq. 5.1)."""

    cycle: int
    braced_ap: float = 0.0
    deficient_ap: float = 0.0
    braced_ie: float = 0.0
    deficient_ie: float = 0.0
    samples: int = 0

    def add(self, batch: StepBatch, mask: npt.NDArray[np.bool_]) -> None:
        self.braced_ap += float(np.abs(batch.braced_ap_mm[mask] - batch.intact_ap_mm[mask]).sum())
        self.deficient_ap += float(
            np.abs(batch.deficient_ap_mm[mask] - batch.intact_ap_mm[mask]).sum()
        )
        self.braced_ie += float(np.abs(batch.braced_ie_deg[mask] - batch.intact_ie_deg[mask]).sum())
        self.deficient_ie += float(
            np.abs(batch.deficient_ie_deg[mask] - batch.intact_ie_deg[mask]).sum()
        )
        self.samples += int(mask.sum())

    def recovery_pct(self) -> tuple[float, float]:
        """Recovery (Eq. 5.1) of AP and IE motion, %; NaN where the deficient knee already
        moves like the intact one (no excess laxity to recover)."""

        def pct(braced: float, deficient: float) -> float:
            return 100.0 - 100.0 * braced / deficient if deficient > 1e-12 else float("nan")

        return pct(self.braced_ap, self.deficient_ap), pct(self.braced_ie, self.deficient_ie)


class DashboardSession:
    """Settings + live engine + history of one browser tab."""

    def __init__(self, patient: PatientContext, *, owner: str = "") -> None:
        self.patient = patient
        self.owner = owner
        self._lock = threading.RLock()
        self.messages: deque[str] = deque(maxlen=20)
        #: The session's own errors (refused settings, failed saves, a stopped loop), shown
        #: with the supervisor's fault log.
        self.errors: deque[dict[str, Any]] = deque(maxlen=200)
        self._archived_log: list[dict[str, Any]] = []
        saved = {k: v for k, v in patient.settings.items() if k in SLIDERS or k == "inverse_plant"}
        weight = float(np.clip(patient.body_weight_kg, *SETTING_RANGES["body_weight_kg"]))
        limit = normative_max_body_weight_kg()
        if weight > limit:
            self._error(
                "body_weight_refused",
                f"profile body weight {patient.body_weight_kg:g} kg: the normative gait loads "
                f"fit up to {limit:.1f} kg (thesis Sec. 3.7); running at {limit:.1f} kg",
            )
            weight = float(np.floor(limit * 10.0) / 10.0)
        self.control = ControlSettings(body_weight_kg=weight)
        self.speed = 1.0
        self.magnification = 5.0
        self.paused = False
        self.deficient_ap: pd.DataFrame | None = None
        self.deficient_ie: pd.DataFrame | None = None
        self.laxity_files = {"ap": "acl_deficient_ap.csv", "ie": "acl_deficient_ie.csv"}
        self.uploaded_gait: GaitCycle | None = None
        self.engine = LiveEngine(
            self.control, knee_side=patient.knee_side, soft_limits=patient.soft_limits
        )
        for name, value in saved.items():
            try:
                self.set_value(name, value)
            except ValueError as error:
                self._error("setting_refused", f"saved {name}: {error}")
        self._clear_history()

    @property
    def gait(self) -> str:
        return self.engine.gait.name

    # ----------------------------------------------------------------- settings
    def set_value(self, name: str, raw: object) -> float | bool:
        """Validate and clamp one setting from the browser and apply it at the next sample.

        Returns the value actually applied (the GUI writes it back to its control). A value
        that cannot be applied raises :class:`SettingRefused` (a ValueError) and changes nothing.
        """
        if name == "inverse_plant":
            if not isinstance(raw, bool):
                raise ValueError("inverse_plant must be true or false")
            with self._lock:
                self._configure(inverse_plant=raw)
            return raw
        spec = SLIDERS.get(name)
        if spec is None:
            raise KeyError(f"unknown setting {name!r}")
        if isinstance(raw, bool) or not isinstance(raw, int | float):
            raise ValueError(f"{name} must be a number")
        value = float(raw)
        if not np.isfinite(value):
            raise ValueError(f"{name} must be finite")
        value = float(np.clip(value, spec.low, spec.high))
        with self._lock:
            if name == "speed":
                self.speed = value
            elif name == "magnification":
                self.magnification = value
            else:
                self._configure(**{name: value})
        return value

    def _configure(self, **changes: float | bool) -> None:
        new = dataclasses.replace(self.control, **changes)  # type: ignore[arg-type]
        try:
            self.engine.configure(new)
        except (OperatingRangeError, KneebraceDataError) as error:
            detail = logged = str(error)
            if "body_weight_kg" in changes:
                detail = (
                    f"body weight {changes['body_weight_kg']:g} kg refused (still "
                    f"{self.control.body_weight_kg:g} kg): the gait loads would leave the "
                    f"model's operating range (thesis Sec. 3.7). The normative gait's loads fit "
                    f"up to {normative_max_body_weight_kg():.1f} kg."
                )
                logged = f"{detail} ({error})"
            self._error("setting_refused", logged)
            raise SettingRefused(detail) from None
        self.control = new

    def settings_dict(self) -> dict[str, float | bool]:
        with self._lock:
            out: dict[str, float | bool] = dataclasses.asdict(self.control)
            out["speed"] = self.speed
            out["magnification"] = self.magnification
            return out

    # ---------------------------------------------------------------- lifecycle
    def pause(self) -> None:
        self.paused = True

    def resume(self) -> None:
        self.paused = False

    def reset(self) -> bool:
        """Back to t = 0: new controller, supervisor and PAMs, no learned signal.

        Refused (False) while the supervisor holds a fault: a reset must not clear a fault
        behind the clinician's back; :meth:`reset_fault` first.
        """
        with self._lock:
            if self.engine.supervisor.fault is not None:
                self.messages.append("reset refused: clear the safety fault first")
                return False
            self._archived_log.extend(self._supervisor_log())
            self.engine.reset()
            self._clear_history()
            self.messages.append("simulation reset")
            return True

    def reset_learning(self) -> None:
        """Forget the learned ILC signal; time and settings continue."""
        with self._lock:
            self.engine.reset_learning()
            self.messages.append("learning reset")

    def reset_fault(self) -> bool:
        """The clinician's fault reset (``SafetySupervisor.reset``); True if the fault cleared
        (it clears only when the last sample's inputs were valid, ``docs/safety.md``)."""
        with self._lock:
            cleared = self.engine.reset_fault()
            self.messages.append("fault cleared" if cleared else "fault not cleared")
            return cleared

    def _clear_history(self) -> None:
        self._history: deque[StepBatch] = deque()
        self._history_samples = 0
        self.latest: StepBatch | None = None
        self.cycles: list[CycleRecovery] = []

    # ------------------------------------------------------------------- safety
    def _error(self, kind: str, detail: str) -> None:
        engine = getattr(self, "engine", None)
        time_s = engine.sample_index * engine.dt_s if engine is not None else 0.0
        self.errors.append({"time_s": time_s, "kind": kind, "severity": "error", "detail": detail})

    def record_error(self, kind: str, detail: str) -> None:
        """Log an error of the dashboard around the session (failed save, stopped loop)."""
        with self._lock:
            self._error(kind, detail)

    def _supervisor_log(self) -> list[dict[str, Any]]:
        return [dict(e, source="supervisor") for e in self.engine.supervisor.fault_log()]

    def fault_log(self) -> list[dict[str, Any]]:
        """The supervisor's log (``SafetySupervisor.fault_log``, earlier runs of this session
        first) followed by the session's own errors; JSON-safe dicts."""
        with self._lock:
            own = [dict(e, source="session") for e in self.errors]
            return [*self._archived_log, *self._supervisor_log(), *own]

    # ------------------------------------------------------------------ stepping
    def advance(self, n_samples: int) -> StepBatch:
        """Step plant and controller ``n_samples`` samples (1 ms each) with the current settings."""
        with self._lock:
            return self._advance(n_samples)

    def try_advance(self, n_samples: int) -> StepBatch | None:
        """:meth:`advance`, or None at once if another thread holds the session (an upload
        being refitted): the loop skips the tab for one round instead of waiting."""
        if not self._lock.acquire(blocking=False):
            return None
        try:
            return self._advance(n_samples)
        finally:
            self._lock.release()

    def _advance(self, n_samples: int) -> StepBatch:
        """Step and book-keep (history, recovery sums); the caller holds the lock."""
        batch = self.engine.step(n_samples)
        self.latest = batch
        self._history.append(batch)
        self._history_samples += len(batch)
        while self._history_samples - len(self._history[0]) >= HISTORY_SAMPLES:
            self._history_samples -= len(self._history.popleft())
        for cycle in np.unique(batch.cycle):
            if not self.cycles or self.cycles[-1].cycle != cycle:
                self.cycles.append(CycleRecovery(int(cycle)))
            self.cycles[-1].add(batch, batch.cycle == cycle)
        return batch

    def history(self, *, last_samples: int | None = None) -> dict[str, Array]:
        """Concatenated recent samples (all kept, or only the last ``last_samples``)."""
        with self._lock:
            batches: list[StepBatch] = []
            count = 0
            for batch in reversed(self._history):
                if last_samples is not None and count >= last_samples:
                    break
                batches.append(batch)
                count += len(batch)
        batches.reverse()
        if not batches:
            return {f.name: np.zeros(0) for f in dataclasses.fields(StepBatch)}
        out = {
            f.name: np.concatenate([getattr(b, f.name) for b in batches])
            for f in dataclasses.fields(StepBatch)
        }
        if last_samples is not None:
            out = {k: v[-last_samples:] for k, v in out.items()}
        return out

    def recovery_table(self) -> list[dict[str, float | int]]:
        """Recovery per completed gait cycle (Eq. 5.1), oldest first."""
        with self._lock:
            done = self.cycles[:-1]
        rows: list[dict[str, float | int]] = []
        for c in done:
            ap, ie = c.recovery_pct()
            rows.append({"cycle": c.cycle, "ap_recovery_pct": ap, "ie_recovery_pct": ie})
        return rows

    def plot_data(self) -> dict[str, tuple[Array, ...]]:
        """uPlot data tuples (x first) for the four live plots."""
        samples = 2 * self.engine.cycle_samples
        h = self.history(last_samples=samples)
        d = slice(None, None, PLOT_DECIMATION)
        t = h["time_s"][d]
        rec = self.recovery_table()[-30:]
        cycles = np.array([r["cycle"] for r in rec], dtype=float)
        return {
            "ap": (t, h["intact_ap_mm"][d], h["deficient_ap_mm"][d], h["braced_ap_mm"][d]),
            "ie": (t, h["intact_ie_deg"][d], h["deficient_ie_deg"][d], h["braced_ie_deg"][d]),
            "pam": (t, h["f_medial_n"][d], h["f_lateral_n"][d]),
            "recovery": (
                cycles,
                np.array([r["ap_recovery_pct"] for r in rec], dtype=float),
                np.array([r["ie_recovery_pct"] for r in rec], dtype=float),
            ),
        }

    def state_dict(self) -> dict[str, Any]:
        """What the REST layer reports for this session (JSON-ready)."""
        with self._lock:
            latest = self.latest
            rec = self.recovery_table()
            fault = self.engine.supervisor.fault
            state: dict[str, Any] = {
                "patient_code": self.patient.patient_code,
                "knee_side": self.patient.knee_side,
                "paused": self.paused,
                "time_s": float(latest.time_s[-1]) if latest is not None else 0.0,
                "cycle": int(latest.cycle[-1]) if latest is not None else 0,
                "settings": self.settings_dict(),
                "gait": self.gait,
                "laxity_source": dict(self.laxity_files),
                "latest_recovery": _finite_or_none(rec[-1]) if rec else None,
                "forces": None,
                "fault": None if fault is None else fault.as_dict(),
                "soft_limits": list(self.patient.soft_limit_rows),
            }
            if latest is not None:
                state["forces"] = {
                    "f_medial_n": float(latest.f_medial_n[-1]),
                    "f_lateral_n": float(latest.f_lateral_n[-1]),
                }
            return state

    # ------------------------------------------------------------------- uploads
    def upload_laxity(self, file_name: str, content: bytes) -> list[DataProblem]:
        """Replace the ACL deficient knee's AP or IE curves with an uploaded CSV.

        The header decides AP (``flexion_deg,ap_force_n,ap_displacement_mm``) or IE
        (``flexion_deg,ie_torque_nmm,ie_rotation_deg``); checks are ``kneebrace.datasets``'s and
        the refit is ``kneebrace.model.fit_knee_pair``'s (against the intact knee). Returns the
        problems found; on any problem nothing changes. The learned ILC signal is kept.
        """
        problems = _size_problem(file_name, content)
        if problems:
            return problems
        header = content[:200].decode("utf-8-sig", errors="replace").splitlines()[:1]
        dof: Literal["ap", "ie"] = "ie" if header and "ie_torque_nmm" in header[0] else "ap"
        try:
            table = read_laxity_csv(content, file_name=file_name, dof=dof)
            ap = table if dof == "ap" else self.deficient_ap
            ie = table if dof == "ie" else self.deficient_ie
            default = load_default_laxity("deficient")
            data = LaxityData(
                name=f"uploaded ({file_name})",
                ap=ap if ap is not None else default.ap,
                ie=ie if ie is not None else default.ie,
            )
            with self._lock:
                self.engine.set_plant(data)
        except KneebraceDataError as error:
            return error.problems
        except (OperatingRangeError, ValueError, RuntimeError) as error:
            return [DataProblem(f"cannot fit this knee: {error}", file=file_name)]
        with self._lock:
            self.deficient_ap, self.deficient_ie = ap, ie
            self.laxity_files[dof] = file_name
            self.messages.append(f"deficient {dof.upper()} laxity from {file_name}")
        return []

    def upload_gait(self, file_name: str, content: bytes) -> list[DataProblem]:
        """Use an uploaded gait cycle CSV (format in ``docs/dashboard.md``)."""
        problems = _size_problem(file_name, content)
        if problems:
            return problems
        try:
            gait = uploaded_cycle(
                content, file_name=file_name, body_weight_kg=self.control.body_weight_kg
            )
            with self._lock:
                self.engine.set_gait(gait)
        except KneebraceDataError as error:
            return error.problems
        except (OperatingRangeError, ValueError) as error:
            return [DataProblem(str(error), file=file_name)]
        with self._lock:
            self.uploaded_gait = gait
            self.messages.append(f"gait from {file_name}")
        return []

    def use_uploaded_gait(self) -> list[DataProblem]:
        """Back to the last uploaded gait (re-read at the current body weight)."""
        if self.uploaded_gait is None:
            return [DataProblem("upload a gait CSV first")]
        gait = self.uploaded_gait
        assert gait.source is not None
        return self.upload_gait(gait.name, gait.source)

    def use_default_gait(self) -> None:
        """Back to the normative gait (at the current body weight, which always fits it)."""
        with self._lock:
            self.engine.set_gait(normative_cycle(self.control.body_weight_kg))

    # -------------------------------------------------------------------- output
    def profile_settings(self) -> dict[str, float | bool]:
        """The settings worth saving to the patient's profile (not display-only ones)."""
        return dataclasses.asdict(self.control)

    def report_inputs(
        self,
    ) -> tuple[dict[str, Array], list[dict[str, float | int]], dict[str, Any]]:
        """What the report is built from (plain arrays and dicts: they cross to a worker
        process, ``app.api.routes.dashboard``): history, recovery per cycle, summary."""
        return self.history(), self.recovery_table(), self.summary()

    def export_report(self) -> bytes:
        """A zip: ``timeseries.csv`` (recent samples), ``plots.png``, ``summary.json``."""
        return build_report(*self.report_inputs())

    def summary(self) -> dict[str, Any]:
        state = self.state_dict()
        state["recovery_per_cycle"] = [_finite_or_none(r) for r in self.recovery_table()]
        state["equations"] = (
            "recovery: thesis Eq. 5.1; controller: kneebrace.control.controller.ThesisController "
            "(Eq. 4.1-4.5, Appendix E); every force through kneebrace.safety.SafetySupervisor"
        )
        state["fault_log"] = self.fault_log()
        return state


def build_report(
    history: dict[str, Array], recovery: list[dict[str, float | int]], summary: dict[str, Any]
) -> bytes:
    """The report zip of :meth:`DashboardSession.export_report` from its inputs."""
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", compression=zipfile.ZIP_DEFLATED) as archive:
        archive.writestr("timeseries.csv", _timeseries_csv(history))
        archive.writestr("plots.png", _plots_png(history, recovery))
        archive.writestr("summary.json", json.dumps(summary, indent=2))
    return buffer.getvalue()


def _size_problem(file_name: str, content: bytes) -> list[DataProblem]:
    if len(content) > MAX_UPLOAD_BYTES:
        return [DataProblem(f"file larger than {MAX_UPLOAD_BYTES // 1000} kB", file=file_name)]
    return []


def _finite_or_none(row: dict[str, float | int]) -> dict[str, float | int | None]:
    return {k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in row.items()}


def _timeseries_csv(history: dict[str, Array]) -> str:
    names = list(history)
    table = (
        np.column_stack([history[n].astype(float) for n in names])
        if history[names[0]].size
        else None
    )
    out = io.StringIO()
    out.write(",".join(names) + "\n")
    if table is not None:
        np.savetxt(out, table, delimiter=",", fmt="%.6g")
    return out.getvalue()


def _plots_png(history: dict[str, Array], recovery: list[dict[str, float | int]]) -> bytes:
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9, 9), dpi=80)
    axes = fig.subplots(4, 1)
    t = history["time_s"]
    for ax, dof, unit in ((axes[0], "ap", "mm"), (axes[1], "ie", "deg")):
        for knee in ("intact", "deficient", "braced"):
            ax.plot(t, history[f"{knee}_{dof}_{unit}"], label=knee)
        ax.set_ylabel(f"{dof.upper()} [{unit}]")
        ax.legend(loc="upper right")
    axes[2].plot(t, history["f_medial_n"], label="medial")
    axes[2].plot(t, history["f_lateral_n"], label="lateral")
    axes[2].set_ylabel("PAM force [N]")
    axes[2].set_xlabel("time [s]")
    axes[2].legend(loc="upper right")
    cycles = [r["cycle"] for r in recovery]
    axes[3].plot(cycles, [r["ap_recovery_pct"] for r in recovery], "o-", label="AP")
    axes[3].plot(cycles, [r["ie_recovery_pct"] for r in recovery], "o-", label="IE")
    axes[3].set_xlabel("gait cycle")
    axes[3].set_ylabel("recovery [%] (Eq. 5.1)")
    axes[3].legend(loc="lower right")
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png")
    return buffer.getvalue()
