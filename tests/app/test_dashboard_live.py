"""The dashboard of the real app (``create_app`` with storage, auth and the dashboard) driven
through its websocket like a browser tab: two clinics, several tabs, GUI messages sent by hand.

Each tab is a websocket client on ``/viser`` that sends what viser's browser client sends
(camera, ``GuiUpdateMessage`` with ``{"value": ...}``, file-transfer messages) and decodes every
frame viser sends back, so the tests see exactly the scene and GUI a browser would draw.
"""

from __future__ import annotations

import asyncio
import contextlib
import io
import json
import math
import re
import socket
import threading
import time
import uuid
from collections.abc import Awaitable, Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import msgspec
import numpy as np
import pytest
import viser
import websockets
import zstandard
from viser import _messages

from app.core.config import Settings
from app.core.headers import inline_script_hashes, script_hash
from app.dashboard.proxy import SOFTWARE_GL_SCRIPT
from app.security import Principal
from app.services import accounts
from tests.utils import assert_close

# Same group as the browser test: the heavy dashboard tests run one after another on one worker.
pytestmark = pytest.mark.xdist_group("dashboard-heavy")

PASSWORD = "correct horse battery staple"
BAD_LAXITY = b"""flexion_deg,ap_force_n,ap_displacement_mm
0,-100,-3
0,0,0
0,900,9
90,-100,8
90,zero,13
90,100,30
"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Live:
    base: str
    origin: str
    app: Any
    cookies: dict[str, dict[str, str]]
    principals: dict[str, Principal]

    @property
    def manager(self) -> Any:
        return self.app.state.dashboard_manager

    def rest(self, user: str) -> httpx.Client:
        return httpx.Client(base_url=self.base, cookies=self.cookies[user], timeout=10)

    def sessions(self, user: str) -> list[dict[str, Any]]:
        with self.rest(user) as client:
            response = client.get("/api/dashboard/sessions")
        assert response.status_code == 200, response.text
        return list(response.json())

    def session(self, user: str, session_id: str) -> dict[str, Any] | None:
        return next((s for s in self.sessions(user) if s["session_id"] == session_id), None)

    def setting(self, user: str, session_id: str, name: str) -> Any:
        state = self.session(user, session_id)
        assert state is not None, f"{user} does not see session {session_id}"
        return state["settings"][name]


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Live]:
    """The real app under uvicorn: clinic A (clinician_a, admin_a, patients PA-1 and PA-2),
    clinic B (clinician_b, patient PB-1)."""
    import uvicorn

    from app.main import create_app
    from app.schemas import ProfileData, SettingsModel

    port = _free_port()
    base = f"http://127.0.0.1:{port}"
    settings = Settings.model_validate(
        {
            "data_dir": tmp_path_factory.mktemp("live") / "data",
            "dashboard": True,
            "import_examples": False,
            "allowed_origins": (base,),
        }
    )
    app = create_app(settings)
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 30
    while not server.started and time.monotonic() < deadline:
        time.sleep(0.05)
    assert server.started
    db, profiles = app.state.db, app.state.profiles
    principals: dict[str, Principal] = {}
    patients = {
        "A": ProfileData(
            body_weight_kg=70.0, settings=SettingsModel(gamma_ap_n_per_mm=2.0, priority_r=1.0)
        ),
        "B": ProfileData(
            body_weight_kg=60.0, knee_side="left", settings=SettingsModel(priority_r=0.5)
        ),
    }
    for clinic in ("A", "B"):
        clinic_id = accounts.get_or_create_clinic(db, f"Clinic {clinic}")
        users = ["clinician", "admin"] if clinic == "A" else ["clinician"]
        for role in users:
            name = f"{role}_{clinic.lower()}"
            user_id = accounts.create_user(
                db, username=name, password=PASSWORD, role=role, clinic_id=clinic_id
            )
            principals[name] = Principal(user_id, clinic_id, role, "session", "read-write", name)
        profiles.create_patient(
            principals[f"clinician_{clinic.lower()}"], f"P{clinic}-1", patients[clinic]
        )
    profiles.create_patient(principals["clinician_a"], "PA-2", ProfileData(body_weight_kg=80.0))
    cookies = {}
    for name in principals:
        response = httpx.post(
            f"{base}/api/auth/login",
            json={"username": name, "password": PASSWORD},
            headers={"Origin": base},
        )
        assert response.status_code == 200, response.text
        cookies[name] = dict(response.cookies)
    try:
        yield Live(base, base, app, cookies, principals)
    finally:
        server.should_exit = True
        thread.join(10)


def _decode(raw: bytes) -> list[dict[str, Any]]:
    """viser's server -> client frame: sizes, zstd msgpack ``{"messages": [...]}``, buffers."""
    size = int.from_bytes(raw[:8], "little")
    compressed = int.from_bytes(raw[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(raw[16 : 16 + compressed], max_output_size=size)
    return list(msgspec.msgpack.decode(inner)["messages"])


def _camera() -> dict[str, Any]:
    return _messages.ViewerCameraMessage(
        wxyz=(1.0, 0.0, 0.0, 0.0), position=(0.5, 0.5, 0.5), fov=1.0, near=0.01, far=100.0,
        image_height=480, image_width=640, look_at=(0.0, 0.0, 0.0), up_direction=(0.0, 0.0, 1.0),
    ).as_serializable_dict()  # fmt: skip


@dataclass
class Tab:
    """One browser-like tab: every message viser sent it, and ways to act like its GUI."""

    ws: Any
    messages: list[dict[str, Any]] = field(default_factory=list)
    closed: bool = False

    async def pump(self) -> None:
        with contextlib.suppress(websockets.ConnectionClosed):
            async for raw in self.ws:
                if isinstance(raw, bytes):
                    self.messages.extend(_decode(raw))
        self.closed = True

    @property
    def client_id(self) -> str:
        return next(str(m["owner"]) for m in self.messages if m.get("type") == "MeshMessage")

    def component(self, label: str) -> dict[str, Any]:
        found = [m for m in self.messages if (m.get("props") or {}).get("label") == label]
        assert found, f"no control labelled {label!r}"
        return found[-1]

    def markdown_texts(self) -> list[str]:
        texts = [
            str(m["props"].get("_markdown", ""))
            for m in self.messages
            if m.get("type") == "GuiMarkdownMessage"
        ]
        texts += [
            str(m["updates"]["_markdown"])
            for m in self.messages
            if m.get("type") == "GuiUpdateMessage" and "_markdown" in m.get("updates", {})
        ]
        return texts

    async def send(self, message: dict[str, Any]) -> None:
        await self.ws.send(msgspec.msgpack.encode(message))

    async def set_value(self, label: str, value: Any, **extra: Any) -> None:
        uuid_ = self.component(label)["uuid"]
        await self.send(
            {"type": "GuiUpdateMessage", "uuid": uuid_, "updates": {"value": value, **extra}}
        )

    async def click(self, label: str) -> None:
        await self.set_value(label, True)

    async def upload(self, label: str, file_name: str, content: bytes) -> None:
        source = self.component(label)["uuid"]
        transfer = str(uuid.uuid4())
        await self.send(
            _messages.FileTransferStartUpload(
                source_component_uuid=source, transfer_uuid=transfer, filename=file_name,
                mime_type="text/csv", part_count=1, size_bytes=len(content),
            ).as_serializable_dict()
        )  # fmt: skip
        await self.send(
            _messages.FileTransferPart(
                source_component_uuid=source, transfer_uuid=transfer, part_index=0, content=content
            ).as_serializable_dict()
        )


async def _open_tab(live: Live, user: str, *, origin: str | None = None) -> Tab:
    cookie = "; ".join(f"{k}={v}" for k, v in live.cookies[user].items())
    ws = await websockets.connect(
        live.base.replace("http", "ws") + "/viser",
        additional_headers={"Origin": origin or live.origin, "Cookie": cookie},
        subprotocols=[websockets.Subprotocol(f"viser-v{viser.__version__}")],
        max_size=None,
    )
    tab = Tab(ws)
    await tab.send(_camera())
    tab._task = asyncio.create_task(tab.pump())  # type: ignore[attr-defined]
    await _until(lambda: any(m.get("type") == "GuiUplotMessage" for m in tab.messages))
    return tab


async def _until(predicate: Callable[[], Any], timeout_s: float = 20.0) -> Any:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = await asyncio.to_thread(predicate)
        if value:
            return value
        await asyncio.sleep(0.05)
    raise AssertionError("condition not met in time")


def _run(scenario: Callable[[], Awaitable[None]]) -> None:
    asyncio.run(asyncio.wait_for(scenario(), 90))


async def _close(*tabs: Tab) -> None:
    for tab in tabs:
        await tab.ws.close()


# --------------------------------------------------------------------------------- tests
def test_viser_listens_on_loopback_on_an_app_chosen_port_and_fails_loudly(live: Live) -> None:
    from app.dashboard.manager import DashboardManager

    manager = live.manager
    assert manager.server.get_host() == "127.0.0.1"
    assert manager.port > 0 and manager.port != int(live.base.rsplit(":", 1)[1])
    with pytest.raises(RuntimeError, match="could not bind"):
        DashboardManager(viser_port=manager.port)  # taken: refused, not moved elsewhere


def test_tabs_are_isolated_and_rest_lists_only_the_callers_sessions(live: Live) -> None:
    async def scenario() -> None:
        a1 = await _open_tab(live, "clinician_a")
        a2 = await _open_tab(live, "clinician_a")
        b1 = await _open_tab(live, "clinician_b")
        ids = {"a1": a1.client_id, "a2": a2.client_id, "b1": b1.client_id}
        assert len(set(ids.values())) == 3
        mine = await _until(
            lambda: len(live.sessions("clinician_a")) == 2 and live.sessions("clinician_a")
        )
        assert {s["session_id"] for s in mine} == {ids["a1"], ids["a2"]}
        assert [s["session_id"] for s in live.sessions("clinician_b")] == [ids["b1"]]
        assert live.sessions("admin_a") == []  # same clinic, other user: not theirs
        # Each tab is drawn for its own clinic's patient only.
        assert a1.component("Patient")["props"]["options"] == ["PA-1", "PA-2"]
        assert b1.component("Patient")["props"]["options"] == ["PB-1"]
        assert "PB-1" not in json.dumps(a1.messages, default=str)
        assert "PA-1" not in json.dumps(b1.messages, default=str)
        state_b = live.session("clinician_b", ids["b1"])
        assert state_b is not None and state_b["patient_code"] == "PB-1"
        assert state_b["knee_side"] == "left" and state_b["settings"]["priority_r"] == 0.5
        # A setting moved in one tab changes that session only.
        await a1.set_value("Priority: rotation ↔ forward shift", 0.3)
        await _until(lambda: live.setting("clinician_a", ids["a1"], "priority_r") == 0.3)
        await asyncio.sleep(0.3)
        assert live.setting("clinician_a", ids["a2"], "priority_r") == 1.0
        assert live.setting("clinician_b", ids["b1"], "priority_r") == 0.5
        assert not any(m.get("updates", {}).get("value") == 0.3 for m in a2.messages + b1.messages)
        # Nobody else reaches a session's faults or report, not even a colleague.
        for user in ("admin_a", "clinician_b"):
            with live.rest(user) as http:
                for path in ("faults", "report.zip"):
                    url = f"/api/dashboard/sessions/{ids['a1']}/{path}"
                    assert http.get(url).status_code == 404
        with live.rest("clinician_a") as http:
            assert http.get(f"/api/dashboard/sessions/{ids['a1']}/faults").status_code == 200
        await _close(a1, a2, b1)
        await _until(lambda: live.sessions("clinician_a") == [])

    _run(scenario)


def test_every_browser_value_is_validated_and_clamped_on_the_server(live: Live) -> None:
    async def scenario() -> None:
        tab = await _open_tab(live, "clinician_a")
        sid = tab.client_id

        def settings() -> dict[str, Any]:
            state = live.session("clinician_a", sid)
            assert state is not None
            return dict(state["settings"])

        async def settle(name: str, expected: Any) -> None:
            await _until(lambda: settings()[name] == expected)

        r_uuid = tab.component("Priority: rotation ↔ forward shift")["uuid"]
        await tab.set_value("Priority: rotation ↔ forward shift", 99.0)  # out of range: clamped
        await settle("priority_r", 1.0)
        await tab.set_value("Priority: rotation ↔ forward shift", -5)  # an int, below the range
        await settle("priority_r", 0.0)
        # The clamped value is written back to the tab's control.
        await _until(
            lambda: any(
                m.get("type") == "GuiUpdateMessage"
                and m["uuid"] == r_uuid
                and m["updates"].get("value") == 0.0
                for m in tab.messages
            )
        )
        await tab.set_value("Playback speed [x real time]", 1e6)
        await settle("speed", 10.0)
        await tab.set_value("Playback speed [x real time]", 1.0)
        await settle("speed", 1.0)
        # NaN, a string, a list and extra keys change nothing (and the tab keeps working).
        await tab.set_value("Learning speed, forward shift [N/mm]", float("nan"))
        await tab.set_value("Learning speed, forward shift [N/mm]", "abc")
        await tab.set_value("Learning speed, forward shift [N/mm]", [1, 2])
        await tab.set_value("Learning speed, forward shift [N/mm]", 7.0, max=1000.0)
        await tab.set_value("Muscle force limit [N]", float("inf"))
        await tab.set_value("Patient", "PB-1")  # another clinic's patient
        await tab.set_value(
            "Learning speed, rotation [N/deg]", 3.0
        )  # a valid one after the garbage
        await settle("gamma_ie_n_per_deg", 3.0)
        # The GUI control reaches the thesis controller itself (Eq. 4.3 gain), loop running.
        session = live.manager._entries[int(sid)].session
        loop_settings = session.run.loop.settings  # what the compiled loop runs
        assert loop_settings.gamma_ie_n_per_deg == 3.0 and loop_settings.gamma_ap_n_per_mm == 2.0
        assert loop_settings.priority_r == 0.0
        now = settings()
        assert now["gamma_ap_n_per_mm"] == 2.0  # the profile's value, untouched
        assert now["f_max_n"] == 80.0
        state = live.session("clinician_a", sid)
        assert state is not None and state["patient_code"] == "PA-1"
        # In range but outside what the model covers: refused with the reason, nothing changes.
        await tab.set_value("Body weight [kg]", 500.0)
        await _until(lambda: any("refused" in t for t in tab.markdown_texts()))
        assert settings()["body_weight_kg"] == 70.0
        assert not tab.closed
        await _close(tab)

    _run(scenario)


def test_share_url_is_disabled(live: Live) -> None:
    from viser import _messages as m

    server = live.manager.server
    handlers = server._websock_server._incoming_handlers
    assert m.ShareUrlRequest not in handlers and m.ShareUrlDisconnect not in handlers
    with pytest.raises(RuntimeError, match="disabled"):
        server.request_share_url()

    async def scenario() -> None:
        tab = await _open_tab(live, "clinician_a")
        theme = [x for x in tab.messages if x.get("type") == "ThemeConfigurationMessage"]
        assert theme and all(x["show_share_button"] is False for x in theme)
        await tab.send({"type": "ShareUrlRequest"})
        await tab.set_value(
            "Learning speed, rotation [N/deg]", 2.5
        )  # the tab still works afterwards
        sid = tab.client_id
        await _until(lambda: live.setting("clinician_a", sid, "gamma_ie_n_per_deg") == 2.5)
        assert not any(x.get("type") == "ShareUrlUpdated" for x in tab.messages)
        await _close(tab)

    _run(scenario)


def test_scene_and_gui_are_complete_and_drawn_from_the_physics_geometry(live: Live) -> None:
    from app.dashboard.view import MM, force_colour, load_mesh, pose_for_scene

    async def scenario() -> None:
        tab = await _open_tab(live, "clinician_a")
        kinds = {(x.get("type"), x.get("name")): x for x in tab.messages if "name" in x}
        femur = kinds[("MeshMessage", "/knee/femur")]
        ghost = kinds[("MeshMessage", "/knee/ghost/bone")]
        assert ("MeshMessage", "/knee/tibia/bone") in kinds
        assert femur["props"]["opacity"] is None and ghost["props"]["opacity"] == 0.3
        for name in ("/knee/tibia/cuff", "/knee/thigh_cuff", "/knee/patella", "/knee/tibia/fibula"):
            assert ("MeshMessage", name) in kinds, name
        labels = {x["props"]["text"] for x in tab.messages if x.get("type") == "LabelMessage"}
        assert {"medial", "lateral", "anterior (front)"} <= labels
        assert {("LineSegmentsMessage", f"/knee/pam_{s}") for s in ("medial", "lateral")} <= set(
            kinds
        )
        for label in (
            "Priority: rotation ↔ forward shift", "Learning speed, forward shift [N/mm]",
            "Learning speed, rotation [N/deg]", "Muscle force change limit [N/s]",
            "Muscle force limit [N]", "Predict the pull from the knee model",
            "Keep learning within the muscles' force", "Start learning again", "Body weight [kg]",
            "Upload injured-knee laxity CSV", "Walking pattern",
            "Upload gait (CSV, OpenSim .mot/.sto, C3D)", "Knee in the motion file",
            "Flexion sign in the file", "Save to profile", "Raw data (zip)",
            "Clinical report (PDF)", "Motion shown enlarged [x]", "Playback speed [x real time]",
            "Pause", "Reset simulation", "Reset fault", "Patient", "History shown",
        ):  # fmt: skip
            tab.component(label)
        titles = {x["props"]["title"] for x in tab.messages if x.get("type") == "GuiUplotMessage"}
        assert titles == {
            "Forward shift of the shin bone (AP, anterior +)",
            "Rotation of the shin bone (IE, internal +)", "Artificial muscle forces",
            "Recovery per step",
        }  # fmt: skip
        # The clinical view: every slider and switch has a hint in plain words, without
        # equation or thesis section numbers; the engineering settings are in a folder that
        # starts closed.
        hinted = [
            x for x in tab.messages
            if x.get("type") in ("GuiSliderMessage", "GuiCheckboxMessage")
        ]  # fmt: skip
        assert len(hinted) >= 10
        for x in hinted:
            hint = x["props"]["hint"]
            assert hint and not re.search(r"Eq\.|Sec\.|Appendix|thesis", hint), x["props"]
        folders = {
            x["props"]["label"]: x for x in tab.messages if x.get("type") == "GuiFolderMessage"
        }
        assert folders["Advanced (engineering)"]["props"]["expand_by_default"] is False
        assert folders["Brace"]["props"]["expand_by_default"] is True
        advanced = folders["Advanced (engineering)"]["uuid"]
        for label in ("Learning speed, forward shift [N/mm]", "Muscle force limit [N]",
                      "Predict the pull from the knee model"):  # fmt: skip
            assert tab.component(label)["container_uuid"] == advanced
        assert (
            tab.component("Priority: rotation ↔ forward shift")["container_uuid"]
            == (folders["Brace"]["uuid"])
        )

        # What render() draws is the plant's geometry at the magnified pose.
        entry = live.manager._entries[int(tab.client_id)]
        session, view = entry.session, entry.view
        await tab.click("Pause")
        await _until(lambda: session.paused)
        await tab.set_value("Motion shown enlarged [x]", 10.0)
        await _until(lambda: session.magnification == 10.0)
        view.render()
        batch = session.latest
        flexion = float(batch.flexion_deg[-1])
        ap, ie = float(batch.braced_ap_mm[-1]), float(batch.braced_ie_deg[-1])
        medial, lateral = session.run.pam_endpoints_mm(flexion, ap * 10.0, ie * 10.0)
        assert_close(np.asarray(view.pams["medial"].points)[0], medial * MM, atol=1e-6)
        assert_close(np.asarray(view.pams["lateral"].points)[0], lateral * MM, atol=1e-6)
        wxyz, position = pose_for_scene(session.run, flexion, ap, ie, 10.0)
        assert_close(np.asarray(view.tibia.position), position, atol=1e-9)
        assert_close(np.asarray(view.tibia.wxyz), wxyz, atol=1e-9)
        colour = force_colour(float(batch.f_medial_n[-1]), session.run.settings.f_max_n)
        assert tuple(np.asarray(view.pams["medial"].colors)[0, 0]) == colour
        intact = pose_for_scene(
            session.run, flexion, float(batch.intact_ap_mm[-1]),
            float(batch.intact_ie_deg[-1]), 10.0,
        )  # fmt: skip
        assert_close(np.asarray(view.ghost.position), intact[1], atol=1e-9)
        # The drawn tibia is the committed mesh, in metres.
        vertices, _ = load_mesh("tibia")
        assert 0.2 < float(vertices[:, 2].max() - vertices[:, 2].min()) < 0.3
        await tab.click("Pause")  # now "Resume"
        await _close(tab)

    _run(scenario)


def test_magnification_scales_the_drawn_displacement_only() -> None:
    from app.dashboard.session import DashboardSession, PatientContext
    from app.dashboard.view import MM, pose_for_scene

    engine = DashboardSession(PatientContext()).run
    _, one = pose_for_scene(engine, 0.0, 1.0, 0.0, 1.0)
    _, ten = pose_for_scene(engine, 0.0, 1.0, 0.0, 10.0)
    assert_close(one, [1.0 * MM, 0.0, 0.0], atol=1e-12)
    assert_close(ten, [10.0 * MM, 0.0, 0.0], atol=1e-12)
    wxyz, _ = pose_for_scene(engine, 0.0, 0.0, 2.0, 5.0)  # 2 deg internal x5 about the long axis
    assert_close(abs(2.0 * math.degrees(math.acos(min(1.0, abs(wxyz[0]))))), 10.0, atol=1e-6)


def test_pam_colour_runs_from_blue_at_zero_to_red_at_f_max() -> None:
    from app.dashboard.view import force_colour

    blue, red = force_colour(0.0, 60.0), force_colour(60.0, 60.0)
    assert blue[2] > 200 > blue[0] and red[0] > 200 > red[2]
    reds = [force_colour(f, 60.0)[0] for f in np.linspace(-10.0, 90.0, 41)]
    assert all(b >= a for a, b in zip(reds, reds[1:], strict=False))
    assert force_colour(90.0, 60.0) == red and force_colour(-5.0, 60.0) == blue


def test_laxity_upload_through_the_gui_shows_row_and_column_and_changes_nothing(
    live: Live,
) -> None:
    async def scenario() -> None:
        tab = await _open_tab(live, "clinician_a")
        session = live.manager._entries[int(tab.client_id)].session
        plant = session.run.plant
        await tab.upload("Upload injured-knee laxity CSV", "mine.csv", BAD_LAXITY)
        text = await _until(
            lambda: next((t for t in tab.markdown_texts() if "Upload refused" in t), None)
        )
        assert "row 3" in text and "row 5" in text and "'ap_force_n'" in text
        assert "mine.csv" in text
        assert session.run.plant is plant
        source = session.state_dict()["sources"]["deficient_ap"]
        assert source["shown_as"] == "built-in cadaver knee C926B_R"
        good = BAD_LAXITY.replace(b"0,900,9", b"0,100,9").replace(b"zero", b"0")
        await tab.upload("Upload injured-knee laxity CSV", "mine.csv", good)
        await _until(lambda: session.state_dict()["sources"]["deficient_ap"]["name"] == "mine.csv")
        assert session.run.plant is not plant
        await _close(tab)

    _run(scenario)


def test_patient_and_gait_choice_through_the_gui(live: Live) -> None:
    rows = ["time_s,flexion_deg,ap_force_pct_bw,ie_torque_pct_bw_m"]
    rows += [f"{t / 100:.2f},{30 + 20 * np.sin(t / 10):.3f},5,0.1" for t in range(100)]
    gait_csv = ("\n".join(rows) + "\n").encode()

    async def scenario() -> None:
        tab = await _open_tab(live, "clinician_a")
        sid = tab.client_id
        first = live.manager._entries[int(sid)]
        assert first.session.patient_code == "PA-1"
        upload_label = "Upload gait (CSV, OpenSim .mot/.sto, C3D)"
        old = {label: tab.component(label)["uuid"] for label in (upload_label, "Walking pattern")}
        await tab.set_value("Patient", "PA-2")
        await _until(lambda: live.manager._entries[int(sid)] is not first)
        state = live.session("clinician_a", sid)
        assert state is not None and state["patient_code"] == "PA-2"
        assert state["settings"]["body_weight_kg"] == 80.0
        assert not first.loop.running  # the previous patient's loop stopped
        assert len(live.sessions("clinician_a")) == 1  # still one session for the one tab
        # A fresh GUI was drawn for PA-2: use its controls from here on.
        await _until(lambda: tab.component("Patient")["value"] == "PA-2")
        # The new GUI arrives control by control: wait for its own upload button and gait
        # choice (the old, removed ones keep their labels in the message log).
        await _until(lambda: all(tab.component(k)["uuid"] != v for k, v in old.items()))
        session = live.manager._entries[int(sid)].session
        await tab.upload(upload_label, "walk.csv", gait_csv)
        await _until(lambda: session.gait == "walk.csv")
        await _until(
            lambda: any(
                m.get("type") == "GuiUpdateMessage"
                and m["uuid"] == tab.component("Walking pattern")["uuid"]
                and m["updates"].get("value") == "uploaded"
                for m in tab.messages
            )
        )
        await tab.set_value("Walking pattern", "normative level walking")
        await _until(lambda: session.gait == "normative level walking")
        await tab.set_value("Walking pattern", "uploaded")
        await _until(lambda: session.gait == "walk.csv")
        # %BW loads at PA-2's 80 kg reach the loop (the next samples step the uploaded cycle).
        await _until(lambda: abs(session.latest.ap_force_n[-1] - 0.05 * 80.0 * 9.81) < 1e-6)
        await _close(tab)

    _run(scenario)


def test_save_to_profile_writes_exactly_the_changes_with_the_profile_etag(live: Live) -> None:
    profiles = live.app.state.profiles
    owner = live.principals["clinician_a"]
    before = profiles.get_profile(owner, "PA-1")

    async def scenario() -> None:
        tab = await _open_tab(live, "clinician_a")
        sid = tab.client_id
        await tab.set_value("Priority: rotation ↔ forward shift", 0.35)
        await tab.set_value("Muscle force change limit [N/s]", 640.0)
        await _until(lambda: live.setting("clinician_a", sid, "slew_rate_n_per_s") == 640.0)
        await tab.click("Save to profile")
        text = await _until(
            lambda: next((t for t in tab.markdown_texts() if "Saved to" in t), None)
        )
        assert "settings.priority_r: 1.0 -> 0.35" in text
        assert "settings.slew_rate_n_per_s: 1280.0 -> 640.0" in text
        saved = profiles.get_profile(owner, "PA-1")
        settings = saved["profile"]["settings"]
        assert settings["priority_r"] == 0.35 and settings["slew_rate_n_per_s"] == 640.0
        assert settings["gamma_ap_n_per_mm"] == 2.0 and saved["etag"] != before["etag"]
        # A second save with nothing changed creates no version.
        await tab.click("Save to profile")
        await _until(lambda: any("Nothing to save" in t for t in tab.markdown_texts()))
        assert profiles.get_profile(owner, "PA-1")["version"] == saved["version"]
        # Someone else saves in between: the tab's ETag is stale and nothing is overwritten.
        from app.schemas import ProfileData

        other = ProfileData.model_validate(saved["profile"])
        other = other.model_copy(update={"notes": "changed elsewhere"})
        profiles.save_profile(owner, "PA-1", other, saved["etag"])
        await tab.set_value("Priority: rotation ↔ forward shift", 0.5)
        await _until(lambda: live.setting("clinician_a", sid, "priority_r") == 0.5)
        await tab.click("Save to profile")
        await _until(lambda: any("Not saved" in t for t in tab.markdown_texts()))
        assert profiles.get_profile(owner, "PA-1")["profile"]["settings"]["priority_r"] == 0.35
        with live.rest("clinician_a") as http:
            log = http.get(f"/api/dashboard/sessions/{sid}/faults").json()
        assert any(e["kind"] == "save_failed" for e in log)
        await _close(tab)

    _run(scenario)


def test_rest_uploads_are_what_the_dashboard_runs_and_dashboard_uploads_are_versioned(
    live: Live,
) -> None:
    """A patient's laxity and gait uploaded over REST are what its dashboard session reports and
    runs; an upload in the dashboard plus "Save to profile" is a new version with that diff."""
    from kneebrace.gait import normative_gait
    from kneebrace.patient import sha256_hex

    owner = live.principals["clinician_a"]
    profiles = live.app.state.profiles
    deficient_ap = BAD_LAXITY.replace(b"0,900,9", b"0,100,9").replace(b"zero", b"0")
    buffer = io.StringIO()
    normative_gait(duration_s=3.3, body_weight_kg=70.0).write_csv(buffer)
    gait_csv = buffer.getvalue().encode()
    second = io.StringIO()
    normative_gait(duration_s=2.2, body_weight_kg=80.0).write_csv(second)
    other_gait = second.getvalue().encode()
    with live.rest("clinician_a") as http:
        etag = profiles.get_profile(owner, "PA-2")["etag"]
        up = http.put(
            "/api/patients/PA-2/laxity/deficient/ap?file_name=knee_ap.csv",
            content=deficient_ap,
            headers={"If-Match": etag, "Content-Type": "text/csv", "Origin": live.origin},
        )
        assert up.status_code == 200, up.text
        up = http.put(
            "/api/patients/PA-2/gait?format=csv&file_name=walk.csv",
            content=gait_csv,
            headers={
                "If-Match": up.json()["patient"]["etag"],
                "Content-Type": "text/csv",
                "Origin": live.origin,
            },
        )
        assert up.status_code == 200, up.text
        version = up.json()["patient"]["version"]

    async def scenario() -> None:
        tab = await _open_tab(live, "clinician_a")
        sid = tab.client_id
        upload_label = "Upload gait (CSV, OpenSim .mot/.sto, C3D)"
        old = {label: tab.component(label)["uuid"] for label in (upload_label, "Save to profile")}
        await tab.set_value("Patient", "PA-2")
        await _until(lambda: (live.session("clinician_a", sid) or {}).get("patient_code") == "PA-2")
        state = live.session("clinician_a", sid)
        assert state is not None
        assert state["sources"]["deficient_ap"]["sha256"] == sha256_hex(deficient_ap)
        assert state["sources"]["deficient_ap"]["shown_as"].startswith("knee_ap.csv, uploaded 20")
        assert state["sources"]["gait"]["name"] == "walk.csv" and state["gait"] == "walk.csv"
        assert state["sources"]["intact_ap"]["shown_as"] == "built-in cadaver knee C926B_R"
        session = live.manager._entries[int(sid)].session
        assert session.patient.deficient_ap.content == deficient_ap  # what runs is the upload
        assert session.run.cycle_data.n_strides == 3
        # An upload in the dashboard, then Save: one new version whose diff is that upload.
        await _until(lambda: tab.component("Patient")["value"] == "PA-2")
        # The new GUI's own controls (the removed ones keep their labels in the message log).
        await _until(lambda: all(tab.component(k)["uuid"] != v for k, v in old.items()))
        await tab.upload(upload_label, "walk2.csv", other_gait)
        await _until(lambda: session.gait == "walk2.csv")
        await tab.click("Save to profile")
        await _until(lambda: any("Saved to" in t for t in tab.markdown_texts()))
        await _close(tab)

    _run(scenario)
    with live.rest("clinician_a") as http:
        diff = http.get(f"/api/patients/PA-2/versions/{version}/diff/{version + 1}").json()
    changes = {c["path"]: c["new"] for c in diff["changes"]}
    assert changes == {
        "gait.sha256": sha256_hex(other_gait),
        "gait.file_name": "walk2.csv",
    }


def test_websocket_needs_a_session_and_an_allowed_origin(live: Live) -> None:
    async def attempt(headers: dict[str, str]) -> str:
        try:
            async with websockets.connect(
                live.base.replace("http", "ws") + "/viser", additional_headers=headers
            ) as ws:
                await ws.recv()
                return "open"
        except websockets.InvalidStatus as error:
            return f"http {error.response.status_code}"

    cookie = "; ".join(f"{k}={v}" for k, v in live.cookies["clinician_a"].items())

    async def scenario() -> None:
        assert await attempt({"Origin": live.origin}) == "http 403"
        assert await attempt({"Origin": "http://evil.example", "Cookie": cookie}) == "http 403"
        assert await attempt({"Cookie": cookie}) == "http 403"

    _run(scenario)
    # The page itself needs the session too; a browser without one gets the sign-in form.
    anonymous = httpx.get(f"{live.base}/viser/", headers={"Accept": "text/html"})
    assert anonymous.status_code == 401 and b"/api/auth/login" in anonymous.content
    with live.rest("clinician_a") as http:
        page = http.get("/viser/")
    assert page.status_code == 200 and b'<div id="root">' in page.content
    # Every inline script of the page as served (viser's bootstrap and the dashboard's
    # software-WebGL resolution script) is allowed by the page's CSP, by hash.
    scripts = inline_script_hashes(page.text)
    assert len(scripts) >= 2 and script_hash(SOFTWARE_GL_SCRIPT) in scripts
    policy = page.headers["content-security-policy"]
    assert all(h in policy for h in scripts)


def test_dockerfile_runs_what_make_run_runs() -> None:
    repo = Path(__file__).resolve().parents[2]
    make_run = next(
        line.strip().removeprefix("$(BIN)/")
        for line in (repo / "Makefile").read_text().splitlines()
        if "kneebrace serve" in line
    )
    docker = (repo / "Dockerfile").read_text()
    cmd = next(line for line in docker.splitlines() if line.startswith("CMD"))
    argv = json.loads(cmd.removeprefix("CMD").strip())
    # Same command and port; the container binds all interfaces so the port can be published.
    assert argv[:2] == make_run.split()[:2] == ["kneebrace", "serve"]
    assert argv[argv.index("--port") + 1] == make_run.split()[make_run.split().index("--port") + 1]
    # paths resolve as in a checkout; the image has the product (app extra), not the test tools
    assert "pip install" in docker and "-e '.[app]'" in docker
