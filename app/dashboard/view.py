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
from app.dashboard.session import NUMBER_SETTINGS, DashboardSession, SettingRefused
from kneebrace.errors import DataProblem
from kneebrace.gait import NORMATIVE_GAIT_NAME
from kneebrace.live import LiveRun
from kneebrace.plots import COLOURS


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


@functools.lru_cache(maxsize=4)
def load_mesh(name: str) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.uint32]]:
    """Vertices (m) and faces of ``assets/meshes/<name>.stl`` (built by scripts/build_meshes.py)."""
    mesh = trimesh.load(MESH_DIR / f"{name}.stl", file_type="stl", force="mesh")
    assert isinstance(mesh, trimesh.Trimesh)
    return (np.asarray(mesh.vertices) * MM).astype(np.float32), np.asarray(mesh.faces, np.uint32)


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
    ) -> None:
        self.client = client
        self.session = session
        self.on_save = on_save
        self._pushes = 0
        self._pam_colours: dict[str, tuple[int, int, int]] = {}
        self.pace = Pace()
        client.gui.configure_theme(show_share_button=False, control_width="large", show_logo=False)
        self._build_scene()
        self._build_gui(patients or [session.patient_code], on_patient)

    # ------------------------------------------------------------------- scene
    def _build_scene(self) -> None:
        scene = self.client.scene
        scene.set_up_direction("+z")
        self.client.camera.position = (0.45, -0.45, 0.12)
        self.client.camera.look_at = (0.0, 0.0, -0.05)
        femur_v, femur_f = load_mesh("femur")
        tibia_v, tibia_f = load_mesh("tibia")
        scene.add_mesh_simple("/knee/femur", femur_v, femur_f, color=(225, 215, 190))
        self.tibia = scene.add_frame("/knee/tibia", show_axes=False)
        scene.add_mesh_simple("/knee/tibia/bone", tibia_v, tibia_f, color=(225, 215, 190))
        medial, _ = self.session.run.pam_endpoints_mm(0.0, 0.0, 0.0)
        thigh_z, shank_z = float(medial[0, 2]) * MM, float(medial[1, 2]) * MM
        scene.add_box(
            "/knee/tibia/cuff",
            color=(70, 70, 80),
            dimensions=(0.11, 0.11, 0.04),
            position=(0.0, 0.0, shank_z),
            opacity=0.5,
        )
        scene.add_box(
            "/knee/thigh_cuff",
            color=(70, 70, 80),
            dimensions=(0.12, 0.12, 0.04),
            position=(0.0, 0.0, thigh_z + 0.03),
            opacity=0.5,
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

    # --------------------------------------------------------------------- gui
    def _build_gui(self, patients: list[str], on_patient: Callable[[str], None] | None) -> None:
        gui = self.client.gui
        s = self.session
        settings = s.settings_dict()
        self.status = gui.add_markdown("starting ...")
        self.notice = gui.add_markdown("")
        self.sliders: dict[str, Any] = {}
        with gui.add_folder("Run"):
            self.pause_button = gui.add_button("Pause")
            self.pause_button.on_click(lambda _: self._toggle_pause())
            gui.add_button("Reset simulation").on_click(lambda _: self._reset())
            for name in ("speed", "magnification"):
                self._add_slider(name, settings[name])
        with gui.add_folder("Controller"):
            for name in (
                "priority_r",
                "gamma_ap_n_per_mm",
                "gamma_ie_n_per_deg",
                "slew_rate_n_per_s",
                "f_max_n",
            ):
                self._add_slider(name, settings[name])
            self.switches = {
                name: self._add_switch(name, label, bool(settings[name]))
                for name, label in (
                    ("inverse_plant", "inverse plant"),
                    ("anti_windup", "bound learning to PAM range"),
                )
            }
            gui.add_button("Reset learning").on_click(lambda _: s.reset_learning())
        with gui.add_folder("Safety"):
            self.fault_text = gui.add_markdown("")
            gui.add_button("Reset fault").on_click(lambda _: self._reset_fault())
        with gui.add_folder("Patient"):
            self.patient_dropdown = gui.add_dropdown(
                "patient", patients, initial_value=s.patient_code
            )
            if on_patient is not None:
                self.patient_dropdown.on_update(
                    lambda _: on_patient(str(self.patient_dropdown.value))
                )
            self._add_slider("body_weight_kg", settings["body_weight_kg"])
            self.sources_text = gui.add_markdown(self._sources_markdown())
            laxity = gui.add_upload_button("Upload injured-knee laxity CSV", mime_type="text/csv")
            laxity.on_upload(lambda _: self._upload(s.upload_laxity, laxity.value))
            self.gait = gui.add_dropdown(
                "gait",
                (NORMATIVE_GAIT_NAME, "uploaded"),
                initial_value=NORMATIVE_GAIT_NAME if s.gait == NORMATIVE_GAIT_NAME else "uploaded",
            )
            self.gait.on_update(lambda _: self._choose_gait())
            self.gait_side = gui.add_dropdown(
                "motion file knee",
                ("patient's knee", "right", "left"),
                initial_value="patient's knee",
            )
            self.gait_sign = gui.add_dropdown(
                "motion file flexion sign", ("auto", "negative", "positive"), initial_value="auto"
            )
            gait_upload = gui.add_upload_button(
                "Upload gait (CSV, OpenSim .mot/.sto, C3D)",
                mime_type=".csv,.mot,.sto,.c3d,text/csv",
            )
            gait_upload.on_upload(lambda _: self._upload(self._gait_upload, gait_upload.value))
            self.upload_status = gui.add_markdown("")
        with gui.add_folder("Plots"):
            series = (
                uplot.Series(label="t [s]"),
                uplot.Series(label="intact", stroke=COLOURS["intact"], width=2),
                uplot.Series(label="deficient", stroke=COLOURS["deficient"], width=2),
                uplot.Series(label="braced", stroke=COLOURS["braced"], width=2),
            )
            empty = (np.zeros(2), np.zeros(2), np.zeros(2), np.zeros(2))
            self.plots = {
                "ap": gui.add_uplot(
                    empty, series, title="AP motion [mm]", aspect=2.0, scales=NUMERIC_X
                ),
                "ie": gui.add_uplot(
                    empty, series, title="IE motion [deg]", aspect=2.0, scales=NUMERIC_X
                ),
                "pam": gui.add_uplot(
                    empty[:3],
                    (
                        uplot.Series(label="t [s]"),
                        uplot.Series(label="medial", stroke=COLOURS["medial"], width=2),
                        uplot.Series(label="lateral", stroke=COLOURS["lateral"], width=2),
                    ),
                    title="PAM forces [N]",
                    aspect=2.0,
                    scales=NUMERIC_X,
                ),
                "recovery": gui.add_uplot(
                    empty[:3],
                    (
                        uplot.Series(label="cycle"),
                        uplot.Series(label="AP %", stroke=COLOURS["ap"], width=2),
                        uplot.Series(label="IE %", stroke=COLOURS["ie"], width=2),
                    ),
                    title="Recovery per cycle [%] (Eq. 5.1)",
                    aspect=2.0,
                    scales=NUMERIC_X,
                ),
            }
        self._render_faults()
        with gui.add_folder("Output"):
            gui.add_button("Save to profile").on_click(lambda _: self._save())
            gui.add_button("Export report").on_click(lambda _: self._export())
            self.output_status = gui.add_markdown("")

    def _add_switch(self, name: str, label: str, value: bool) -> Any:
        handle = self.client.gui.add_checkbox(label, value)

        @handle.on_update
        def _(_: Any) -> None:
            try:
                self.session.set_value(name, bool(handle.value))
            except SettingRefused as refused:
                self.notice.content = f"**Not applied:** {refused}"
                handle.value = bool(self.session.settings_dict()[name])  # type: ignore[misc]

        return handle

    def _add_slider(self, name: str, value: float | bool) -> None:
        spec = NUMBER_SETTINGS[name]
        label = f"{spec.label} [{spec.unit}]" if spec.unit else spec.label
        handle = self.client.gui.add_slider(
            label, spec.low, spec.high, spec.step, float(value), hint=spec.doc
        )
        self.sliders[name] = handle

        @handle.on_update
        def _(_: Any) -> None:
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

    def _export(self) -> None:
        data = self.session.export_report()
        self.client.send_file_download(
            f"kneebrace_report_{self.session.patient_code}.zip", data, save_immediately=True
        )
        self.output_status.content = f"Report exported ({len(data) // 1000} kB)."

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
        data = s.plot_data()
        for key, handle in self.plots.items():
            arrays = data[key]
            if arrays[0].size >= 2:
                # float32 values halve the bytes per update (the plots show ~0.01 mm detail);
                # the x axis stays float64 so hours of simulated time keep 1 ms resolution.
                x, *ys = arrays
                handle.data = (x, *[np.asarray(y, np.float32) for y in ys])  # type: ignore[arg-type]
        state = s.state_dict()
        rec = state["latest_recovery"]
        rec_text = (
            f"AP {_fmt(rec['ap_recovery_pct'])} %, IE {_fmt(rec['ie_recovery_pct'])} %"
            if rec
            else "after the first cycle"
        )
        forces = state["forces"] or {"f_medial_n": 0.0, "f_lateral_n": 0.0}
        fault = state["fault"]
        fault_text = f"  \n**SAFETY FAULT** {fault['kind']}: PAMs ramped to 0 N" if fault else ""
        if self._pushes % (10 * PLOT_EVERY) == 0 or fault is not None:
            self._render_faults()
        self.status.content = (
            f"**{state['patient_code']}** · t = {state['time_s']:.1f} s · cycle {state['cycle']}"
            f"{' · paused' if state['paused'] else ''}  \n"
            f"recovery (Eq. 5.1): {rec_text}  \n"
            f"PAM medial {forces['f_medial_n']:.1f} N, lateral {forces['f_lateral_n']:.1f} N"
            f"{fault_text}  \n{self.pace.status_line()}"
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


def _fmt(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.1f}"
