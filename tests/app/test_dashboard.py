"""Dashboard session logic, loop, mesh build and proxy guards, without a browser."""

from __future__ import annotations

import asyncio
import io
import json
import socket
import threading
import time
import zipfile
from dataclasses import dataclass
from pathlib import Path

import msgspec
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.dashboard.loop import SessionLoop
from app.dashboard.reduced import saturation_handler
from app.dashboard.session import SLIDERS, DashboardSession, PatientContext
from tests.utils import assert_close

REPO = Path(__file__).resolve().parents[2]


def _session(**settings: float | bool) -> DashboardSession:
    return DashboardSession(PatientContext(settings=dict(settings)))


# ------------------------------------------------------------------ saturation handler
forces = st.floats(-200.0, 300.0, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(m=forces, lat=forces, r=st.floats(0.0, 1.0), f_max=st.floats(1.0, 80.0))
def test_saturation_outputs_stay_in_range_and_pass_feasible_commands(
    m: float, lat: float, r: float, f_max: float
) -> None:
    out_m, out_l = saturation_handler(np.array([m]), np.array([lat]), r, 0.0, f_max)
    assert 0.0 <= out_m[0] <= f_max and 0.0 <= out_l[0] <= f_max
    if 0.0 <= m <= f_max and 0.0 <= lat <= f_max:
        assert_close([out_m[0], out_l[0]], [m, lat])


@settings(max_examples=200, deadline=None)
@given(m=forces, lat=forces, f_max=st.floats(1.0, 80.0))
def test_saturation_keeps_average_at_r1_and_difference_at_r0_when_possible(
    m: float, lat: float, f_max: float
) -> None:
    ap_m, ap_l = saturation_handler(np.array([m]), np.array([lat]), 1.0, 0.0, f_max)
    if 0.0 <= (m + lat) / 2 <= f_max:
        assert_close((ap_m + ap_l) / 2, (m + lat) / 2, atol=1e-9)
    ie_m, ie_l = saturation_handler(np.array([m]), np.array([lat]), 0.0, 0.0, f_max)
    if abs(m - lat) <= f_max:
        assert_close(ie_m - ie_l, m - lat, atol=1e-9)


# ------------------------------------------------------------------------- settings
def test_browser_values_are_clamped_and_validated() -> None:
    session = _session()
    assert session.set_value("gamma_ap", 1e9) == SLIDERS["gamma_ap"].high
    assert session.set_value("priority_r", -3) == 0.0
    assert session.control.priority_r == 0.0
    with pytest.raises(ValueError):
        session.set_value("gamma_ie", float("nan"))
    with pytest.raises(ValueError):
        session.set_value("f_max_n", True)
    with pytest.raises(ValueError):
        session.set_value("f_max_n", "80")
    with pytest.raises(ValueError):
        session.set_value("inverse_plant", 1)
    with pytest.raises(KeyError):
        session.set_value("__class__", 1.0)
    assert session.control.gamma_ie == 1.0  # refused values change nothing


def test_saved_profile_settings_are_applied_clamped() -> None:
    session = _session(gamma_ap=25.0, priority_r=0.25, inverse_plant=False)
    assert session.control.gamma_ap == 10.0
    assert session.control.priority_r == 0.25
    assert session.control.inverse_plant is False


def test_moving_r_changes_the_allocation_at_the_next_sample() -> None:
    # f_max = 5 N saturates the PAMs, so the handler's r decides the split (Sec. 4.5.1).
    a, b = _session(f_max_n=5.0), _session(f_max_n=5.0)
    for session in (a, b):
        session.set_value("slew_rate_n_per_s", 5120.0)
        for _ in range(40):
            session.advance(33)
    assert a.latest is not None and b.latest is not None
    assert_close(a.latest.f_medial_n, b.latest.f_medial_n)  # deterministic twins
    b.set_value("priority_r", 0.0)
    batch_a, batch_b = a.advance(200), b.advance(200)
    diff_a = batch_a.f_medial_n - batch_a.f_lateral_n
    diff_b = batch_b.f_medial_n - batch_b.f_lateral_n
    assert np.max(np.abs(diff_a - diff_b)) > 0.5


def test_gain_controls_learning_and_reset_learning_forgets() -> None:
    learning, frozen = _session(inverse_plant=False), _session(inverse_plant=False, gamma_ap=0.0)
    frozen.set_value("gamma_ie", 0.0)
    for _ in range(40):
        learning.advance(33)
        frozen.advance(33)
    # No gain, no inverse plant: the PAMs never pull and the braced knee is the deficient one.
    assert frozen.latest is not None
    assert_close(frozen.latest.f_medial_n, 0.0)
    assert_close(frozen.latest.braced_ap_mm, frozen.latest.deficient_ap_mm, atol=1e-6)
    controller = learning.stepper.controller  # type: ignore[attr-defined]
    assert np.abs(controller.u_ap_n).max() > 1.0
    learned = controller.u_ap_n.copy()
    learning.set_value("gamma_ap", 2.0)  # a setting change keeps the learned signal
    assert_close(learning.stepper.controller.u_ap_n, learned)  # type: ignore[attr-defined]
    learning.reset_learning()
    assert_close(learning.stepper.controller.u_ap_n, 0.0)  # type: ignore[attr-defined]


def test_learning_raises_ap_recovery_over_cycles() -> None:
    session = _session()
    cycle_samples = session.stepper.cycle_samples
    for _ in range(5):
        session.advance(cycle_samples)
    session.advance(1)
    table = session.recovery_table()
    assert [row["cycle"] for row in table] == [0, 1, 2, 3, 4]
    assert table[-1]["ap_recovery_pct"] > table[0]["ap_recovery_pct"] + 20.0
    state = session.state_dict()
    assert state["cycle"] == 5
    assert state["latest_recovery"]["cycle"] == 4
    json.dumps(state)


# -------------------------------------------------------------------------- uploads
GOOD_LAXITY = b"""flexion_deg,ap_force_n,ap_displacement_mm
0,-100,-3
0,0,0
0,100,9
90,-100,8
90,0,13
90,100,30
"""


def test_invalid_laxity_upload_is_refused_with_row_and_column_and_changes_nothing() -> None:
    session = _session()
    session.advance(100)
    stepper = session.stepper
    before = session.state_dict()
    bad = GOOD_LAXITY.replace(b"90,0,13", b"90,zero,13").replace(b"0,100,9", b"0,900,9")
    problems = session.upload_laxity("mine.csv", bad)
    where = {(p.row, p.column) for p in problems}
    assert (5, "ap_force_n") in where  # the non-number
    assert (3, "ap_force_n") in where  # 900 N is outside the operating range
    assert all(p.file == "mine.csv" for p in problems)
    assert session.stepper is stepper
    assert session.state_dict()["laxity_source"] == before["laxity_source"]
    assert session.upload_laxity("x.csv", b"a,b\n1,2\n")
    assert session.upload_laxity("big.csv", b"0" * 2_000_000)[0].reason.startswith("file larger")


def test_valid_laxity_upload_changes_the_deficient_knee_and_keeps_learning() -> None:
    session = _session()
    for _ in range(40):
        session.advance(33)
    learned = session.stepper.controller.u_ap_n.copy()  # type: ignore[attr-defined]
    assert session.upload_laxity("mine.csv", GOOD_LAXITY) == []
    assert session.state_dict()["laxity_source"]["ap"] == "mine.csv"
    assert_close(session.stepper.controller.u_ap_n, learned)  # type: ignore[attr-defined]
    # The refitted curve is what the plant now uses; the upload says 100 N -> 9 mm at 0 deg,
    # the cadaver deficient knee 6.6 mm at 72.7 N (data README).
    knee = session.stepper.plant.deficient  # type: ignore[attr-defined]
    assert_close(knee.ap_displacement_mm(100.0, 0.0), 9.0, atol=0.5)
    assert_close(knee.ap_displacement_mm(100.0, 90.0), 30.0, atol=1.0)


def test_gait_upload_validates_and_switches() -> None:
    session = _session()
    rows = ["time_s,flexion_deg,ap_force_pct_bw,ie_torque_pct_bw_m"]
    rows += [f"{t / 100:.2f},{30 + 20 * np.sin(t / 10):.3f},5,0.1" for t in range(100)]
    good = ("\n".join(rows) + "\n").encode()
    bad = good.replace(b"0.05,", b"0.05x,", 1)
    problems = session.upload_gait("g.csv", bad)
    assert problems and problems[0].column == "time_s" and problems[0].row == 6
    assert session.upload_gait("g.csv", good) == []
    assert session.state_dict()["gait"] == "g.csv"
    batch = session.advance(10)
    weight_n = session.control.body_weight_kg * 9.81
    assert_close(batch.ap_force_n, 0.05 * weight_n)


# ----------------------------------------------------------------- loop and report
def test_loop_tick_advances_speed_times_real_time_and_pauses() -> None:
    session = _session()
    pushes: list[int] = []
    loop = SessionLoop(session, lambda: pushes.append(1), push_rate_hz=30.0)
    assert sum(loop.tick() for _ in range(30)) == 1000  # 1 s of 1 kHz at 1x
    session.set_value("speed", 2.0)
    assert sum(loop.tick() for _ in range(30)) == 2000
    session.pause()
    assert loop.tick() == 0 and len(pushes) == 61
    session.resume()
    assert loop.tick() == 67 or loop.tick() >= 66


def test_loop_thread_runs_and_stops() -> None:
    session = _session()
    loop = SessionLoop(session, lambda: None, push_rate_hz=30.0)
    loop.start()
    deadline = time.monotonic() + 10.0
    while loop.stats.samples < 100 and time.monotonic() < deadline:
        time.sleep(0.02)
    loop.stop()
    assert not loop.running and loop.error is None
    assert loop.stats.samples >= 100


def test_export_report_contains_csv_png_and_json() -> None:
    session = _session()
    session.advance(session.stepper.cycle_samples + 5)
    with zipfile.ZipFile(io.BytesIO(session.export_report())) as archive:
        assert sorted(archive.namelist()) == ["plots.png", "summary.json", "timeseries.csv"]
        csv_text = archive.read("timeseries.csv").decode()
        assert csv_text.splitlines()[0].startswith("time_s,cycle,flexion_deg")
        assert len(csv_text.splitlines()) == session.stepper.cycle_samples + 6
        assert archive.read("plots.png")[:8] == b"\x89PNG\r\n\x1a\n"
        summary = json.loads(archive.read("summary.json"))
        assert summary["recovery_per_cycle"][0]["cycle"] == 0


def test_meshes_are_reproducible_from_the_script(tmp_path: Path) -> None:
    import importlib.util

    spec = importlib.util.spec_from_file_location("build_meshes", REPO / "scripts/build_meshes.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    for name, path in module.build_all(tmp_path).items():
        assert path.read_bytes() == (REPO / "assets" / "meshes" / f"{name}.stl").read_bytes()


def test_pam_lines_are_drawn_from_the_physics_geometry() -> None:
    from kneebrace.geometry import brace_loads

    stepper = _session().stepper
    (femur0, tibia0), _ = stepper.pam_endpoints_mm(0.0, 0.0, 0.0)
    (femur5, tibia5), _ = stepper.pam_endpoints_mm(0.0, 5.0, 0.0)
    assert_close(femur5, femur0)  # femur ends are fixed
    assert_close(tibia5 - tibia0, [5.0, 0.0, 0.0])  # tibia ends move with the AP translation
    rotation, origin = stepper.tibia_pose(0.0, 5.0, 0.0)
    assert_close(origin, [5.0, 0.0, 0.0])
    assert_close(rotation, np.eye(3), atol=1e-12)
    # The same geometry object drives the plant: equal pulls are posterior and torque-free.
    ap, ie = brace_loads(stepper.geometry, 30.0, 0.0, 0.0, 20.0, 20.0)  # type: ignore[attr-defined]
    assert float(ap) < 0 and abs(float(ie)) < 1e-9


# --------------------------------------------------------------------------- proxy
def test_share_messages_and_garbage_are_not_forwarded() -> None:
    from app.dashboard.proxy import client_message_allowed

    assert not client_message_allowed(msgspec.msgpack.encode({"type": "ShareUrlRequest"}))
    assert not client_message_allowed(msgspec.msgpack.encode({"type": "ShareUrlDisconnect"}))
    assert not client_message_allowed(b"\xc1not msgpack")
    assert not client_message_allowed(msgspec.msgpack.encode([1, 2]))
    assert client_message_allowed(msgspec.msgpack.encode({"type": "GuiUpdateMessage"}))


@dataclass(frozen=True)
class FakePrincipal:
    clinic_id: int
    display_name: str


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def served_app():
    import uvicorn
    from fastapi import FastAPI

    from app.dashboard import mount_dashboard

    port = _free_port()
    origin = f"http://127.0.0.1:{port}"

    async def principal(conn):
        return FakePrincipal(1, "alice") if conn.cookies.get("kb") == "ok" else None

    app = FastAPI()
    manager = mount_dashboard(
        app,
        None,
        principal_provider=principal,
        origin_check=lambda c: c.headers.get("origin") == origin,
    )
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 15
    while not server.started and time.monotonic() < deadline:
        time.sleep(0.05)
    yield port, origin, manager
    server.should_exit = True
    thread.join(5)
    manager.close()


def _camera_message() -> dict[str, object]:
    from viser import _messages

    message = _messages.ViewerCameraMessage(
        wxyz=(1.0, 0.0, 0.0, 0.0),
        position=(0.5, 0.5, 0.5),
        fov=1.0,
        near=0.01,
        far=100.0,
        image_height=480,
        image_width=640,
        look_at=(0.0, 0.0, 0.0),
        up_direction=(0.0, 0.0, 1.0),
    )
    return message.as_serializable_dict()


def _ws_status(url: str, headers: dict[str, str]) -> str:
    import viser
    import websockets

    async def attempt() -> str:
        try:
            async with websockets.connect(
                url,
                additional_headers=headers,
                subprotocols=[websockets.Subprotocol(f"viser-v{viser.__version__}")],
            ) as ws:
                await ws.send(msgspec.msgpack.encode(_camera_message()))
                await asyncio.wait_for(ws.recv(), 5)
                await asyncio.wait_for(ws.recv(), 5)
                return "open"
        except websockets.InvalidStatus as error:
            return f"http {error.response.status_code}"
        except websockets.ConnectionClosed as error:
            return f"closed {error.rcvd.code if error.rcvd else None}"

    return asyncio.run(attempt())


def test_proxy_refuses_websocket_without_session_or_with_foreign_origin(served_app) -> None:
    port, origin, _ = served_app
    url = f"ws://127.0.0.1:{port}/viser"
    assert _ws_status(url, {"Origin": origin}) == "http 403"
    assert _ws_status(url, {"Origin": "http://evil.example", "Cookie": "kb=ok"}) == "http 403"
    assert _ws_status(url, {"Cookie": "kb=ok"}) == "http 403"
    assert _ws_status(url, {"Origin": origin, "Cookie": "kb=ok"}) == "open"


def test_viser_port_refuses_connections_that_bypass_the_proxy(served_app) -> None:
    _, _, manager = served_app
    status = _ws_status(f"ws://127.0.0.1:{manager.port}", {})
    assert status == "closed 1008"


def test_viser_page_needs_a_session(served_app) -> None:
    import httpx

    port, _, _ = served_app
    anonymous = httpx.get(f"http://127.0.0.1:{port}/viser/", follow_redirects=False)
    assert anonymous.status_code == 401 and b"/api/auth/login" in anonymous.content
    page = httpx.get(f"http://127.0.0.1:{port}/viser/", cookies={"kb": "ok"})
    assert page.status_code == 200 and b'<div id="root">' in page.content
    sessions = httpx.get(f"http://127.0.0.1:{port}/api/dashboard/sessions")
    assert sessions.status_code == 401
