"""The real dashboard in headless Chromium, started the way ``make run`` starts it
(``kneebrace serve`` on an empty data dir): sign in with the printed one-time password, the demo
patient's 3D canvas and GUI through ``/viser/``, keyboard slider -> server state over REST,
laxity upload, report export, a second tab and a second clinic's user in their own sessions.
A screenshot is kept in ``test-artifacts/``."""

from __future__ import annotations

import dataclasses
import io
import subprocess
import zipfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.browser.server import (
    ADMIN_PASSWORD,
    ARTIFACTS,
    CHROMIUM,
    CHROMIUM_ARGS,
    REPO,
    LiveApp,
    change_one_time_password,
    kneebrace_command,
    serve,
    sessions,
    sign_in,
    wait_for,
)

# make test runs -n 2 --dist loadgroup: the browser and the live dashboard tests share a group,
# so they run one after another on one worker, never side by side.
pytestmark = [pytest.mark.browser, pytest.mark.xdist_group("dashboard-heavy")]

LAXITY_CSV = """flexion_deg,ap_force_n,ap_displacement_mm
0,-100,-3
0,0,0
0,100,9
90,-100,8
90,0,13
90,100,30
"""


@pytest.fixture(scope="module")
def live_app(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveApp]:
    """``kneebrace serve`` on a free port with an empty KNEEBRACE_DATA_DIR; the one-time admin
    password is changed (tests/browser/test_clinician_browser.py does that in the browser)."""
    with serve(tmp_path_factory.mktemp("data")) as app:
        log_text = app.log_path.read_text()
        assert app.password not in log_text and "initial-admin-password" in log_text
        # Only the public address is printed, not viser's internal port.
        assert f"{app.base}/viser/" in log_text and "Websocket" not in log_text
        change_one_time_password(app)
        yield dataclasses.replace(app, password=ADMIN_PASSWORD)


_sessions = sessions
_wait_for = wait_for
_sign_in = sign_in


def _add_user(app: LiveApp, name: str, clinic: str, password: str) -> subprocess.Popen[str]:
    """``kneebrace users add`` in the background (it imports the app: a few seconds)."""
    process = subprocess.Popen(
        [*kneebrace_command(), "users", "add", name, "--clinic", clinic, "--create-clinic",
         "--password-stdin"],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        env=app.env, cwd=REPO,
    )  # fmt: skip
    assert process.stdin is not None
    process.stdin.write(password + "\n")
    process.stdin.close()
    return process


def test_dashboard_in_a_real_browser(live_app: LiveApp, tmp_path: Path) -> None:
    from playwright.sync_api import sync_playwright

    base, password = live_app.base, live_app.password
    ARTIFACTS.mkdir(exist_ok=True)
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            context = browser.new_context(
                viewport={"width": 1400, "height": 900}, accept_downloads=True
            )
            adding = _add_user(live_app, "other", "Clinic B", "another long password")
            page = context.new_page()
            _sign_in(page, base, "admin", password)
            session = _wait_for(lambda: _sessions(page, base))[0]
            # The demo patient imported on first start: thesis cadaver data, 87.5 kg.
            assert session["patient_code"] == "DEMO-001"
            assert session["settings"]["body_weight_kg"] == 87.5
            assert session["settings"]["priority_r"] == 1.0
            first_id = session["session_id"]
            _wait_for(lambda: _sessions(page, base)[0]["time_s"] > 0.5)
            # Paused, the page stops redrawing 30 times a second and the rest goes faster.
            page.get_by_text("Pause", exact=True).click(force=True)
            _wait_for(lambda: _sessions(page, base)[0]["paused"])

            # The safety supervisor's state and its reset (kneebrace.safety) are on the page.
            page.get_by_text("No fault latched.").first.wait_for(timeout=10_000)
            page.get_by_text("Reset fault", exact=True).click(force=True)
            page.get_by_text("no fault latched (cleared)", exact=False).wait_for(timeout=10_000)

            # Keyboard on the r slider (the only slider whose maximum is 1).
            slider = page.locator("[role=slider][aria-valuemax='1']").first
            slider.focus()
            for _ in range(4):
                page.keyboard.press("ArrowLeft")
            # Four steps of 0.05 reach the server, one sample at a time.
            _wait_for(
                lambda: any(
                    abs(s["settings"]["priority_r"] - 0.8) < 1e-6 for s in _sessions(page, base)
                )
            )

            laxity = tmp_path / "my_laxity.csv"
            laxity.write_text(LAXITY_CSV)
            # viser's upload button forwards a click to its hidden file input; fill that input
            # directly (clicking waits for the constantly re-rendered panel to hold still).
            upload = page.locator("input[type=file]").first
            upload.set_input_files(str(laxity))
            _wait_for(
                lambda: (
                    _sessions(page, base)[0]["sources"]["deficient_ap"]["name"] == "my_laxity.csv"
                )
            )
            page.get_by_text("Using my_laxity.csv", exact=False).wait_for(timeout=10_000)

            with page.expect_download(timeout=60_000) as download_info:
                page.get_by_text("Raw data (zip)").click(force=True)
            report = Path(download_info.value.path())
            with zipfile.ZipFile(io.BytesIO(report.read_bytes())) as archive:
                assert {"timeseries.csv", "motion.png", "summary.json"} <= set(archive.namelist())

            page.get_by_text("Resume", exact=True).click(force=True)
            _wait_for(lambda: not _sessions(page, base)[0]["paused"])
            page.wait_for_timeout(300)
            page.screenshot(path=str(ARTIFACTS / "dashboard.png"))
            # Paused again: software WebGL of a running scene takes a core from the rest.
            page.get_by_text("Pause", exact=True).click(force=True)
            _wait_for(lambda: _sessions(page, base)[0]["paused"])

            # A second tab of the same clinician is a session of its own.
            second = context.new_page()
            second.goto(f"{base}/viser/")
            second.get_by_text("Priority: rotation").first.wait_for(timeout=60_000)
            both = _wait_for(lambda: len(_sessions(page, base)) == 2 and _sessions(page, base))
            by_id = {s["session_id"]: s for s in both}
            (second_id,) = set(by_id) - {first_id}
            assert by_id[first_id]["settings"]["priority_r"] == pytest.approx(0.8)
            assert by_id[second_id]["settings"]["priority_r"] == 1.0
            assert by_id[second_id]["sources"]["deficient_ap"]["name"] != "my_laxity.csv"
            assert by_id[first_id]["paused"] and not by_id[second_id]["paused"]
            second.close()  # its session goes with the tab
            _wait_for(lambda: [s["session_id"] for s in _sessions(page, base)] == [first_id])

            # A clinician of another clinic (own browser context) sees only their own session,
            # and the first clinician's REST state does not list it.
            assert adding.stdout is not None
            output = adding.stdout.read()  # to EOF: the command has finished
            assert adding.wait(60) == 0, output
            stranger = browser.new_context(viewport={"width": 1000, "height": 700})
            other = stranger.new_page()
            _sign_in(other, base, "other", "another long password")
            theirs = _wait_for(lambda: _sessions(other, base))
            assert len(theirs) == 1 and theirs[0]["session_id"] not in by_id
            assert theirs[0]["patient_code"] != "DEMO-001"  # clinic B has no stored patient
            assert theirs[0]["settings"]["priority_r"] == 1.0
            assert [s["session_id"] for s in _sessions(page, base)] == [first_id]
            assert other.get_by_text("DEMO-001").count() == 0
        finally:
            browser.close()


def test_pages_render_under_their_csp_and_docs_work_offline(live_app: LiveApp) -> None:
    """The dashboard page and /docs render with the security headers' CSP and log no CSP
    violation; /docs and /redoc render with every request to another origin blocked (their
    assets are served by kneebrace, not a CDN)."""
    from playwright.sync_api import sync_playwright

    base = live_app.base
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            context = browser.new_context(viewport={"width": 1200, "height": 800})
            outside: list[str] = []

            def only_this_server(route: Any) -> None:
                if route.request.url.startswith(base):
                    route.continue_()
                else:
                    outside.append(route.request.url)
                    route.abort()

            context.route("**/*", only_this_server)
            page = context.new_page()
            messages: list[str] = []
            page.on("console", lambda m: messages.append(m.text))
            page.goto(f"{base}/docs")
            page.wait_for_selector(".swagger-ui .info .title", timeout=30_000)
            assert page.locator(".opblock").count() > 10  # the operations are listed
            page.goto(f"{base}/redoc")
            page.wait_for_selector("redoc .api-content, [role=main]", timeout=30_000)
            _sign_in(page, base, "admin", live_app.password)
            page.wait_for_timeout(1000)
            # ReDoc's footer shows a logo from its vendor's CDN: the docs CSP refuses it (the
            # one external reference of the packaged assets; nothing else is missing).
            violations = [
                m[:300]
                for m in messages
                if "Content Security Policy" in m and "cdn.redoc.ly/redoc/logo" not in m
            ]
            assert violations == [], violations
            assert [u for u in outside if "cdn.redoc.ly/redoc/logo" not in u] == [], outside
            headers = page.request.get(f"{base}/viser/").headers
            assert "frame-ancestors 'none'" in headers["content-security-policy"]
        finally:
            browser.close()
