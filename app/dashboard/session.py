"""One clinician's dashboard tab: a :class:`kneebrace.live.LiveRun` of a stored patient.

The tab runs what the patient's profile says: the stored knees and gait (built into a
:class:`kneebrace.patient.Patient` by :func:`app.services.datasets.patient_for`, the function
REST simulations use too) and the stored settings, through the engine's one loop. Nothing here
controls, learns or validates data by itself: every value from a browser is clamped to its range
in :mod:`kneebrace.settings` and applied through the engine; uploads go through the profile
service's checks and storage (:class:`SessionStore`); "Save to profile" writes exactly the
changes the tab made, or nothing.

Nothing here knows about websockets or viser: the GUI (``app.dashboard.view``) and the tests call
the same methods.
"""

from __future__ import annotations

import dataclasses
import io
import json
import threading
import zipfile
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import datetime
from typing import Any, Literal, Protocol

import numpy as np
import numpy.typing as npt

from app.dashboard.report import build_pdf, safety_summary
from app.schemas import (
    DefaultGait,
    ProfileData,
    SettingsModel,
    UploadedFile,
    UploadedGait,
)
from app.services import datasets as ds
from app.services.errors import InvalidData, ServiceError
from kneebrace.assessment import RecoveryVerdict, judge_cycle
from kneebrace.errors import DataProblem, KneebraceDataError, OperatingRangeError
from kneebrace.gait import NORMATIVE_GAIT_NAME
from kneebrace.gait_import import gait_format
from kneebrace.gait_reading import FlexionSign
from kneebrace.live import LiveRun, StepBatch
from kneebrace.patient import InputFile, Patient, sha256_hex
from kneebrace.plots import plot_forces, plot_motion, plot_recovery_per_cycle
from kneebrace.settings import BODY_WEIGHT, CONTROLLER_KINDS, NumberSpec, number_specs

Array = npt.NDArray[np.float64]

#: Display-only settings of a tab (not saved to the profile).
DISPLAY_SETTINGS: dict[str, NumberSpec] = {
    "speed": NumberSpec(
        "Playback speed", "x real time", 0.1, 10.0, 0.1, "Simulated time per second.", ""
    ),
    "magnification": NumberSpec(
        "Motion shown enlarged",
        "x",
        1.0,
        20.0,
        0.5,
        "Knee motion drawn this many times larger.",
        "",
        hint="The knee's shift and rotation are a few millimetres and degrees: the 3D view "
        "draws them this many times larger (the plots show the true values).",
    ),
}
#: Every number a browser may set: the clinician's settings, the body weight, the display.
NUMBER_SETTINGS: dict[str, NumberSpec] = {
    **number_specs(),
    "body_weight_kg": BODY_WEIGHT,
    **DISPLAY_SETTINGS,
}
#: Switches a browser may set.
SWITCHES = ("inverse_plant", "anti_windup")
#: Points per live motion plot at most (the history is decimated to it) and largest upload
#: (bytes).
PLOT_POINTS = 600
MAX_UPLOAD_BYTES = 1_000_000
#: History windows of the live plots: label -> gait cycles shown (None = everything kept: the
#: last 30 s of motion, the last 1000 cycles of recovery).
PLOT_WINDOWS: dict[str, int | None] = {
    "last 2 steps": 2,
    "last 5 steps": 5,
    "whole session": None,
}
#: Cycles of recovery a windowed recovery plot shows.
RECOVERY_WINDOW_CYCLES = 30


class SettingRefused(ValueError):
    """A setting the session cannot apply; the message is shown to the clinician."""


class SessionRefused(Exception):
    """The patient's stored data cannot be run; the message says why (shown in the tab)."""

    def __init__(self, message: str, problems: list[DataProblem] | None = None) -> None:
        super().__init__(message)
        self.problems = problems or []


class SessionStore(Protocol):
    """What a tab needs of the profile store, bound to its clinician (``app.dashboard.manager``):
    store a checked upload, and save a new profile version if it differs."""

    def store_upload(
        self, kind: str, content: bytes, file_name: str, check: Callable[[bytes, str], object]
    ) -> tuple[str, datetime]: ...

    def save(self, profile: ProfileData) -> list[dict[str, Any]]: ...


@dataclass(frozen=True)
class PatientContext:
    """The stored patient a tab runs: code, current profile version and the files it uses.

    ``files`` maps sha256 to (bytes, upload time) for every upload the profile refers to;
    ``stored`` is False for the built-in demo of a dashboard without a profile store.
    """

    patient_code: str = "DEMO"
    profile: ProfileData = field(default_factory=ProfileData)
    files: ds.StoredFiles = field(default_factory=dict)
    stored: bool = False


class DashboardSession:
    """Settings + live run + messages of one browser tab.

    Raises
    ------
    SessionRefused
        If the stored profile cannot be run (a file that no longer fits, loads out of range).
    """

    def __init__(
        self, context: PatientContext, *, owner: str = "", store: SessionStore | None = None
    ) -> None:
        self.context = context
        self.owner = owner
        self.store = store
        self._lock = threading.RLock()
        self.messages: deque[str] = deque(maxlen=20)
        #: The session's own errors (refused settings, failed saves, a stopped loop), shown
        #: with the supervisor's fault log.
        self.errors: deque[dict[str, Any]] = deque(maxlen=200)
        self.speed = 1.0
        self.magnification = 5.0
        self.paused = False
        profile = context.profile
        self._laxity_refs = {
            f"{knee}_{dof}": getattr(getattr(profile.laxity, knee), dof)
            for knee in ("intact", "deficient")
            for dof in ("ap", "ie")
        }
        self._gait_ref: DefaultGait | UploadedGait = profile.gait
        self._last_upload: tuple[Patient, UploadedGait] | None = None
        try:
            patient = ds.patient_for(context.patient_code, profile, context.files)
            self.run = LiveRun(patient, profile.settings.to_engine())
        except InvalidData as error:
            raise SessionRefused(
                f"{context.patient_code}: the stored data cannot be used: {error.message}",
                error.problems,
            ) from None
        except (KneebraceDataError, OperatingRangeError, ValueError) as error:
            problems = error.problems if isinstance(error, KneebraceDataError) else []
            raise SessionRefused(
                f"{context.patient_code}: the stored profile cannot run: {error}", problems
            ) from None
        if isinstance(profile.gait, UploadedGait):
            self._last_upload = (patient, profile.gait)

    @property
    def patient(self) -> Patient:
        return self.run.patient

    @property
    def patient_code(self) -> str:
        return self.context.patient_code

    @property
    def gait(self) -> str:
        """Name of the gait being run."""
        return self.run.cycle_data.name

    @property
    def latest(self) -> StepBatch | None:
        return self.run.latest

    # ---------------------------------------------------------------- settings
    def set_value(self, name: str, raw: object) -> float | bool:
        """Validate and clamp one value from the browser and apply it at the next sample.

        Returns the value actually applied (the GUI writes it back to its control). A value
        that cannot be applied raises :class:`SettingRefused` (a ValueError); nothing changes.
        """
        if name in SWITCHES:
            if not isinstance(raw, bool):
                raise ValueError(f"{name} must be true or false")
            self._apply_settings(**{name: raw})
            return raw
        spec = NUMBER_SETTINGS.get(name)
        if spec is None:
            raise KeyError(f"unknown setting {name!r}")
        if isinstance(raw, bool) or not isinstance(raw, int | float):
            raise ValueError(f"{name} must be a number")
        value = float(raw)
        if not np.isfinite(value):
            raise ValueError(f"{name} must be finite")
        value = spec.clamp(value)
        with self._lock:
            if name in DISPLAY_SETTINGS:
                setattr(self, name, value)
            elif name == "body_weight_kg":
                self._change_patient(self.patient.replace(body_weight_kg=value), name)
            else:
                self._apply_settings(**{name: value})
        return value

    def set_controller(self, kind: str) -> str:
        """Another control method from the next sample on (it starts learning afresh; the
        supervisor, the PAMs and the knee go on). Returns the kind applied."""
        if kind not in CONTROLLER_KINDS:
            raise SettingRefused(f"unknown control method {kind!r}")
        self._apply_settings(controller=kind)
        return kind

    def _apply_settings(self, **changes: float | bool | str) -> None:
        with self._lock:
            try:
                self.run.apply_settings(self.run.settings.replace(**changes))
            except ValueError as error:
                self._error("setting_refused", str(error))
                raise SettingRefused(str(error)) from None

    def _change_patient(self, patient: Patient, what: str) -> None:
        try:
            self.run.set_patient(patient)
        except (OperatingRangeError, KneebraceDataError, ValueError) as error:
            self._error("setting_refused", f"{what}: {error}")
            raise SettingRefused(str(error)) from None

    def settings_dict(self) -> dict[str, Any]:
        """Every value the GUI shows: the clinician's settings, body weight, display settings."""
        with self._lock:
            out: dict[str, Any] = self.run.settings.to_dict()
            out["body_weight_kg"] = self.patient.body_weight_kg
            out["speed"] = self.speed
            out["magnification"] = self.magnification
            return out

    # --------------------------------------------------------------- lifecycle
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
            if self.run.loop.supervisor.fault is not None:
                self.messages.append("reset refused: clear the safety fault first")
                return False
            self.run.reset()
            self.messages.append("simulation reset")
            return True

    def reset_learning(self) -> None:
        """Forget the learned signal; time and settings continue."""
        self.run.reset_learning()
        self.messages.append("learning reset")

    def reset_fault(self) -> bool:
        """The clinician's fault reset (``SafetySupervisor.reset``); True if it cleared."""
        cleared = self.run.reset_fault()
        self.messages.append("fault cleared" if cleared else "fault not cleared")
        return cleared

    # ------------------------------------------------------------------ safety
    def _error(self, kind: str, detail: str) -> None:
        self.errors.append(
            {"time_s": self.run.time_s, "kind": kind, "severity": "error", "detail": detail}
        )

    def record_error(self, kind: str, detail: str) -> None:
        """Log an error of the dashboard around the session (failed save, stopped loop)."""
        with self._lock:
            self._error(kind, detail)

    def fault_log(self) -> list[dict[str, Any]]:
        """The supervisor's log (earlier runs of this session first) followed by the session's
        own errors; JSON-safe dicts."""
        own = [dict(e, source="session") for e in self.errors]
        return [*(dict(e, source="supervisor") for e in self.run.fault_log()), *own]

    # ---------------------------------------------------------------- stepping
    def advance(self, n_samples: int) -> StepBatch:
        """Step the loop ``n_samples`` samples (1 ms each) with the current settings."""
        return self.run.step(n_samples)

    def try_advance(self, n_samples: int) -> StepBatch | None:
        """:meth:`advance`, or None at once if a change is being applied."""
        return self.run.try_step(n_samples)

    def recovery_table(self) -> list[dict[str, float | int | None]]:
        """Recovery per completed gait cycle (Eq. 5.1), oldest first (the last 1000)."""
        return [
            {
                "cycle": c.cycle,
                "ap_recovery_pct": c.recovery_ap_pct,
                "ie_recovery_pct": c.recovery_ie_pct,
            }
            for c in self.run.completed_cycles()
        ]

    def plot_data(self, window_cycles: int | None = 2) -> dict[str, tuple[Array, ...]]:
        """uPlot data tuples (x first) for the four live plots, over the last ``window_cycles``
        gait cycles (None: all kept samples and cycles). Motion series: injured knee without
        brace, braced, healthy (the target, drawn last). Recovery: AP, IE, and the 0 % and
        100 % reference lines."""
        stride = self.run.cycle_data.stride_samples
        h = self.run.history(last_samples=None if window_cycles is None else window_cycles * stride)
        n = h["time_s"].size
        d = slice(None, None, max(1, -(-n // PLOT_POINTS)))
        t = h["time_s"][d]
        rec = self.run.completed_cycles()
        if window_cycles is not None:
            rec = rec[-RECOVERY_WINDOW_CYCLES:]

        def values(v: list[float | None]) -> Array:
            return np.array([np.nan if x is None else x for x in v], dtype=float)

        cycles = np.array([c.cycle for c in rec], dtype=float)
        return {
            "ap": (t, h["deficient_ap_mm"][d], h["braced_ap_mm"][d], h["intact_ap_mm"][d]),
            "ie": (t, h["deficient_ie_deg"][d], h["braced_ie_deg"][d], h["intact_ie_deg"][d]),
            "pam": (t, h["f_medial_n"][d], h["f_lateral_n"][d]),
            "recovery": (
                cycles,
                values([c.recovery_ap_pct for c in rec]),
                values([c.recovery_ie_pct for c in rec]),
                np.zeros_like(cycles),
                np.full_like(cycles, 100.0),
            ),
        }

    def recovery_verdicts(self) -> tuple[RecoveryVerdict, RecoveryVerdict] | None:
        """The last completed gait cycle's recovery in words, with likely causes
        (:func:`kneebrace.assessment.judge_cycle`); None before the first cycle ends."""
        with self._lock:
            completed = self.run.completed_cycles()
            if not completed:
                return None
            last = completed[-1]
            h = self.run.history(last_samples=3 * self.run.cycle_data.stride_samples)
            in_cycle = h["cycle"] == last.cycle
            changes = [c for c in self.run.changes if c.cycle <= last.cycle]
            since = last.cycle - changes[-1].cycle if changes else last.cycle + 1
            return judge_cycle(
                recovery_ap_pct=last.recovery_ap_pct,
                recovery_ie_pct=last.recovery_ie_pct,
                samples={k: v[in_cycle] for k, v in h.items()},
                settings=self.run.settings,
                cycles_since_change=since,
                fault_latched=self.run.loop.supervisor.fault is not None,
            )

    def sources(self) -> dict[str, dict[str, Any]]:
        """What the tab runs on: each input's name, hash, upload time and a line for people."""
        return {
            name: {
                **source.as_dict(),
                "uploaded_at": source.uploaded_at,
                "shown_as": source.describe(),
            }
            for name, source in self.run.sources().items()
        }

    def extrapolation(self) -> dict[str, dict[str, Any]]:
        """How much the knee model extrapolated beyond the measured laxity data
        (:mod:`kneebrace.extrapolation`): over the last gait cycle (``last_step``, what the
        status shows) and since the last reset (``session``, what the reports show)."""
        with self._lock:
            stride = self.run.cycle_data.stride_samples
            return {
                "last_step": self.run.extrapolation(last_samples=stride).to_dict(),
                "session": self.run.extrapolation().to_dict(),
            }

    def state_dict(self) -> dict[str, Any]:
        """What the REST layer reports for this session (JSON-ready)."""
        with self._lock:
            latest = self.run.latest
            rec = self.run.completed_cycles()
            fault = self.run.loop.supervisor.fault
            state: dict[str, Any] = {
                "patient_code": self.patient_code,
                "knee_side": self.patient.knee_side,
                "paused": self.paused,
                "time_s": float(latest.time_s[-1]) if latest is not None else 0.0,
                "cycle": int(latest.cycle[-1]) if latest is not None else 0,
                "settings": self.settings_dict(),
                "gait": self.gait,
                "sources": self.sources(),
                "latest_recovery": None
                if not rec
                else {
                    "cycle": rec[-1].cycle,
                    "ap_recovery_pct": rec[-1].recovery_ap_pct,
                    "ie_recovery_pct": rec[-1].recovery_ie_pct,
                },
                "forces": None,
                "fault": None if fault is None else fault.as_dict(),
                "extrapolation": self.extrapolation(),
            }
            if latest is not None:
                state["forces"] = {
                    "f_medial_n": float(latest.f_medial_n[-1]),
                    "f_lateral_n": float(latest.f_lateral_n[-1]),
                }
            return state

    # ----------------------------------------------------------------- uploads
    def upload_laxity(self, file_name: str, content: bytes) -> list[DataProblem]:
        """Use an uploaded laxity CSV for the injured knee's AP or IE curves (the header says
        which: ``flexion_deg,ap_force_n,ap_displacement_mm`` or ``...ie_torque_nmm,
        ie_rotation_deg``). Checked and stored by the profile service (the checks REST uploads
        pass), refitted against the healthy knee; on any problem nothing changes. The learned
        signal is kept. Saved to the profile with "Save to profile"."""
        problems = _size_problem(file_name, content)
        if problems:
            return problems
        header = content[:200].decode("utf-8-sig", errors="replace").splitlines()[:1]
        dof: Literal["ap", "ie"] = "ie" if header and "ie_torque_nmm" in header[0] else "ap"
        slot = f"deficient_{dof}"

        def candidate(data: bytes, label: str) -> Patient:
            return self.patient.replace(**{slot: InputFile(label, data)})

        def check(data: bytes, label: str) -> object:
            ds.parse_laxity(data, file_name=label, dof=dof)
            return ds.checked(lambda: candidate(data, label).knee_models, file_name=label)

        stored = self._store(ds.laxity_kind(dof), content, file_name, check)
        if isinstance(stored, list):
            return stored
        sha, uploaded_at, label = stored
        patient = self.patient.replace(
            **{slot: InputFile(label, content, uploaded_at=uploaded_at.isoformat())}
        )
        try:
            self._change_patient(patient, f"laxity {label}")
        except SettingRefused as refused:
            return [DataProblem(str(refused), file=label)]
        self._laxity_refs[slot] = UploadedFile(sha256=sha, file_name=label)
        self.messages.append(f"injured knee {dof.upper()} laxity from {label}")
        return []

    def upload_gait(
        self,
        file_name: str,
        content: bytes,
        *,
        side: Literal["left", "right"] | None = None,
        flexion_sign: FlexionSign = "auto",
    ) -> list[DataProblem]:
        """Use an uploaded gait file (CSV, OpenSim .mot/.sto or C3D; ``side`` and ``flexion_sign``
        as in :class:`app.schemas.UploadedGait`), checked and stored like a REST upload."""
        problems = _size_problem(file_name, content)
        if problems:
            return problems
        try:
            fmt = gait_format(file_name)
        except KneebraceDataError as error:
            return error.problems

        def candidate(data: bytes, label: str, uploaded_at: str | None = None) -> Patient:
            return self.patient.replace(
                gait=InputFile(label, data, uploaded_at=uploaded_at),
                gait_format=fmt,
                gait_side=side,
                gait_flexion_sign=flexion_sign,
            )

        def check(data: bytes, label: str) -> object:
            ds.check_gait_bytes(data, file_name=label, fmt=fmt)
            return ds.checked(candidate(data, label).gait_cycle, file_name=label)

        stored = self._store(ds.gait_kind(fmt), content, file_name, check)
        if isinstance(stored, list):
            return stored
        sha, uploaded_at, label = stored
        patient = candidate(content, label, uploaded_at.isoformat())
        try:
            self._change_patient(patient, f"gait {label}")
        except SettingRefused as refused:
            return [DataProblem(str(refused), file=label)]
        ref = UploadedGait(
            sha256=sha, file_name=label, format=fmt, side=side, flexion_sign=flexion_sign
        )
        self._gait_ref = ref
        self._last_upload = (patient, ref)
        self.messages.append(f"gait from {label}")
        return []

    def _store(
        self, kind: str, content: bytes, file_name: str, check: Callable[[bytes, str], object]
    ) -> tuple[str, datetime, str] | list[DataProblem]:
        """Check and store an upload; (sha256, upload time, label) or the problems."""
        label = file_name.replace("\\", "/").rsplit("/", 1)[-1][:120] or "upload"
        try:
            if self.store is None:  # the demo without a store: checked, used, not kept
                check(content, label)
                return sha256_hex(content), datetime.now().astimezone(), label
            sha, uploaded_at = self.store.store_upload(kind, content, label, check)
        except ServiceError as error:
            return error.problems or [DataProblem(error.message, file=label)]
        return sha, uploaded_at, label

    def use_uploaded_gait(self) -> list[DataProblem]:
        """Back to the last uploaded (or stored) gait file."""
        if self._last_upload is None:
            return [DataProblem("upload a gait file first")]
        patient, ref = self._last_upload
        try:
            self._change_patient(
                self.patient.replace(
                    gait=patient.gait,
                    gait_format=patient.gait_format,
                    gait_side=patient.gait_side,
                    gait_flexion_sign=patient.gait_flexion_sign,
                ),
                "gait",
            )
        except SettingRefused as refused:
            return [DataProblem(str(refused))]
        self._gait_ref = ref
        return []

    def use_default_gait(self) -> list[DataProblem]:
        """Back to the normative gait (at the current body weight)."""
        try:
            self._change_patient(self.patient.replace(gait=None, gait_format=None), "gait")
        except SettingRefused as refused:
            return [DataProblem(str(refused))]
        self._gait_ref = DefaultGait()
        return []

    # ------------------------------------------------------------------ output
    def profile_draft(self) -> ProfileData:
        """The stored profile with what this tab changed: settings, body weight, knee data and
        gait references (the data itself was stored when it was uploaded)."""
        with self._lock:
            profile = self.context.profile
            laxity = profile.laxity.model_copy(
                update={
                    knee: getattr(profile.laxity, knee).model_copy(
                        update={dof: self._laxity_refs[f"{knee}_{dof}"] for dof in ("ap", "ie")}
                    )
                    for knee in ("intact", "deficient")
                }
            )
            return profile.model_copy(
                update={
                    "body_weight_kg": self.patient.body_weight_kg,
                    "laxity": laxity,
                    "gait": self._gait_ref,
                    "settings": SettingsModel.model_validate(self.run.settings.to_dict()),
                }
            )

    def save(self) -> str:
        """Save the tab's changes as a new profile version; says exactly what changed."""
        if self.store is None or not self.context.stored:
            return "Saving needs a stored patient (this demo runs without a profile store)."
        draft = self.profile_draft()
        try:
            changes = self.store.save(draft)
        except ServiceError as error:
            self.record_error("save_failed", error.message)
            return f"**Not saved:** {error.message}"
        if not changes:
            return f"Nothing to save: **{self.patient_code}**'s profile already holds all this."
        self.context = dataclasses.replace(self.context, profile=draft)
        lines = [f"- {c['path']}: {_short(c['old'])} -> {_short(c['new'])}" for c in changes]
        return f"Saved to **{self.patient_code}** ({len(changes)} change(s)):\n" + "\n".join(lines)

    def report_inputs(
        self,
    ) -> tuple[dict[str, Array], list[dict[str, float | int | None]], dict[str, Any]]:
        """What the report is built from (plain arrays and dicts: they cross to a worker
        process, ``app.api.routes.dashboard``): history, recovery per cycle, summary."""
        return self.run.history(), self.recovery_table(), self.summary()

    def export_pdf(self, *, clinician: str = "") -> bytes:
        """The clinical report (:func:`app.dashboard.report.build_pdf`)."""
        return build_pdf(*self.report_inputs(), clinician=clinician)

    def export_report(self) -> bytes:
        """A zip: ``timeseries.csv`` (recent samples), ``motion.png``, ``forces.png``,
        ``recovery.png`` (``kneebrace.plots``, the dashboard's colours), ``summary.json``."""
        return build_report(*self.report_inputs())

    def summary(self) -> dict[str, Any]:
        state = self.state_dict()
        state["recovery_per_cycle"] = self.recovery_table()
        state["settings_changes"] = [dataclasses.asdict(c) for c in self.run.changes]
        routine, serious = safety_summary(self.fault_log())
        state["fault_log"] = serious
        state["routine_safety_events"] = routine
        verdicts = self.recovery_verdicts()
        state["assessment"] = [] if verdicts is None else [v.text for v in verdicts]
        return state


def _short(value: Any) -> str:
    text = json.dumps(value) if not isinstance(value, str) else value
    return text if len(text) <= 60 else text[:57] + "..."


def build_report(
    history: dict[str, Array],
    recovery: list[dict[str, float | int | None]],
    summary: dict[str, Any],
) -> bytes:
    """The report zip of :meth:`DashboardSession.export_report` from its inputs."""
    code = summary.get("patient_code", "")
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", compression=zipfile.ZIP_DEFLATED) as archive:
        archive.writestr("timeseries.csv", _timeseries_csv(history))
        archive.writestr("motion.png", _png(plot_motion(history, title=f"{code}: recent motion")))
        forces = plot_forces(
            history, title="PAM forces", medial="f_medial_n", lateral="f_lateral_n"
        )
        archive.writestr("forces.png", _png(forces))
        figure = plot_recovery_per_cycle(
            [int(r["cycle"] or 0) for r in recovery],
            [r["ap_recovery_pct"] for r in recovery],
            [r["ie_recovery_pct"] for r in recovery],
            title="recovery per gait cycle",
        )
        archive.writestr("recovery.png", _png(figure))
        archive.writestr("summary.json", json.dumps(summary, indent=2))
    return buffer.getvalue()


def _size_problem(file_name: str, content: bytes) -> list[DataProblem]:
    if len(content) > MAX_UPLOAD_BYTES:
        return [DataProblem(f"file larger than {MAX_UPLOAD_BYTES // 1000} kB", file=file_name)]
    return []


def _png(figure: Any) -> bytes:
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=90, bbox_inches="tight")
    return buffer.getvalue()


def _timeseries_csv(history: dict[str, np.ndarray]) -> str:
    names = list(history)
    out = io.StringIO()
    out.write(",".join(names) + "\n")
    if history[names[0]].size:
        table = np.column_stack([history[n].astype(float) for n in names])
        np.savetxt(out, table, delimiter=",", fmt="%.6g")
    return out.getvalue()


__all__ = [
    "DISPLAY_SETTINGS",
    "NORMATIVE_GAIT_NAME",
    "NUMBER_SETTINGS",
    "DashboardSession",
    "PatientContext",
    "SessionRefused",
    "SessionStore",
    "SettingRefused",
]
