"""The viser scene and GUI of one browser tab, wired to its :class:`DashboardSession`.

Everything is built on the client's own handles (``client.scene``, ``client.gui``), so one tab
never sees another tab's patient. Handlers only call session methods; values written back to the
controls are the clamped values the server applied.

Scene frame (viser units are metres): the ``body`` frame of :mod:`kneebrace.geometry`, origin at
the joint centre, +x anterior, +y towards the subject's left, +z proximal. The tibia pose and the
PAM lines come from the session's :class:`~kneebrace.geometry.BraceGeometry` (the one the plant
uses), mirrored for a left knee by the geometry itself.
"""

from __future__ import annotations

import functools
import html
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import trimesh
import viser
import viser.transforms as vtf
import viser.uplot as uplot

from app.dashboard.loop import Pace
from app.dashboard.scene import shank_cuff, thigh_cuff
from app.dashboard.session import (
    NUMBER_SETTINGS,
    PLOT_WINDOWS,
    DashboardSession,
    SettingRefused,
)
from app.dashboard.suggest import SuggestPanel, TabTuning
from kneebrace.assessment import RecoveryVerdict
from kneebrace.errors import DataProblem
from kneebrace.gait import NORMATIVE_GAIT_NAME
from kneebrace.live import LiveRun
from kneebrace.plots import COLOURS
from kneebrace.settings import CONTROLLER_LABELS, SwitchSpec, switch_specs


def _mesh_dir() -> Path:
    """``assets/meshes`` of the checkout, else of the working directory (an installed package,
    e.g. the Docker image, runs from the repository root)."""
    for root in (Path(__file__).resolve().parents[2], Path.cwd()):
        if (root / "assets" / "meshes" / "tibia.stl").is_file():
            return root / "assets" / "meshes"
    raise FileNotFoundError("assets/meshes not found; run scripts/build_meshes.py")


MESH_DIR = _mesh_dir()
MM = 1e-3  # scene units per mm
#: x axes are seconds or cycle numbers, not dates.
NUMERIC_X: dict[str, uplot.Scale] = {"x": uplot.Scale(time=False)}
#: Plots are refreshed every n-th push (scene every push).
PLOT_EVERY = 3
#: The plot panel: width (px) left of the 3D view, plot width/height, the default window.
PLOT_PANEL_WIDTH_PX = 460
PLOT_ASPECT = 3.0
PLOT_WINDOW_DEFAULT = "last 2 steps"
#: Where the sign-out form posts (``app.api.routes.auth``).
SIGN_OUT_PATH = "/api/auth/sign-out"
#: Colours of the recovery bands in the status (``kneebrace.assessment``).
BAND_COLOURS = {
    "close": "#1b7f1b",
    "partial": "#1f5fa8",
    "slight": "#8a6d00",
    "none": "#8a6d00",
    "worse": "#c00000",
    "unknown": "#555555",
}


@functools.lru_cache(maxsize=8)
def load_mesh(
    name: str, *, mirrored: bool = False
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.uint32]]:
    """Vertices (m) and faces of ``assets/meshes/<name>.stl`` (built by scripts/build_meshes.py);
    ``mirrored`` in y (a left knee's lateral part), with the faces turned to keep them
    outward."""
    mesh = trimesh.load(MESH_DIR / f"{name}.stl", file_type="stl", force="mesh")
    assert isinstance(mesh, trimesh.Trimesh)
    vertices = np.asarray(mesh.vertices) * MM
    faces = np.asarray(mesh.faces, np.uint32)
    if mirrored:
        vertices = vertices * np.array([1.0, -1.0, 1.0])
        faces = faces[:, ::-1].copy()
    return vertices.astype(np.float32), faces


#: Steps of the PAM colour scale: a colour changes (one message) when the force crosses a step
#: (f_max / 32, 2.5 N at 80 N), not at every push.
COLOUR_STEPS = 32


def force_colour(force_n: float, f_max_n: float) -> tuple[int, int, int]:
    """Blue (0 N) to red (f_max), in :data:`COLOUR_STEPS` steps."""
    w = round(float(np.clip(force_n / max(f_max_n, 1e-9), 0.0, 1.0)) * COLOUR_STEPS) / COLOUR_STEPS
    return (int(40 + 215 * w), int(90 * (1 - w) + 40), int(230 * (1 - w) + 25))


def pose_for_scene(
    engine: LiveRun, flexion_deg: float, ap_mm: float, ie_deg: float, magnification: float
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """(wxyz, position in m) of the tibia from the brace geometry's own pose (flexion about the
    medio-lateral axis, AP along the flexed tibia, IE about its long axis), AP and IE magnified."""
    rotation, origin_mm = engine.tibia_pose(
        flexion_deg, ap_mm * magnification, ie_deg * magnification
    )
    wxyz = vtf.SO3.from_matrix(np.asarray(rotation)).wxyz
    return np.asarray(wxyz, np.float64), np.asarray(origin_mm, np.float64) * MM


def priority_notice(priority_r: float) -> str:
    """What a priority below 1 trades, said before its effect shows."""
    if priority_r >= 1.0:
        return ""
    return (
        f"**Priority {priority_r:.2f}:** the brace now shares its force between the forward "
        "shift and the rotation. On some knees this makes the forward shift **worse than "
        "without a brace** (with the demo patient at 0.5); the status above says so within a "
        "step or two."
    )


def status_html(
    state: dict[str, Any], verdicts: tuple[RecoveryVerdict, RecoveryVerdict] | None
) -> str:
    """The status block: patient, time, step, recovery in words (coloured), muscle forces."""
    paused = " &middot; <b>paused</b>" if state.get("paused") else ""
    head = (
        f"<b>{html.escape(str(state['patient_code']))}</b> &middot; "
        f"{state['time_s']:.1f} s &middot; step {state['cycle']}{paused}"
    )
    if verdicts is None:
        body = "<div>Recovery: shown after the first step (gait cycle).</div>"
    else:
        rows = []
        for v in verdicts:
            colour = BAND_COLOURS[v.band]
            weight = "bold" if v.worse_than_no_brace else "normal"
            flag = "&#9888; " if v.worse_than_no_brace else ""
            rows.append(
                f'<div style="color:{colour};font-weight:{weight};margin:2px 0">'
                f"{flag}{html.escape(v.text)}</div>"
            )
        body = "".join(rows)
    forces = state.get("forces") or {"f_medial_n": 0.0, "f_lateral_n": 0.0}
    extrapolation = extrapolation_html(state.get("extrapolation"))
    fault = state.get("fault")
    fault_line = (
        f'<div style="color:#c00000;font-weight:bold">SAFETY FAULT: '
        f"{html.escape(str(fault['kind']))}; the muscles were released to 0 N.</div>"
        if fault
        else ""
    )
    return (
        f'<div style="font-size:0.9em;line-height:1.35">{head}'
        '<div style="font-size:0.85em;color:#555">Recovery: 100 % = moves like the healthy '
        "knee, 0 % = as without the brace, below 0 = worse than without the brace.</div>"
        f"{body}<div>Muscle pull: medial {forces['f_medial_n']:.0f} N, lateral "
        f"{forces['f_lateral_n']:.0f} N</div>{extrapolation}{fault_line}</div>"
    )


def extrapolation_html(extrapolation: dict[str, Any] | None) -> str:
    """The extrapolation notice of the last step (``DashboardSession.extrapolation``), or ""."""
    notice = (extrapolation or {}).get("last_step", {}).get("notice", "")
    if not notice:
        return ""
    return (
        '<div class="kb-extrapolation" style="color:#8a6d00;margin:2px 0">Knee model, last '
        f"step: {html.escape(notice)}.</div>"
    )


def problems_markdown(problems: list[DataProblem]) -> str:
    lines = [f"- {p}" for p in problems[:12]]
    if len(problems) > 12:
        lines.append(f"- ... and {len(problems) - 12} more")
    return "**Upload refused, nothing changed:**\n" + "\n".join(lines)


def show_refusal(
    client: viser.ClientHandle,
    refused: Exception,
    patients: list[str],
    current: str,
    on_patient: Callable[[str], None],
) -> None:
    """A tab whose patient cannot run: the reason, every problem, and the patient list."""
    client.gui.configure_theme(show_share_button=False, control_width="large", show_logo=False)
    problems = list(getattr(refused, "problems", []))
    lines = [f"- {p}" for p in problems[:12]]
    client.gui.add_markdown(
        f"**Cannot run this patient.** {refused}\n\n"
        + "\n".join(lines)
        + "\n\nNothing is running. Correct the profile (REST API or a new upload), or choose "
        "another patient."
    )
    dropdown = client.gui.add_dropdown("patient", patients, initial_value=current)
    dropdown.on_update(lambda _: on_patient(str(dropdown.value)))


class DashboardView:
    """Scene + GUI of one tab. ``render()`` is called by the loop after every batch."""

    def __init__(
        self,
        client: viser.ClientHandle,
        session: DashboardSession,
        *,
        on_save: Callable[[DashboardSession], str] | None = None,
        patients: list[str] | None = None,
        on_patient: Callable[[str], None] | None = None,
        signed_in_as: str | None = None,
        tuning: TabTuning | None = None,
    ) -> None:
        self.client = client
        self.tuning = tuning
        self.session = session
        self.on_save = on_save
        self.signed_in_as = signed_in_as
        self._pushes = 0
        self._worse: tuple[str, ...] = ()
        self._pam_colours: dict[str, tuple[int, int, int]] = {}
        self.pace = Pace()
        client.gui.configure_theme(show_share_button=False, control_width="large", show_logo=False)
        client.gui.main_panel.dock_right()  # the 3D view between the plots and the controls
        self._build_scene()
        self._build_gui(patients or [session.patient_code], on_patient)

    # ------------------------------------------------------------------- scene
    def _build_scene(self) -> None:
        scene = self.client.scene
        s = self.session
        scene.set_up_direction("+z")
        # No shadow maps: in software WebGL every shadow-casting light renders the scene again.
        scene.configure_default_lights(enabled=True, cast_shadow=False)
        # No image-based lighting: in software WebGL the environment map's per-pixel lookups
        # halved the running frame rate (docs/dashboard.md, "Rendering cost"). A hemisphere
        # light (sky above, warm ground below) gives the ambient light it gave, and a key light
        # from the camera's side the relief; the default directional lights stay.
        scene.configure_environment_map(hdri=None)
        scene.add_light_hemisphere(
            "/lights/ambient", sky_color=(255, 255, 255), ground_color=(120, 105, 90), intensity=1.6
        )
        scene.add_light_directional("/lights/key", intensity=1.5, position=(0.6, -0.5, 0.4))
        self.client.camera.position = (0.33, -0.27, 0.06)
        self.client.camera.look_at = (0.0, 0.0, -0.03)
        left = s.patient.knee_side == "left"
        bone = (225, 215, 190)
        for name in ("femur", "patella"):
            vertices, faces = load_mesh(name)
            scene.add_mesh_simple(f"/knee/{name}", vertices, faces, color=bone)
        self.tibia = scene.add_frame("/knee/tibia", show_axes=False)
        tibia_v, tibia_f = load_mesh("tibia")
        fibula_v, fibula_f = load_mesh("fibula", mirrored=left)
        scene.add_mesh_simple("/knee/tibia/bone", tibia_v, tibia_f, color=bone)
        scene.add_mesh_simple("/knee/tibia/fibula", fibula_v, fibula_f, color=bone)
        geometry = s.run.geometry
        cuff = (60, 80, 110)
        for path, (cuff_v, cuff_f) in (
            ("/knee/thigh_cuff", thigh_cuff(geometry)),
            ("/knee/tibia/cuff", shank_cuff(geometry)),
        ):
            scene.add_mesh_simple(
                path, (cuff_v * MM).astype(np.float32), cuff_f, color=cuff, opacity=0.45
            )
        self.ghost = scene.add_frame("/knee/ghost", show_axes=False)
        scene.add_mesh_simple(
            "/knee/ghost/bone", tibia_v, tibia_f, color=(120, 220, 120), opacity=0.3
        )
        self.pams = {
            side: scene.add_line_segments(
                f"/knee/pam_{side}", np.zeros((1, 2, 3), np.float32), (40, 90, 230), thickness=0.008
            )
            for side in ("medial", "lateral")
        }
        # Directions for people: medial/lateral from the geometry's own mirroring.
        medial, lateral = s.run.pam_endpoints_mm(0.0, 0.0, 0.0)
        for text, point in (
            ("medial", (0.0, float(np.sign(medial[0, 1])) * 0.1, 0.03)),
            ("lateral", (0.0, float(np.sign(lateral[0, 1])) * 0.1, 0.03)),
            ("anterior (front)", (0.12, 0.0, 0.0)),
        ):
            scene.add_label(
                f"/labels/{text.split()[0]}", text, position=point, anchor="center-center"
            )

    # --------------------------------------------------------------------- gui
    def _build_gui(self, patients: list[str], on_patient: Callable[[str], None] | None) -> None:
        gui = self.client.gui
        s = self.session
        settings = s.settings_dict()
        self.sliders: dict[str, Any] = {}
        self.status = gui.add_html(self._status_html(None))
        self.notice = gui.add_markdown("")
        self.legend = gui.add_html(self._legend_html())
        with gui.add_folder("Brace"):
            self._add_slider("priority_r", settings["priority_r"])
            self._add_slider("learning_speed", settings["learning_speed"])
            gui.add_button(
                "Start learning again",
                hint="Forget what the brace has learned for this patient; it learns again from "
                "the next step (time and settings continue).",
            ).on_click(lambda _: s.reset_learning())
        with gui.add_folder("Run"):
            self.pause_button = gui.add_button("Pause")
            self.pause_button.on_click(lambda _: self._toggle_pause())
            gui.add_button(
                "Reset simulation",
                hint="Start again from time 0 with nothing learned.",
            ).on_click(lambda _: self._reset())
            for name in ("speed", "magnification"):
                self._add_slider(name, settings[name])
        with gui.add_folder("Patient"):
            self.patient_dropdown = gui.add_dropdown(
                "Patient", patients, initial_value=s.patient_code
            )
            if on_patient is not None:
                self.patient_dropdown.on_update(
                    lambda _: on_patient(str(self.patient_dropdown.value))
                )
            self._add_slider("body_weight_kg", settings["body_weight_kg"])
            self.sources_text = gui.add_markdown(self._sources_markdown())
            self.gait = gui.add_dropdown(
                "Walking pattern",
                (NORMATIVE_GAIT_NAME, "uploaded"),
                initial_value=NORMATIVE_GAIT_NAME if s.gait == NORMATIVE_GAIT_NAME else "uploaded",
                hint="The gait the knee is loaded with: the built-in normal level walking or "
                "the last uploaded gait file.",
            )
            self.gait.on_update(lambda _: self._choose_gait())
            with gui.add_folder("Upload patient data", expand_by_default=False):
                laxity = gui.add_upload_button(
                    "Upload injured-knee laxity CSV",
                    mime_type="text/csv",
                    hint="The injured knee's measured looseness (shift or rotation under load).",
                )
                laxity.on_upload(lambda _: self._upload(s.upload_laxity, laxity.value))
                self.gait_side = gui.add_dropdown(
                    "Knee in the motion file",
                    ("patient's knee", "right", "left"),
                    initial_value="patient's knee",
                )
                self.gait_sign = gui.add_dropdown(
                    "Flexion sign in the file",
                    ("auto", "negative", "positive"),
                    initial_value="auto",
                    hint="Whether the file's knee angle is negative in flexion (OpenSim), "
                    "positive, or detected.",
                )
                gait_upload = gui.add_upload_button(
                    "Upload gait (CSV, OpenSim .mot/.sto, C3D)",
                    mime_type=".csv,.mot,.sto,.c3d,text/csv",
                )
                gait_upload.on_upload(lambda _: self._upload(self._gait_upload, gait_upload.value))
            self.upload_status = gui.add_markdown("")
        with gui.add_folder("Safety"):
            self.fault_text = gui.add_markdown("")
            gui.add_button(
                "Reset fault",
                hint="Clear a latched safety fault (only once the sensor data are valid again).",
            ).on_click(lambda _: self._reset_fault())
        if self.tuning is not None:
            self.suggest_panel = SuggestPanel(gui, s, self.tuning, self.sliders)
        with gui.add_folder("Report"):
            gui.add_button(
                "Save to profile",
                hint="Keep these settings and uploads in the patient's profile (a new version).",
            ).on_click(lambda _: self._save())
            gui.add_button(
                "Clinical report (PDF)",
                hint="One page with patient, date, settings history and recovery, plus plots.",
            ).on_click(lambda _: self._export_pdf())
            gui.add_button(
                "Raw data (zip)",
                hint="The samples (CSV), plots (PNG) and the run summary (JSON) for researchers.",
            ).on_click(lambda _: self._export())
            self.output_status = gui.add_markdown("")
        with gui.add_folder("Advanced (engineering)", expand_by_default=False):
            self._add_controller_choice(str(settings["controller"]))
            for name, spec in NUMBER_SETTINGS.items():
                if spec.advanced:
                    self._add_slider(name, settings[name])
            self.switches = {
                name: self._add_switch(name, spec, bool(settings[name]))
                for name, spec in switch_specs().items()
            }
        if self.signed_in_as is not None:
            gui.add_html(
                f'<div style="font-size:0.85em;padding:4px 0">Signed in as '
                f"<b>{html.escape(self.signed_in_as)}</b>"
                f'<form method="post" action="{SIGN_OUT_PATH}" style="display:inline;'
                'margin-left:1em"><button type="submit" id="sign-out">Sign out</button>'
                "</form></div>"
            )
        self._build_plots()
        self._render_faults()

    def _build_plots(self) -> None:
        """The plot panel, docked left of the 3D view: motion and recovery (visible without
        scrolling at 1366x768), then the muscle forces."""
        gui = self.client.gui
        self.plot_panel = gui.add_panel()
        self.plot_window = PLOT_WINDOW_DEFAULT
        legend = uplot.Legend(show=True, live=False)  # labels, no "--" values until hover

        def axes(x: str, y: str) -> tuple[uplot.Axis, uplot.Axis]:
            # y: room for the tick values and the label, a tick every ~20 px of height
            return (
                uplot.Axis(label=x, labelSize=16, size=34),
                uplot.Axis(label=y, labelSize=16, size=44, space=18),
            )

        def plot(data_size: int, series: tuple[uplot.Series, ...], title: str, y: str) -> Any:
            x = "step (gait cycle)" if series[0].get("label") == "step" else "time [s]"
            return gui.add_uplot(
                (np.zeros(2),) * data_size,
                series,
                title=title,
                axes=axes(x, y),
                legend=legend,
                aspect=PLOT_ASPECT,
                scales=NUMERIC_X,
            )

        # The healthy knee (the target) is drawn last, thick and dashed: visible where the
        # braced knee reaches it.
        knees = (
            uplot.Series(label="time [s]"),
            uplot.Series(label="injured, no brace", stroke=COLOURS["deficient"], width=1.5),
            uplot.Series(label="with brace", stroke=COLOURS["braced"], width=2),
            uplot.Series(label="healthy (target)", stroke=COLOURS["intact"], width=3, dash=(8, 4)),
        )
        self.plots: dict[str, Any] = {}
        with self.plot_panel.add_tab("Plots"):
            window = gui.add_dropdown(
                "History shown",
                tuple(PLOT_WINDOWS),
                initial_value=PLOT_WINDOW_DEFAULT,
                hint="How much of the session the plots show (motion: at most the last 30 s).",
            )

            @window.on_update
            def _(_: Any) -> None:
                if window.value in PLOT_WINDOWS:
                    self.plot_window = str(window.value)
                    self._render_plots()

            self.plots["ap"] = plot(
                4, knees, "Forward shift of the shin bone (AP, anterior +)", "shift [mm]"
            )
            self.plots["ie"] = plot(
                4, knees, "Rotation of the shin bone (IE, internal +)", "rotation [deg]"
            )
            self.plots["recovery"] = plot(
                5,
                (
                    uplot.Series(label="step"),
                    uplot.Series(label="forward shift", stroke=COLOURS["ap"], width=2),
                    uplot.Series(label="rotation", stroke=COLOURS["ie"], width=2),
                    uplot.Series(
                        label="0 % = no brace",
                        stroke=COLOURS["deficient"],
                        width=1,
                        dash=(4, 4),
                        points={"show": False},
                    ),
                    uplot.Series(
                        label="100 % = healthy",
                        stroke=COLOURS["intact"],
                        width=1,
                        dash=(4, 4),
                        points={"show": False},
                    ),
                ),
                "Recovery per step",
                "recovery [%]",
            )
            # Below the fold at 1366x768 (scroll the panel); a second tab would hide it, and
            # viser's uPlot in a tab opened later shows the data it was created with.
            self.plots["pam"] = plot(
                3,
                (
                    uplot.Series(label="time [s]"),
                    uplot.Series(label="medial muscle", stroke=COLOURS["medial"], width=2),
                    uplot.Series(label="lateral muscle", stroke=COLOURS["lateral"], width=2),
                ),
                "Artificial muscle forces",
                "force [N]",
            )
        self.plot_panel.dock_left()
        self.plot_panel.set_width(PLOT_PANEL_WIDTH_PX)

    def _add_switch(self, name: str, spec: SwitchSpec, value: bool) -> Any:
        handle = self.client.gui.add_checkbox(spec.label, value, hint=spec.hint)

        @handle.on_update
        def _(_: Any) -> None:
            try:
                self.session.set_value(name, bool(handle.value))
            except SettingRefused as refused:
                self.notice.content = f"**Not applied:** {refused}"
                handle.value = bool(self.session.settings_dict()[name])  # type: ignore[misc]

        return handle

    def _add_controller_choice(self, kind: str) -> None:
        """The "Control method" dropdown (labels from ``kneebrace.settings``)."""
        kinds = {label: k for k, label in CONTROLLER_LABELS.items()}
        handle = self.client.gui.add_dropdown(
            "Control method",
            tuple(kinds),
            initial_value=CONTROLLER_LABELS[kind],
            hint="How the brace works out its pull. Changing it starts learning again.",
        )
        self.controller_choice = handle

        @handle.on_update
        def _(_: Any) -> None:
            chosen = kinds[str(handle.value)]
            if chosen == self.session.settings_dict()["controller"]:
                return
            try:
                self.session.set_controller(chosen)
            except SettingRefused as refused:
                self.notice.content = f"**Not applied:** {refused}"
                handle.value = CONTROLLER_LABELS[self.session.settings_dict()["controller"]]  # type: ignore[misc]

    def _add_slider(self, name: str, value: float | bool) -> None:
        spec = NUMBER_SETTINGS[name]
        label = f"{spec.label} [{spec.unit}]" if spec.unit else spec.label
        handle = self.client.gui.add_slider(
            label, spec.low, spec.high, spec.step, float(value), hint=spec.clinical_hint
        )
        self.sliders[name] = handle

        @handle.on_update
        def _(_: Any) -> None:
            if handle.value == self.session.settings_dict()[name]:
                return  # the applied value written back (after a refusal): nothing to do
            try:
                applied = self.session.set_value(name, handle.value)
            except SettingRefused as refused:
                self.notice.content = f"**Not applied:** {refused}"
                applied = self.session.settings_dict()[name]
            except ValueError:
                applied = self.session.settings_dict()[name]
            else:
                if self.notice.content.startswith("**Not applied:**"):
                    self.notice.content = ""
                if name == "priority_r":
                    self.notice.content = priority_notice(float(applied))
                if name == "magnification":
                    self.legend.content = self._legend_html()
            if applied != handle.value:
                handle.value = applied  # type: ignore[misc]
            self.sources_text.content = self._sources_markdown()

    # ---------------------------------------------------------------- handlers
    def _reset(self) -> None:
        if self.session.reset():
            self.notice.content = ""
        else:
            self.notice.content = "**Reset refused:** clear the safety fault first (Reset fault)."

    def _reset_fault(self) -> None:
        if self.session.reset_fault():
            self.notice.content = "Safety supervisor: no fault latched (cleared)."
        else:
            self.notice.content = (
                "**Fault not cleared:** the supervisor clears it only once the sensor data and "
                "commands of the last sample are valid again."
            )
        self._render_faults()

    def _toggle_pause(self) -> None:
        if self.session.paused:
            self.session.resume()
            self.pause_button.label = "Pause"
        else:
            self.session.pause()
            self.pause_button.label = "Resume"

    def _gait_upload(self, file_name: str, content: bytes) -> list[DataProblem]:
        side = None if self.gait_side.value == "patient's knee" else str(self.gait_side.value)
        problems = self.session.upload_gait(
            file_name,
            content,
            side=side,  # type: ignore[arg-type]
            flexion_sign=str(self.gait_sign.value),  # type: ignore[arg-type]
        )
        if not problems:
            self.gait.value = "uploaded"  # type: ignore[misc]
        return problems

    def _upload(self, handler: Callable[[str, bytes], list[DataProblem]], file: Any) -> None:
        problems = handler(str(file.name), bytes(file.content))
        if problems:
            self.upload_status.content = problems_markdown(problems)
        else:
            self.upload_status.content = (
                f"Using **{file.name}** (stored; **Save to profile** keeps it in the profile)."
            )
        self.sources_text.content = self._sources_markdown()

    def _choose_gait(self) -> None:
        want_normative = self.gait.value == NORMATIVE_GAIT_NAME
        if want_normative == (self.session.gait == NORMATIVE_GAIT_NAME):
            return  # already running it (or the upload that set this value is)
        problems = (
            self.session.use_default_gait() if want_normative else self.session.use_uploaded_gait()
        )
        if problems:
            self.upload_status.content = problems_markdown(problems)
            self.gait.value = self.session.gait if want_normative else NORMATIVE_GAIT_NAME  # type: ignore[misc]
        self.sources_text.content = self._sources_markdown()

    def _sources_markdown(self) -> str:
        names = {
            "intact_ap": "healthy knee AP",
            "intact_ie": "healthy knee IE",
            "deficient_ap": "injured knee AP",
            "deficient_ie": "injured knee IE",
            "gait": "gait",
        }
        sources = self.session.sources()
        return "**Running on:**  \n" + "  \n".join(
            f"{label}: {sources[key]['shown_as']}" for key, label in names.items()
        )

    def _save(self) -> None:
        if self.on_save is None:
            self.output_status.content = "No profile store configured."
            return
        self.output_status.content = self.on_save(self.session)

    def _export_pdf(self) -> None:
        data = self.session.export_pdf(clinician=self.signed_in_as or "")
        self.client.send_file_download(
            f"kneebrace_report_{self.session.patient_code}.pdf", data, save_immediately=True
        )
        self.output_status.content = f"Clinical report exported ({len(data) // 1000} kB PDF)."

    def _export(self) -> None:
        data = self.session.export_report()
        self.client.send_file_download(
            f"kneebrace_report_{self.session.patient_code}.zip", data, save_immediately=True
        )
        self.output_status.content = f"Raw data exported ({len(data) // 1000} kB zip)."

    # ------------------------------------------------------------------ render
    def render(self) -> None:
        s = self.session
        drawing = s.run.drawing(magnification=s.magnification)
        if drawing is None:
            return
        # Both tibiae in one quaternion conversion; PAMs from the geometry the physics uses, at
        # the drawn (magnified) braced pose.
        wxyz = vtf.SO3.from_matrix(drawing.rotation).wxyz
        position = drawing.origin_mm * MM
        f_max = s.run.settings.f_max_n
        self._pushes += 1
        self.pace.mark(s.run.time_s, speed=s.speed, paused=s.paused)
        # One atomic block per push: viser wakes its event loop once for all of it (each wake-up
        # from this thread is a syscall and a GIL hand-over, the largest cost of a push).
        with self.client.atomic():
            self.tibia.wxyz, self.tibia.position = wxyz[0], position[0]
            self.ghost.wxyz, self.ghost.position = wxyz[1], position[1]
            for side, ends, force in (
                ("medial", drawing.medial_mm, drawing.forces_n[0]),
                ("lateral", drawing.lateral_mm, drawing.forces_n[1]),
            ):
                self.pams[side].points = (ends[None] * MM).astype(np.float32)
                colour = force_colour(force, f_max)
                if self._pam_colours.get(side) != colour:  # one message fewer when unchanged
                    self._pam_colours[side] = colour
                    self.pams[side].colors = np.array([colour] * 2, np.uint8)[None]
            if self._pushes % PLOT_EVERY == 0:
                self._render_plots()

    def _render_plots(self) -> None:
        s = self.session
        data = s.plot_data(PLOT_WINDOWS[self.plot_window])
        for key, handle in self.plots.items():
            arrays = data[key]
            if arrays[0].size >= 2:
                # float32 values halve the bytes per update (the plots show ~0.01 mm detail);
                # the x axis stays float64 so hours of simulated time keep 1 ms resolution.
                x, *ys = arrays
                handle.data = (x, *[np.asarray(y, np.float32) for y in ys])
        state = s.state_dict()
        if self._pushes % (10 * PLOT_EVERY) == 0 or state["fault"] is not None:
            self._render_faults()
        text = self._status_html(state)
        if text != self.status.content:
            self.status.content = text

    def _status_html(self, state: dict[str, Any] | None) -> str:
        if state is None:
            return "<div>starting ...</div>"
        verdicts = self.session.recovery_verdicts()
        self._warn_on_worse(verdicts)
        colour = "#c00000" if self.pace.overloaded() else "#555555"
        pace = (
            f'<div style="color:{colour};font-size:0.85em">'
            f"{html.escape(self.pace.status_line())}</div>"
        )
        return status_html(state, verdicts) + pace

    def _warn_on_worse(self, verdicts: tuple[RecoveryVerdict, RecoveryVerdict] | None) -> None:
        """A notification when a degree of freedom becomes worse than without the brace."""
        worse = tuple(v.dof for v in verdicts or () if v.worse_than_no_brace)
        if worse and worse != self._worse:
            text = " ".join(v.text for v in verdicts or () if v.worse_than_no_brace)
            self.client.add_notification(
                "Worse than without the brace", text, color="red", auto_close_seconds=12.0
            )
        self._worse = worse

    def _legend_html(self) -> str:
        """Legend of the 3D view: the ghost, the muscle colour scale, the magnification."""
        f_max = self.session.run.settings.f_max_n
        lo, hi = force_colour(0.0, f_max), force_colour(f_max, f_max)
        mid = force_colour(f_max / 2, f_max)
        gradient = ", ".join(f"rgb{c}" for c in (lo, mid, hi))
        ghost = "rgb(120,220,120)"
        return (
            '<div style="font-size:0.8em;line-height:1.4">'
            f"<b>3D view:</b> motion shown <b>&times;{self.session.magnification:g}</b> "
            "(the plots show true values)<br>"
            f'<span style="display:inline-block;width:12px;height:12px;background:{ghost};'
            'opacity:0.6;vertical-align:middle"></span> healthy knee (target), transparent<br>'
            "muscle pull: 0 N "
            f'<span style="display:inline-block;width:90px;height:10px;vertical-align:middle;'
            f'background:linear-gradient(90deg, {gradient})"></span> {f_max:.0f} N</div>'
        )

    def _render_faults(self) -> None:
        s = self.session
        fault = s.run.loop.supervisor.fault
        head = (
            f"**Fault latched:** {fault.kind} at t = {fault.time_s:.3f} s ({fault.detail})"
            if fault is not None
            else "No fault latched."
        )
        events = [
            e
            for e in s.fault_log()
            if e["severity"] in ("fault", "error")
            or e["kind"] in ("reset", "reset_refused", "settings_rejected")
        ][-6:]
        lines = [f"- {e['time_s']:.2f} s {e['kind']}: {e['detail']}" for e in events]
        text = head + ("\n" + "\n".join(lines) if lines else "")
        if text != self.fault_text.content:
            self.fault_text.content = text
