"""What a clinician sees, in headless Chromium against ``kneebrace serve`` on a fresh data dir:
the forced change of the one-time admin password, the page title, plain labels with hints, the
engineering settings in a closed folder, the warning when r = 0.5 makes the demo knee worse
than no brace, the clinical PDF report (opened with pypdf), and sign-out. Screenshots at
1366x768 and 1920x1080 (running, paused, with the warning, the muscle-force plots) are kept in
``test-artifacts/``."""

from __future__ import annotations

import io
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pypdf
import pytest

from kneebrace import __version__
from kneebrace.settings import CONTROLLER_LABELS
from tests.browser.server import (
    ARTIFACTS,
    CHROMIUM,
    CHROMIUM_ARGS,
    LiveApp,
    serve,
    sessions,
    sign_in,
    wait_for,
)

pytestmark = [pytest.mark.browser, pytest.mark.xdist_group("dashboard-heavy")]
NEW_PASSWORD = "a clinician's own password"
SIZES = ((1366, 768), (1920, 1080))


@pytest.fixture(scope="module")
def fresh_app(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveApp]:
    with serve(tmp_path_factory.mktemp("clinician")) as app:
        yield app


def _shot(page: Any, size: tuple[int, int], state: str) -> None:
    ARTIFACTS.mkdir(exist_ok=True)
    page.screenshot(
        path=str(ARTIFACTS / f"clinician_{size[0]}x{size[1]}_{state}.png"), timeout=90_000
    )


def _priority_input(page: Any) -> Any:
    """The number box beside the priority slider (the only slider whose maximum is 1). Typed
    into, not the slider's arrow keys: viser also turns the camera on arrow keys outside form
    fields."""
    row = page.locator("[role=slider][aria-valuemax='1']").first.locator(
        "xpath=ancestor::div[.//input[not(@type='hidden')]][1]"
    )
    return row.locator("input:not([type=hidden])").last


def _set_priority(page: Any, value: float) -> None:
    box = _priority_input(page)
    box.fill(f"{value:g}")
    box.press("Tab")


def _choose_thesis_controller(page: Any, base: str) -> None:
    """The Advanced folder's "Control method": the thesis's controller (for every session)."""
    page.get_by_text("Advanced (engineering)").first.click()
    choice = page.locator(f'input[value="{CONTROLLER_LABELS["phase_learning"]}"]')
    choice.first.click(timeout=30_000)
    page.get_by_role("option", name=CONTROLLER_LABELS["thesis"]).first.click()
    wait_for(lambda: all(s["settings"]["controller"] == "thesis" for s in sessions(page, base)))
    page.get_by_text("Advanced (engineering)").first.click()


def _toggle_pause(page: Any, base: str, label: str) -> None:
    page.get_by_text(label, exact=True).click(force=True)
    wait_for(lambda: sessions(page, base)[0]["paused"] == (label == "Pause"))


def test_a_clinician_session_in_a_real_browser(fresh_app: LiveApp) -> None:
    from playwright.sync_api import sync_playwright

    base = fresh_app.base
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            size = SIZES[0]
            context = browser.new_context(
                viewport={"width": size[0], "height": size[1]}, accept_downloads=True
            )
            page = context.new_page()
            # First sign-in with the one-time password: the page asks for a new one first.
            page.goto(f"{base}/viser/")
            assert page.title() == "kneebrace: sign in"
            page.fill("#u", "admin")
            page.fill("#p", "not the password")
            page.click("#f button[type=submit]")
            page.get_by_text("Wrong user name or password.").wait_for(timeout=10_000)
            page.fill("#p", fresh_app.password)
            page.click("#f button[type=submit]")
            page.locator("#np").wait_for(state="visible", timeout=10_000)
            page.get_by_text("first sign-in with the one-time", exact=False).wait_for()
            assert page.request.get(f"{base}/api/patients").status == 403
            page.fill("#np", NEW_PASSWORD)
            page.fill("#np2", NEW_PASSWORD + " typo")
            page.click("#change button[type=submit]")
            page.get_by_text("The two new passwords are not the same.").wait_for()
            page.fill("#np2", NEW_PASSWORD)
            page.click("#change button[type=submit]")
            page.wait_for_selector("canvas", timeout=30_000)
            assert page.title() == "kneebrace"
            assert page.request.get(f"{base}/api/auth/me").json()["must_change_password"] is False
            # Software WebGL (this headless Chromium has no GPU): the page asked viser for the
            # reduced drawing resolution before viser's client started (512 x 512 device pixels
            # over the window, at most 0.5 per CSS pixel).
            assert "fixedDpr=0.5&" in page.url

            # Plain labels, hints, the closed engineering folder, signed in as.
            for text in ("Priority: rotation", "Learning speed", "Start learning again",
                         "Body weight [kg]", "Motion shown enlarged", "Signed in as",
                         "Clinical report (PDF)", "Advanced (engineering)",
                         "healthy knee (target)"):  # fmt: skip
                page.get_by_text(text).first.wait_for(timeout=30_000)
            for hidden in ("Learning speed, forward shift", "Muscle force limit"):
                assert not page.get_by_text(hidden).first.is_visible()
            assert page.get_by_text("AP-IE priority").count() == 0
            # The hint shows on hovering the control (viser's tooltip, after 0.5 s).
            page.locator("[role=slider][aria-valuemax='1']").first.hover(force=True)
            page.get_by_text("1 = the brace first stops the shin bone", exact=False).first.wait_for(
                timeout=10_000
            )
            # Recovery in words once the first step is complete; the plots are on screen.
            page.get_by_text("Forward shift of the shin bone (AP):").first.wait_for(timeout=60_000)
            for title in ("Forward shift of the shin bone (AP, anterior +)", "Recovery per step"):
                assert page.get_by_text(title).first.is_visible()
            _shot(page, size, "running")
            _toggle_pause(page, base, "Pause")
            page.wait_for_timeout(500)
            _shot(page, size, "paused")
            _toggle_pause(page, base, "Resume")

            # The default control method learns per phase of the step; the Advanced folder's
            # "Control method" switches to the thesis's controller (learning starts afresh).
            assert sessions(page, base)[0]["settings"]["controller"] == "phase_learning"
            _choose_thesis_controller(page, base)

            # r = 0.5 on the demo patient with the thesis controller: the forward shift gets
            # worse than without a brace, and the page says so, with the likely cause and what
            # to try.
            _set_priority(page, 0.5)
            wait_for(lambda: abs(sessions(page, base)[0]["settings"]["priority_r"] - 0.5) < 1e-6)
            page.get_by_text("shares its force between", exact=False).first.wait_for()
            page.get_by_text("WORSE than without the brace", exact=False).first.wait_for(
                timeout=90_000
            )
            page.get_by_text("raise the priority towards 1", exact=False).first.wait_for()
            _shot(page, size, "warning")
            forces = page.get_by_text("Artificial muscle forces").first
            forces.scroll_into_view_if_needed()
            page.wait_for_timeout(500)
            _shot(page, size, "muscle_plots")
            page.get_by_text(
                "Forward shift of the shin bone (AP, anterior +)"
            ).first.scroll_into_view_if_needed()

            # The clinical report: patient, date, version, clinician and the settings history.
            with page.expect_download(timeout=60_000) as download:
                page.get_by_text("Clinical report (PDF)").click(force=True)
            pdf = pypdf.PdfReader(io.BytesIO(Path(download.value.path()).read_bytes()))
            text = pdf.pages[0].extract_text()
            code = sessions(page, base)[0]["patient_code"]
            assert code in text and "admin" in text and __version__ in text
            assert re.search(r"Date \d{4}-\d{2}-\d{2}", text), text
            assert re.search(r"Settings history \(2 change", text), text
            assert re.search(r"step \d+: controller phase_learning -> thesis", text), text
            assert re.search(r"step \d+: Priority: rotation . forward shift 1 -> 0\.5", text), text

            # The same at 1920x1080 in a second browser (signed in with the new password); the
            # first tab paused meanwhile (two software-WebGL tabs on two shared cores are slow).
            _toggle_pause(page, base, "Pause")
            big = browser.new_context(viewport={"width": SIZES[1][0], "height": SIZES[1][1]})
            wide = big.new_page()
            sign_in(wide, base, "admin", NEW_PASSWORD)
            wide.get_by_text("Forward shift of the shin bone (AP):").first.wait_for(timeout=60_000)
            _shot(wide, SIZES[1], "running")
            assert "fixedDpr=0.36&" in wide.url  # sqrt(512 * 512 / (1920 * 1080)) = 0.356
            _choose_thesis_controller(wide, base)
            _set_priority(wide, 0.5)
            wide.get_by_text("WORSE than without the brace", exact=False).first.wait_for(
                timeout=90_000
            )
            _shot(wide, SIZES[1], "warning")
            wide.get_by_text("Pause", exact=True).click(force=True)
            wide.wait_for_timeout(800)
            _shot(wide, SIZES[1], "paused")
            big.close()

            # Sign out: back at the sign-in page, the session is gone.
            page.locator("#sign-out").click()
            page.get_by_text("You are signed out.").wait_for(timeout=20_000)
            assert page.request.get(f"{base}/api/auth/me").status == 401
        finally:
            browser.close()
