"""The suggested-settings flow in headless Chromium against ``kneebrace serve`` (issue 15): open
"Suggested settings", find suggested settings (a short search), see the suggestion beside the
tuned settings and where the patient sits in the default cohort, use it; the profile gets the
two new versions and the live run takes the suggested values. Screenshots in
``test-artifacts/suggest_*.png``."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from kneebrace.tuning import TUNED
from tests.browser.server import (
    ADMIN_PASSWORD,
    ARTIFACTS,
    CHROMIUM,
    CHROMIUM_ARGS,
    LiveApp,
    change_one_time_password,
    serve,
    sessions,
    sign_in,
    wait_for,
)

pytestmark = [pytest.mark.browser, pytest.mark.xdist_group("dashboard-heavy")]


@pytest.fixture(scope="module")
def live_app(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveApp]:
    with serve(tmp_path_factory.mktemp("suggest")) as app:
        change_one_time_password(app)
        yield app


def _shot(page: Any, state: str) -> None:
    ARTIFACTS.mkdir(exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / f"suggest_{state}.png"), timeout=90_000)


def _set_slider(page: Any, maximum: int, value: float) -> None:
    """Type into the number box beside the slider whose maximum is ``maximum``."""
    row = page.locator(f"[role=slider][aria-valuemax='{maximum}']").first.locator(
        "xpath=ancestor::div[.//input[not(@type='hidden')]][1]"
    )
    box = row.locator("input:not([type=hidden])").last
    box.fill(f"{value:g}")
    box.press("Tab")


def _profile(page: Any, base: str, code: str) -> dict[str, Any]:
    response = page.request.get(f"{base}/api/patients/{code}")
    assert response.ok, response.text()
    return dict(response.json())


def test_find_and_use_suggested_settings(live_app: LiveApp) -> None:
    from playwright.sync_api import sync_playwright

    base = live_app.base
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            page = browser.new_context(viewport={"width": 1366, "height": 768}).new_page()
            sign_in(page, base, "admin", ADMIN_PASSWORD)
            code = wait_for(lambda: sessions(page, base))[0]["patient_code"]
            before = _profile(page, base, code)
            assert before["profile"]["suggested"] is None

            page.get_by_text("Suggested settings", exact=True).first.click(force=True)
            page.get_by_text("No suggestion yet.").wait_for(timeout=30_000)
            page.get_by_text("Where the patient sits", exact=False).first.wait_for()
            page.get_by_text("percentile", exact=False).first.wait_for()
            _set_slider(page, 60, 1)  # the search time: a short study
            page.get_by_role("button", name="Find suggested settings").click(force=True)
            page.get_by_text("Tuning:", exact=False).first.wait_for(timeout=30_000)
            _shot(page, "running")
            # bounded wait: the study's worker starts (imports, kernel) and searches 1 s
            page.get_by_text("expected AP recovery", exact=False).first.wait_for(timeout=600_000)
            page.get_by_text("suggested settings: AP recovery", exact=False).first.wait_for()
            page.get_by_role("button", name="Use suggested settings").scroll_into_view_if_needed()
            _shot(page, "suggestion")

            stored = _profile(page, base, code)
            assert stored["version"] == before["version"] + 1
            suggested = stored["profile"]["suggested"]
            assert suggested["study"]["based_on_version"] == before["version"]
            assert suggested["study"]["time_budget_s"] == 1.0
            assert stored["profile"]["settings"] == before["profile"]["settings"]
            live = sessions(page, base)[0]["settings"]
            assert {n: live[n] for n in TUNED} == {
                n: before["profile"]["settings"][n] for n in TUNED
            }

            page.get_by_role("button", name="Use suggested settings").click(force=True)
            page.get_by_text("In use", exact=False).first.wait_for(timeout=60_000)
            _shot(page, "in_use")
            used = _profile(page, base, code)
            assert used["version"] == before["version"] + 2
            want = {n: suggested["settings"][n] for n in TUNED}
            assert {n: used["profile"]["settings"][n] for n in TUNED} == want
            wait_for(lambda: {n: sessions(page, base)[0]["settings"][n] for n in TUNED} == want)
            # the priority slider shows the applied value
            box = page.locator("[role=slider][aria-valuemax='1']").first
            assert float(str(box.get_attribute("aria-valuenow"))) == want["priority_r"]
            # and the tab saves on top of the new version (its ETag was taken over)
            page.get_by_role("button", name="Save to profile").click(force=True)
            page.get_by_text("Nothing to save", exact=False).first.wait_for(timeout=30_000)
        finally:
            browser.close()
    assert Path(ARTIFACTS / "suggest_in_use.png").exists()
