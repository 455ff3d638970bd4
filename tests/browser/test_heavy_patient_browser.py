"""A 110 kg patient in headless Chromium against ``kneebrace serve``: the dashboard runs the heavy
patient (no refusal), says how much of the last step the knee model extrapolated beyond the
measured cadaver range, and refuses only a weight beyond the model's hard limit, naming it, with
the refusal gone once a weight is applied. Screenshot: ``test-artifacts/
clinician_1366x768_110kg_extrapolated.png``."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest

from tests.browser.server import (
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
PASSWORD = "a clinician's own password"
SIZE = (1366, 768)


@pytest.fixture(scope="module")
def fresh_app(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveApp]:
    with serve(tmp_path_factory.mktemp("heavy")) as app:
        change_one_time_password(app, PASSWORD)
        yield app


def _set_body_weight(page: Any, kg: float) -> None:
    """Type into the number box beside the body-weight slider (the only one up to 300 kg)."""
    row = page.locator("[role=slider][aria-valuemax='300']").first.locator(
        "xpath=ancestor::div[.//input[not(@type='hidden')]][1]"
    )
    box = row.locator("input:not([type=hidden])").last
    box.fill(f"{kg:g}")
    box.press("Enter")
    box.evaluate("element => element.blur()")  # no focus left on the next control


def test_a_110_kg_patient_runs_with_the_extrapolation_notice(fresh_app: LiveApp) -> None:
    from playwright.sync_api import sync_playwright

    base = fresh_app.base
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            context = browser.new_context(viewport={"width": SIZE[0], "height": SIZE[1]})
            page = context.new_page()
            sign_in(page, base, "admin", PASSWORD)
            assert sessions(page, base)[0]["settings"]["body_weight_kg"] == 87.5

            # Beyond the hard limit (the normative gait reaches +-800 N at 175 kg): refused,
            # with the limit named; the patient keeps running at the weight before.
            _set_body_weight(page, 200.0)
            page.get_by_text("Not applied:", exact=False).first.wait_for(timeout=60_000)
            page.get_by_text("hard limit", exact=False).first.wait_for(timeout=10_000)
            assert sessions(page, base)[0]["settings"]["body_weight_kg"] == 87.5

            # 110 kg: applied, the refusal leaves the screen, and after a step the status says
            # how much of it the knee model extrapolated.
            _set_body_weight(page, 110.0)
            wait_for(
                lambda: sessions(page, base)[0]["settings"]["body_weight_kg"] == 110.0,
                timeout_s=60.0,
            )
            wait_for(lambda: page.get_by_text("Not applied:", exact=False).count() == 0)

            def extrapolated_step() -> Any:
                state = sessions(page, base)[0]
                last = state["extrapolation"]["last_step"]
                return last["beyond_thesis_range_samples"] > 0 and last

            last = wait_for(extrapolated_step, timeout_s=120.0)
            assert last["notice"].startswith("outside the measured cadaver range: ")
            notice = page.get_by_text("outside the measured cadaver range:", exact=False).first
            notice.wait_for(timeout=60_000)
            page.get_by_text("beyond the loads the thesis simulated", exact=False).first.wait_for(
                timeout=60_000
            )
            assert "% of samples, extrapolated" in notice.inner_text()
            # One script (the status is re-rendered as the run goes on, so no element handle).
            page.evaluate(
                "document.evaluate(\"//*[contains(text(), 'outside the measured cadaver')]\","
                " document, null, XPathResult.FIRST_ORDERED_NODE_TYPE, null)"
                ".singleNodeValue.scrollIntoView({block: 'center'})"
            )
            page.wait_for_timeout(500)
            ARTIFACTS.mkdir(exist_ok=True)
            page.screenshot(
                path=str(ARTIFACTS / f"clinician_{SIZE[0]}x{SIZE[1]}_110kg_extrapolated.png"),
                timeout=90_000,
            )
            # Still running: time goes on at 110 kg.
            time_s = sessions(page, base)[0]["time_s"]
            wait_for(lambda: sessions(page, base)[0]["time_s"] > time_s + 0.5, timeout_s=60.0)
        finally:
            browser.close()
