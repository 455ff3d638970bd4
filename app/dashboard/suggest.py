"""The dashboard's "Suggested settings" panel (issue 15): start a tuning study of the tab's
patient in the background, show its suggestion and expected recovery beside the tuned settings',
use it, and where the patient sits in the default virtual cohort.

The study is the REST one (:class:`app.services.tuning.TuningService`): a job of the tab's
clinician whose suggestion becomes a new profile version; "Use suggested settings" is
:meth:`app.services.profiles.ProfileService.apply_suggestion` (another version), after which
the live run takes the suggested values (what runs is what the profile says).
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import math
import threading
import time
from collections.abc import Callable
from typing import Any, Protocol

import pandas as pd

from app.dashboard.session import NUMBER_SETTINGS, DashboardSession, SettingRefused
from app.schemas import ProfileData, SuggestedSettings, TuningRequest
from app.services.errors import Forbidden, ServiceError
from kneebrace.cohort.position import (
    DEFAULT_ARM,
    cohort_position,
    default_cohort_table,
    plant_laxity,
)
from kneebrace.tuning import TUNED

log = logging.getLogger("kneebrace.app")
#: How often a running study's job is read, s.
POLL_S = 0.5


class TuningSource(Protocol):
    """What the panel needs of ``app.services.tuning.TuningService``."""

    def submit(
        self, principal: Any, patient_code: str, request: TuningRequest
    ) -> dict[str, Any]: ...

    def get(self, principal: Any, patient_code: str, job_id: int) -> dict[str, Any]: ...


class SuggestionStore(Protocol):
    """What the panel needs of ``app.services.profiles.ProfileService``."""

    def get_profile(self, principal: Any, patient_code: str) -> dict[str, Any]: ...

    def apply_suggestion(
        self, principal: Any, patient_code: str, if_match: str | None
    ) -> dict[str, Any]: ...


class TabEntry(Protocol):
    principal: Any
    etag: str | None


class TabTuning:
    """A tab's tuning calls, bound to its clinician, patient and stored version (``etag``)."""

    def __init__(
        self,
        profiles: SuggestionStore,
        tuning: TuningSource,
        entry: TabEntry,
        code: str,
        allowed: Callable[[], bool],
    ) -> None:
        self.profiles, self.tuning, self.entry, self.code = profiles, tuning, entry, code
        self.allowed = allowed
        self._etag_at_submit: str | None = None

    def _check(self) -> None:
        if not self.allowed():
            raise Forbidden("you are signed out (this tab closes)")

    def start(self, request: TuningRequest) -> dict[str, Any]:
        self._check()
        self._etag_at_submit = self.entry.etag
        return self.tuning.submit(self.entry.principal, self.code, request)

    def job(self, job_id: int) -> dict[str, Any]:
        self._check()
        return self.tuning.get(self.entry.principal, self.code, job_id)

    def adopt(self, session: DashboardSession, job: dict[str, Any]) -> bool:
        """Take the version the study stored as the tab's base, if nothing else changed the
        profile since the tab's version (the new one is it plus the suggestion)."""
        stored = self.profiles.get_profile(self.entry.principal, self.code)
        if self.entry.etag != self._etag_at_submit or stored["version"] != job.get(
            "suggested_version"
        ):
            return False
        self.entry.etag = str(stored["etag"])
        session.context = dataclasses.replace(
            session.context, profile=ProfileData.model_validate(stored["profile"])
        )
        return True

    def apply(self, session: DashboardSession) -> dict[str, Any]:
        """Use the stored suggestion: a new version (ETag-checked), which the tab adopts."""
        self._check()
        out = self.profiles.apply_suggestion(self.entry.principal, self.code, self.entry.etag)
        self.entry.etag = str(out["etag"])
        session.context = dataclasses.replace(
            session.context, profile=ProfileData.model_validate(out["profile"])
        )
        return out


@functools.cache
def _cohort() -> pd.DataFrame:
    return default_cohort_table()


def _pct(value: float | None) -> str:
    return "-" if value is None or not math.isfinite(value) else f"{value:.1f} %"


def _label(name: str) -> str:
    spec = NUMBER_SETTINGS[name]
    return f"{spec.label} [{spec.unit}]" if spec.unit else spec.label


def suggestion_markdown(suggested: SuggestedSettings) -> str:
    """The suggestion beside the settings that were tuned, with both expected recoveries."""
    new, tuned = suggested.settings.model_dump(), suggested.current_settings.model_dump()
    study = suggested.study
    rows = [
        f"| | tuned (version {study.based_on_version}) | suggested |",
        "|---|---|---|",
        *(f"| {_label(n)} | {tuned[n]:g} | **{new[n]:g}** |" for n in TUNED),
        f"| expected AP recovery | {_pct(suggested.current_recovery.ap_pct)} | "
        f"**{_pct(suggested.expected_recovery.ap_pct)}** |",
        f"| expected IE recovery | {_pct(suggested.current_recovery.ie_pct)} | "
        f"**{_pct(suggested.expected_recovery.ie_pct)}** |",
    ]
    return "\n".join(rows) + (
        f"\n\nAP weight {study.ap_weight:g}; {study.evaluations} settings tried in "
        f"{study.seconds:.0f} s ({study.optimiser})."
    )


def cohort_markdown(
    laxity: tuple[float, float], suggested: SuggestedSettings | None, *, patients: int
) -> str:
    """Where the patient's injury and expected recoveries sit among the default cohort's."""
    table = _cohort()

    def at(recovery_ap: float, recovery_ie: float) -> dict[str, float]:
        return cohort_position(
            table,
            arm=DEFAULT_ARM,
            ap_side_to_side_mm=laxity[0],
            ie_increase_deg=laxity[1],
            recovery_ap_pct=recovery_ap,
            recovery_ie_pct=recovery_ie,
        ).percentiles

    laxity_at = at(math.nan, math.nan)
    lines = [
        f"**Where the patient sits** among the {patients} patients of the default virtual "
        "cohort (the default controller and settings; percentile = % of them at or below):",
        f"- injury: front-back side-to-side difference {laxity[0]:.1f} mm, "
        f"percentile {laxity_at['ap_side_to_side_mm']:.0f}; rotation increase "
        f"{laxity[1]:.1f} deg, percentile {laxity_at['ie_increase_deg']:.0f}",
    ]
    if suggested is None:
        lines.append("- expected recovery: find suggested settings to compare it")
        return "\n".join(lines)
    for label, recovery in (
        ("tuned settings", suggested.current_recovery),
        ("suggested settings", suggested.expected_recovery),
    ):
        if recovery.ap_pct is None or recovery.ie_pct is None:
            continue
        place = at(recovery.ap_pct, recovery.ie_pct)
        lines.append(
            f"- {label}: AP recovery {recovery.ap_pct:.1f} % (percentile "
            f"{place['recovery_ap_pct']:.0f}), IE {recovery.ie_pct:.1f} % (percentile "
            f"{place['recovery_ie_pct']:.0f})"
        )
    return "\n".join(lines)


class SuggestPanel:
    """The "Suggested settings" folder of a tab (built inside the tab's GUI)."""

    def __init__(
        self, gui: Any, session: DashboardSession, tab: TabTuning, sliders: dict[str, Any]
    ) -> None:
        self.session, self.tab, self.sliders = session, tab, sliders
        self._poller: threading.Thread | None = None
        with gui.add_folder("Suggested settings", expand_by_default=False):
            self.ap_weight = gui.add_slider(
                "Weight of front-back (AP) recovery",
                0.0,
                1.0,
                0.05,
                0.5,
                hint="1 = only front-back recovery counts, 0 = only rotation (IE) recovery.",
            )
            self.search_s = gui.add_slider(
                "Search time [s]",
                1.0,
                60.0,
                1.0,
                60.0,
                hint="How long to search; a longer search may find better settings.",
            )
            self.find = gui.add_button(
                "Find suggested settings",
                hint="Search priority, learning gains and slew rate for this patient in the "
                "background (for the search time); the result is saved as a suggestion (a new "
                "version) and runs only when you use it.",
            )
            self.find.on_click(lambda _: self._start())
            self.state = gui.add_markdown("")
            self.use = gui.add_button(
                "Use suggested settings",
                hint="Save the suggested settings as the profile's settings (a new version) "
                "and run them now.",
            )
            self.use.on_click(lambda _: self._use())
            self.cohort = gui.add_markdown("")
        self.render()

    def _suggested(self) -> SuggestedSettings | None:
        return self.session.context.profile.suggested

    def render(self, state: str | None = None) -> None:
        suggested = self._suggested()
        if state is not None:
            self.state.content = state
        elif suggested is None:
            self.state.content = "No suggestion yet."
        else:
            self.state.content = suggestion_markdown(suggested)
        in_use = suggested is not None and all(
            self.session.settings_dict()[n] == getattr(suggested.settings, n) for n in TUNED
        )
        self.use.disabled = suggested is None or in_use
        if in_use:
            self.state.content += "\n\n**In use** (the profile's settings)."
        self.cohort.content = cohort_markdown(
            plant_laxity(self.session.run.plant), suggested, patients=len(_cohort())
        )

    def _start(self) -> None:
        if self._poller is not None and self._poller.is_alive():
            return
        request = TuningRequest(
            ap_weight=float(self.ap_weight.value), time_budget_s=float(self.search_s.value)
        )
        try:
            job = self.tab.start(request)
        except ServiceError as error:
            self.render(f"**Not started:** {error.message}")
            return
        self.find.disabled = True
        self.render(f"Tuning: {job['status']} ...")
        self._poller = threading.Thread(
            target=self._follow, args=(int(job["job_id"]),), daemon=True, name="kneebrace-tune"
        )
        self._poller.start()

    def _follow(self, job_id: int) -> None:
        waited = 0.0
        try:
            while True:
                job = self.tab.job(job_id)
                if job["status"] == "failed":
                    self.render(f"**Tuning failed:** {job['error']}")
                    break
                if job["status"] == "done":
                    if self.tab.adopt(self.session, job):
                        self.render()
                    else:
                        self.render(
                            f"The suggestion is saved as version {job['suggested_version']}, "
                            "but this tab's profile changed since; choose the patient again "
                            "to see it."
                        )
                    break
                self.render(f"Tuning: {job['status']}, {waited:.0f} s ...")
                time.sleep(POLL_S)
                waited += POLL_S
        except ServiceError as error:
            self.render(f"**Tuning stopped:** {error.message}")
        except Exception:  # a closed tab's handles, a store that cannot answer
            log.exception("dashboard: following tuning job %s failed", job_id)
        finally:
            self.find.disabled = False

    def _use(self) -> None:
        suggested = self._suggested()
        if suggested is None:
            return
        try:
            self.tab.apply(self.session)
        except ServiceError as error:
            self.render(f"**Not used:** {error.message}")
            return
        for name in TUNED:
            try:
                applied = self.session.set_value(name, getattr(suggested.settings, name))
            except SettingRefused as refused:
                self.render(f"**{_label(name)} not applied:** {refused}")
                return
            if name in self.sliders:
                self.sliders[name].value = applied
        self.render()
