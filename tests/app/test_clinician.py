"""The clinician's shell and report: the forced change of the one-time admin password, the
dashboard's sign-out form, the sign-in page, and the clinical PDF report of a session (opened
with pypdf)."""

from __future__ import annotations

import io
import re
from datetime import datetime
from pathlib import Path

import pypdf
import pytest
from fastapi.testclient import TestClient

from app.dashboard.report import build_pdf, safety_summary
from app.dashboard.session import DashboardSession, PatientContext, build_report
from app.dashboard.signin import SIGN_IN_SCRIPT, sign_in_page
from app.main import create_app
from app.schemas import ProfileData, SettingsModel
from app.services.bootstrap import first_start
from kneebrace import __version__
from tests.app.conftest import ORIGIN, PASSWORD, World, make_settings


def _first_start(tmp_path: Path) -> tuple[TestClient, str]:
    settings = make_settings(tmp_path)
    app = create_app(settings)
    out = io.StringIO()
    first_start(app.state.db, settings, app.state.profiles, stream=out)
    match = re.search(r"one-time password: (\S+)", out.getvalue())
    assert match is not None
    return TestClient(app, headers={"Origin": ORIGIN}), match.group(1)


def test_the_one_time_admin_password_must_be_changed_before_anything_else(
    tmp_path: Path,
) -> None:
    client, one_time = _first_start(tmp_path)
    with client:
        login = client.post("/api/auth/login", json={"username": "admin", "password": one_time})
        assert login.status_code == 200 and login.json()["must_change_password"] is True
        # Nothing but the change (and me / logout) answers until then, the dashboard's REST
        # included (its page: tests/browser/test_clinician_browser.py).
        assert client.get("/api/patients").status_code == 403
        assert "one-time password" in client.get("/api/patients").json()["error"]["message"]
        assert client.get("/api/dashboard/sessions").status_code == 403
        assert client.get("/api/auth/me").json()["must_change_password"] is True
        wrong = client.post(
            "/api/auth/password",
            json={"current_password": "not it", "new_password": "a brand new password"},
        )
        assert wrong.status_code == 401
        short = client.post(
            "/api/auth/password", json={"current_password": one_time, "new_password": "short"}
        )
        assert short.status_code == 422
        same = client.post(
            "/api/auth/password", json={"current_password": one_time, "new_password": one_time}
        )
        assert same.status_code == 422
        changed = client.post(
            "/api/auth/password",
            json={"current_password": one_time, "new_password": "a brand new password"},
        )
        assert changed.status_code == 200 and changed.json()["must_change_password"] is False
        assert client.get("/api/patients").status_code == 200  # the new cookie works
        again = TestClient(client.app, headers={"Origin": ORIGIN})
        old = again.post("/api/auth/login", json={"username": "admin", "password": one_time})
        assert old.status_code == 401
        new = again.post(
            "/api/auth/login", json={"username": "admin", "password": "a brand new password"}
        )
        assert new.status_code == 200 and new.json()["must_change_password"] is False


def test_users_created_by_an_administrator_are_not_forced(sqlite_world: World) -> None:
    client = sqlite_world.login("clinician_a")
    assert client.get("/api/auth/me").json()["must_change_password"] is False
    assert client.get("/api/patients").status_code == 200


def test_the_sign_out_form_ends_the_session_and_returns_to_the_sign_in_page(
    sqlite_world: World,
) -> None:
    client = sqlite_world.login("clinician_a")
    response = client.post("/api/auth/sign-out", follow_redirects=False)
    assert response.status_code == 303 and response.headers["location"] == "/viser/?signed-out"
    assert client.get("/api/auth/me").status_code == 401
    # A form of another site is refused (its Origin), and changes nothing.
    other = sqlite_world.login("clinician_b")
    foreign = other.post(
        "/api/auth/sign-out", headers={"Origin": "https://evil.example"}, follow_redirects=False
    )
    assert foreign.status_code == 403
    assert other.get("/api/auth/me").status_code == 200


def test_the_sign_in_page_says_errors_in_words_and_has_one_script() -> None:
    page = sign_in_page()
    assert page.count("<script>") == 1 and SIGN_IN_SCRIPT in sign_in_page("change")
    assert "<title>kneebrace: sign in</title>" in page
    for words in ("Wrong user name or password.", "Too many attempts", "cannot be reached"):
        assert words in SIGN_IN_SCRIPT
    assert "Sign-in failed (" not in SIGN_IN_SCRIPT


def _session_with_history() -> DashboardSession:
    # The thesis controller: at r = 0.5 the demo knee's forward shift gets worse than no brace.
    profile = ProfileData(settings=SettingsModel(controller="thesis"))
    session = DashboardSession(PatientContext(patient_code="P-REPORT", profile=profile), owner="t")
    session.advance(2500)
    session.set_value("priority_r", 0.5)
    session.advance(2500)
    session.set_value("slew_rate_n_per_s", 640.0)
    session.advance(1200)
    return session


def test_the_clinical_pdf_holds_patient_date_version_clinician_and_settings_history() -> None:
    session = _session_with_history()
    history, recovery, summary = session.report_inputs()
    when = datetime(2026, 12, 18, 10, 30).astimezone()
    data = build_pdf(history, recovery, summary, clinician="dr_house", now=when)
    reader = pypdf.PdfReader(io.BytesIO(data))
    assert len(reader.pages) >= 3  # page 1 + motion and force appendix
    first = reader.pages[0].extract_text()
    assert "P-REPORT" in first and "2026-12-18" in first and "dr_house" in first
    assert __version__ in first
    assert "Settings history (2 change(s))" in first
    assert re.search(r"step \d+: Priority: rotation . forward shift 1 -> 0\.5", first), first
    assert "Muscle force change limit [N/s] 1280 -> 640" in first
    # Recovery in words: at r = 0.5 the demo knee's forward shift is worse than no brace.
    assert "WORSE than without the brace" in first
    # Routine limit events are counted, not listed.
    routine, serious = safety_summary(session.fault_log())
    assert routine and all("(routine)" in line for line in routine)
    assert routine[0].split(":")[0] in first
    appendix = reader.pages[1].extract_text()
    assert "Appendix A" in appendix


def test_the_raw_data_summary_counts_routine_events_instead_of_listing_them() -> None:
    import json
    import zipfile

    session = _session_with_history()
    with zipfile.ZipFile(io.BytesIO(build_report(*session.report_inputs()))) as archive:
        summary = json.loads(archive.read("summary.json"))
    everything = session.fault_log()
    assert len(everything) > len(summary["fault_log"])
    assert all(e["severity"] in ("fault", "error") for e in summary["fault_log"])
    counted = sum(int(line.split(": ")[1].split()[0]) for line in summary["routine_safety_events"])
    assert counted == len(everything) - len(summary["fault_log"])
    assert [c["what"] for c in summary["settings_changes"]] == [
        "priority_r",
        "slew_rate_n_per_s",
    ]
    assert any("WORSE" in text for text in summary["assessment"])


def test_users_get_the_plain_password_error_before_a_database_write(sqlite_world: World) -> None:
    client = sqlite_world.login("clinician_a")
    response = client.post(
        "/api/auth/password", json={"current_password": PASSWORD, "new_password": "tiny"}
    )
    assert response.status_code == 422
    assert "12 characters" in response.json()["error"]["message"]
    assert client.get("/api/auth/me").status_code == 200  # still signed in, nothing changed


def test_the_pam_anchor_points_lie_on_the_cuffs_drawn_for_them() -> None:
    """The cuffs are built through the anchors of the geometry the physics uses, so the drawn
    PAM lines start and end on them (the schematic's PAMs floated 6-10 mm off the boxes)."""
    import numpy as np

    from app.dashboard.scene import CUFF_WALL_MM, cuff_circle, shank_cuff, thigh_cuff
    from kneebrace.geometry import BraceGeometry, pam_endpoints_mm

    for geometry in (
        BraceGeometry(),
        BraceGeometry(tibia_anterior_mm=-20.0, femur_anterior_mm=30.0),
    ):
        ends = pam_endpoints_mm(geometry, 0.0, 0.0, 0.0, frame="knee")
        for point, cuff, (x, y) in (
            (ends.medial_femur_mm, thigh_cuff(geometry),
             (geometry.femur_anterior_mm, geometry.femur_half_width_mm)),
            (ends.medial_tibia_mm, shank_cuff(geometry),
             (geometry.tibia_anterior_mm, geometry.tibia_half_width_mm)),
        ):  # fmt: skip
            centre, radius = cuff_circle(x, y)
            vertices, faces = cuff
            radial = np.hypot(vertices[:, 0] - centre, vertices[:, 1])
            assert radial.max() == pytest.approx(radius) and radial.min() == pytest.approx(
                radius - CUFF_WALL_MM
            )
            assert np.hypot(point[0] - centre, point[1]) == pytest.approx(radius, abs=1e-9)
            assert vertices[:, 2].min() < point[2] < vertices[:, 2].max()
            assert faces.max() < len(vertices)
