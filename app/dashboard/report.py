"""The clinical report of a dashboard session: one PDF page plus appendix pages.

Page 1: patient code and knee, date, software version, clinician, what the run is based on
(the data sources), the current settings in the dashboard's words, recovery in words and per
gait cycle (``kneebrace.plots.plot_recovery_per_cycle``), the settings history (every change
with its time and gait cycle) and a safety summary in which routine limit events (slew limiting,
force ramps) are counted per kind instead of listed. Appendix: the motion and force plots of the
last cycles in the dashboard's colours (``kneebrace.plots``), the whole settings history when it
does not fit on page 1, and every fault or error event. Built with matplotlib's ``PdfPages`` from
the same plain inputs as the raw-data zip (they cross to a worker process).
"""

from __future__ import annotations

import io
import textwrap
import warnings
from collections import Counter
from datetime import datetime
from typing import Any

import numpy as np
import numpy.typing as npt
from matplotlib.backends.backend_pdf import PdfPages
from matplotlib.figure import Figure

from kneebrace import __version__
from kneebrace.plots import plot_forces, plot_motion, plot_recovery_per_cycle
from kneebrace.settings import BODY_WEIGHT, number_specs, switch_specs

Array = npt.NDArray[np.float64]
#: A4 portrait, inches.
PAGE_IN = (8.27, 11.69)
#: Settings changes listed on page 1 (the rest on an appendix page).
CHANGES_ON_PAGE_ONE = 12
#: What each data source is, in words.
SOURCE_NAMES = {
    "intact_ap": "healthy knee, forward shift (AP)",
    "intact_ie": "healthy knee, rotation (IE)",
    "deficient_ap": "injured knee, forward shift (AP)",
    "deficient_ie": "injured knee, rotation (IE)",
    "gait": "walking pattern",
}
#: Seconds of motion in the appendix plots.
APPENDIX_WINDOW_S = 4.0


def _label(name: str) -> str:
    specs = {**number_specs(), "body_weight_kg": BODY_WEIGHT}
    if name in specs:
        spec = specs[name]
        return f"{spec.label} [{spec.unit}]" if spec.unit else spec.label
    switches = switch_specs()
    return switches[name].label if name in switches else name


def _value(value: Any) -> str:
    if isinstance(value, bool):
        return "on" if value else "off"
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, list):
        return f"{len(value)} row(s)" if value else "none"
    return str(value)


def safety_summary(fault_log: list[dict[str, Any]]) -> tuple[list[str], list[dict[str, Any]]]:
    """(one line per routine event kind with its count, the fault and error events in full)."""
    routine = Counter(
        str(e["kind"]) for e in fault_log if e.get("severity") not in ("fault", "error")
    )
    lines = [f"{kind}: {count} time(s) (routine)" for kind, count in sorted(routine.items())]
    serious = [e for e in fault_log if e.get("severity") in ("fault", "error")]
    return lines, serious


def extrapolation_lines(summary: dict[str, Any]) -> list[str]:
    """The report's lines on where the knee model extrapolated (``DashboardSession.
    extrapolation``): the whole session since the last reset, and the last step."""
    extrapolation = summary.get("extrapolation") or {}
    lines = []
    for key, when in (("session", "Whole session"), ("last_step", "Last step")):
        count = extrapolation.get(key)
        if count is None:
            continue
        notice = count["notice"] or "every sample inside the measured cadaver range"
        lines.append(f"{when} ({count['samples']} samples): {notice}.")
    if lines:
        lines.append(
            "Beyond the measured laxity data the knee model continues the measured end "
            "stiffness (docs/model.md); loads beyond +-800 N / +-25 N*m are refused."
        )
    return lines


def _text_page(fig: Figure, y: float, lines: list[tuple[str, float, str]]) -> float:
    """Write (text, size, weight) lines top-down from ``y`` (figure fraction); the new y."""
    for text, size, weight in lines:
        for part in textwrap.wrap(text, width=int(1100 / size)) or [""]:
            fig.text(0.07, y, part, fontsize=size, fontweight=weight, va="top")
            y -= size / 72.0 / PAGE_IN[1] * 1.45
    return y


def build_pdf(
    history: dict[str, Array],
    recovery: list[dict[str, float | int | None]],
    summary: dict[str, Any],
    *,
    clinician: str = "",
    now: datetime | None = None,
) -> bytes:
    """The PDF bytes of the clinical report (see the module docstring)."""
    now = now or datetime.now().astimezone()
    settings = summary["settings"]
    changes = list(summary.get("settings_changes", []))
    if "routine_safety_events" in summary:  # DashboardSession.summary counted them already
        routine, serious = summary["routine_safety_events"], summary["fault_log"]
    else:
        routine, serious = safety_summary(list(summary.get("fault_log", [])))
    sources = summary.get("sources", {})
    out = io.BytesIO()
    with PdfPages(out, metadata={"Title": f"kneebrace report {summary['patient_code']}"}) as pdf:
        page = Figure(figsize=PAGE_IN)
        y = _text_page(
            page,
            0.96,
            [
                ("kneebrace clinical report", 18, "bold"),
                (
                    f"Patient {summary['patient_code']} ({summary.get('knee_side', '')} knee)"
                    f"   Date {now:%Y-%m-%d %H:%M %Z}",
                    11,
                    "normal",
                ),
                (
                    f"Clinician {clinician or 'not recorded'}   Software kneebrace {__version__}"
                    f"   Simulated time {summary['time_s']:.1f} s, {summary['cycle']} steps",
                    11,
                    "normal",
                ),
                ("", 6, "normal"),
                ("Recovery (100 % = like the healthy knee, 0 % = as without the brace)", 12,
                 "bold"),
                *[(f"- {text}", 9.5, "normal") for text in summary.get("assessment", [])
                  or ["No completed step yet."]],
                ("", 6, "normal"),
                ("Settings now", 12, "bold"),
                *[
                    (f"- {_label(k)}: {_value(v)}", 9, "normal")
                    for k, v in settings.items()
                    if k not in ("speed", "magnification")
                ],
                ("", 6, "normal"),
                ("Data sources", 12, "bold"),
                *[
                    (
                        f"- {SOURCE_NAMES.get(name, name)}: "
                        f"{src.get('shown_as', src.get('name', ''))}",
                        9,
                        "normal",
                    )
                    for name, src in sources.items()
                ],
                ("", 6, "normal"),
                ("Knee model", 12, "bold"),
                *[(f"- {text}", 9, "normal") for text in extrapolation_lines(summary)],
            ],
        )  # fmt: skip
        rec_ax = page.add_axes((0.1, max(0.05, y - 0.2), 0.62, 0.16))
        with warnings.catch_warnings():  # tight_layout of a page with text only: harmless
            warnings.filterwarnings("ignore", "This figure includes Axes", UserWarning)
            plot_recovery_per_cycle(
                [int(r["cycle"] or 0) for r in recovery],
                [r["ap_recovery_pct"] for r in recovery],
                [r["ie_recovery_pct"] for r in recovery],
                ax=rec_ax,
            )
        rec_ax.set_xlabel("step (gait cycle)")
        y = max(0.05, y - 0.25)
        history_lines = [
            (
                f"- {c['time_s']:.1f} s, step {c['cycle']}: {_label(str(c['what']))} "
                f"{_value(c['old'])} -> {_value(c['new'])}",
                8.5,
                "normal",
            )
            for c in changes[:CHANGES_ON_PAGE_ONE]
        ]
        more = len(changes) - CHANGES_ON_PAGE_ONE
        y = _text_page(
            page,
            y,
            [
                (f"Settings history ({len(changes)} change(s))", 12, "bold"),
                *(history_lines or [("- no change since the start", 8.5, "normal")]),
                *([(f"- ... {more} more in the appendix", 8.5, "normal")] if more > 0 else []),
                ("Safety", 12, "bold"),
                (
                    f"- {len(serious)} fault/error event(s); routine: "
                    + ("; ".join(routine) if routine else "none"),
                    8.5,
                    "normal",
                ),
            ],
        )
        pdf.savefig(page)
        window = _last_seconds(history, APPENDIX_WINDOW_S)
        if window["time_s"].size:
            pdf.savefig(
                plot_motion(window, title="Appendix A: motion of the last steps"),
                orientation="portrait",
            )
            pdf.savefig(
                plot_forces(
                    window,
                    title="Appendix B: artificial muscle forces",
                    medial="f_medial_n",
                    lateral="f_lateral_n",
                )
            )
        if more > 0 or serious:
            appendix = Figure(figsize=PAGE_IN)
            _text_page(
                appendix,
                0.96,
                [
                    ("Appendix C: settings history and safety events", 14, "bold"),
                    *[
                        (
                            f"{c['time_s']:.1f} s, step {c['cycle']}: {_label(str(c['what']))} "
                            f"{_value(c['old'])} -> {_value(c['new'])}",
                            7.5,
                            "normal",
                        )
                        for c in changes[CHANGES_ON_PAGE_ONE:]
                    ],
                    *[
                        (f"{e['time_s']:.2f} s {e['kind']}: {e['detail']}", 7.5, "normal")
                        for e in serious[:80]
                    ],
                ],
            )
            pdf.savefig(appendix)
    return out.getvalue()


def build_pdf_for(
    clinician: str,
    history: dict[str, Array],
    recovery: list[dict[str, float | int | None]],
    summary: dict[str, Any],
) -> bytes:
    """:func:`build_pdf` with positional arguments only (a worker pool's call)."""
    return build_pdf(history, recovery, summary, clinician=clinician)


def _last_seconds(history: dict[str, Array], seconds: float) -> dict[str, Array]:
    t = history["time_s"]
    if t.size == 0:
        return history
    keep = t >= t[-1] - seconds
    return {k: v[keep] for k, v in history.items()}
