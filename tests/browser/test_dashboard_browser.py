"""The real dashboard in headless Chromium: sign in, 3D canvas and GUI, keyboard slider -> server
state over REST, laxity upload, report export. A screenshot is kept in ``test-artifacts/``."""

from __future__ import annotations

import io
import os
import re
import socket
import subprocess
import sys
import time
import zipfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

pytestmark = pytest.mark.browser

CHROMIUM = Path("/usr/bin/chromium")
REPO = Path(__file__).resolve().parents[2]
ARTIFACTS = REPO / "test-artifacts"
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
LAXITY_CSV = """flexion_deg,ap_force_n,ap_displacement_mm
0,-100,-3
0,0,0
0,100,9
90,-100,8
90,0,13
90,100,30
"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def live_app(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[str, str]]:
    """The real app (create_app) under uvicorn in a fresh data dir: (base URL, admin password)."""
    if not CHROMIUM.exists():
        pytest.skip("/usr/bin/chromium is not installed")
    data_dir = tmp_path_factory.mktemp("data")
    port = _free_port()
    base = f"http://127.0.0.1:{port}"
    env = dict(os.environ, KNEEBRACE_DATA_DIR=str(data_dir), KNEEBRACE_ALLOWED_ORIGINS=base)
    log_path = data_dir / "server.log"
    with log_path.open("w") as log:
        process = subprocess.Popen(
            [sys.executable, "-m", "uvicorn", "--factory", "app.main:create_app",
             "--host", "127.0.0.1", "--port", str(port)],
            cwd=REPO, env=env, stdout=log, stderr=subprocess.STDOUT,
        )  # fmt: skip
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            try:
                if httpx.get(f"{base}/health", timeout=1).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            assert process.poll() is None, log_path.read_text()
            time.sleep(0.2)
        else:
            raise AssertionError("server did not start:\n" + log_path.read_text())
        match = re.search(r"one-time password: (\S+)", log_path.read_text())
        assert match, log_path.read_text()
        yield base, match.group(1)
    finally:
        process.terminate()
        process.wait(10)


def _sessions(page: Any, base: str) -> list[dict[str, Any]]:
    response = page.request.get(f"{base}/api/dashboard/sessions")
    assert response.ok, response.text()
    return list(response.json())


def _wait_for(predicate: Any, timeout_s: float = 20.0) -> Any:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.2)
    raise AssertionError("condition not met in time")


def test_dashboard_in_a_real_browser(live_app: tuple[str, str], tmp_path: Path) -> None:
    from playwright.sync_api import sync_playwright

    base, password = live_app
    ARTIFACTS.mkdir(exist_ok=True)
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            context = browser.new_context(
                viewport={"width": 1400, "height": 900}, accept_downloads=True
            )
            page = context.new_page()
            page.goto(f"{base}/viser/")
            page.fill("#u", "admin")
            page.fill("#p", password)
            page.click("button[type=submit]")

            page.wait_for_selector("canvas", timeout=30_000)
            page.get_by_text("AP-IE priority r").first.wait_for(timeout=30_000)
            session = _wait_for(lambda: _sessions(page, base))[0]
            assert session["patient_code"]
            assert session["settings"]["priority_r"] == 1.0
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
            _wait_for(lambda: _sessions(page, base)[0]["laxity_source"]["ap"] == "my_laxity.csv")
            page.get_by_text("Using my_laxity.csv", exact=False).wait_for(timeout=10_000)

            with page.expect_download(timeout=30_000) as download_info:
                page.get_by_text("Export report").click(force=True)
            report = Path(download_info.value.path())
            with zipfile.ZipFile(io.BytesIO(report.read_bytes())) as archive:
                assert {"timeseries.csv", "plots.png", "summary.json"} <= set(archive.namelist())

            page.get_by_text("Resume", exact=True).click(force=True)
            _wait_for(lambda: not _sessions(page, base)[0]["paused"])
            page.wait_for_timeout(300)
            page.screenshot(path=str(ARTIFACTS / "dashboard.png"))
        finally:
            browser.close()
