"""``report.md``: the template ``kneebrace/data/experiments/report.md`` filled with the tables
and figures of every registered experiment, the claim checks and the prose about them.

The text lives beside the template (:data:`TEMPLATES`): ``sections/<experiment>.md`` around an
experiment's table, ``claims/<claim>.holds.md`` / ``.fails.md`` on why a finding holds or not on
our model. All are :class:`string.Template` s; besides their own placeholders they may use
:func:`template_values` (``$thesis_gait_r1_ap``, ``$perturbation``, ...).
"""

from __future__ import annotations

import json
import string
from collections.abc import Callable, Iterator
from concurrent.futures import Executor
from importlib import resources
from importlib.resources.abc import Traversable
from pathlib import Path

import pandas as pd

from kneebrace.conventions import DOFS, PAM_MAX_FORCE_N
from kneebrace.experiments.chapter5 import EXPERIMENTS, PERTURBATION
from kneebrace.experiments.claims import check_claims, result_of
from kneebrace.experiments.registry import Experiment, Run, TableKind
from kneebrace.experiments.results import MEANINGFUL_ORACLE_PCT, RunResult, pct_of_oracle
from kneebrace.metrics import ALTERNATION_THRESHOLD_N
from kneebrace.plots import plot_forces, plot_motion, plot_sweep, save_figure
from kneebrace.reference import thesis_recoveries
from kneebrace.safety import MAX_SLEW_RATE_N_PER_S

__all__ = [
    "TABLES",
    "TEMPLATES",
    "template_values",
    "write_report",
]

#: The report's template and prose files (a package resource, shipped with the wheel).
TEMPLATES: Traversable = resources.files("kneebrace") / "data" / "experiments"

Results = dict[str, RunResult]


def _read(name: str) -> string.Template:
    return string.Template((TEMPLATES / name).read_text(encoding="utf-8"))


def template_values(results: Results, *, duration_s: float) -> dict[str, str]:
    """Placeholders every template may use: the run length and rate, the report's constants and
    each experiment's title as ``title_<experiment>`` and the thesis's recoveries as
    ``thesis_<run>_<ap|ie|first_ap|first_ie>`` (one decimal)."""
    rate_hz = float(next(iter(results.values())).summary["rate_hz"])  # type: ignore[arg-type]
    values = {
        "duration_s": f"{duration_s:g}",
        "rate_khz": f"{rate_hz / 1000.0:g}",
        "meaningful_oracle_pct": f"{MEANINGFUL_ORACLE_PCT:g}",
        "perturbation": f"{PERTURBATION:g}",
        "pam_max_force_n": f"{PAM_MAX_FORCE_N:g}",
        "slew_ceiling_nmax_per_s": f"{MAX_SLEW_RATE_N_PER_S / PAM_MAX_FORCE_N:g}",
        "slew_step_n": f"{MAX_SLEW_RATE_N_PER_S / rate_hz:g}",
        "alternation_threshold_n": f"{ALTERNATION_THRESHOLD_N:g}",
    }
    for experiment in EXPERIMENTS:
        values[f"title_{experiment.name}"] = experiment.title
    for case, numbers in thesis_recoveries().items():
        for name, value in numbers.items():
            values[f"thesis_{case}_{name}"] = f"{value:.1f}"
    return values


def _unique(runs: list[Run]) -> Iterator[Run]:
    seen: set[str] = set()
    for run in runs:
        if run.key not in seen:
            seen.add(run.key)
            yield run


def _thesis_row(name: str, ours: float, thesis: float, oracle: float, *, bound: bool) -> str:
    """One row; "% of oracle" only where the oracle bounds this DOF (its priority)."""
    pct = pct_of_oracle(ours, oracle) if bound else None
    pct_text = "-" if pct is None else f"{pct:.0f}"
    return (
        f"| {name} | {ours:.1f} | {thesis:.1f} | {oracle:.1f} | {pct_text} | {ours - oracle:+.1f} |"
    )


def thesis_table(results: Results) -> str:
    """Every registered run the thesis reports, ours beside the thesis's and the oracle's."""
    thesis = thesis_recoveries()
    lines = [
        "| experiment | ours | thesis | oracle | % of oracle | ours - oracle [pp] |",
        "|---|---|---|---|---|---|",
    ]
    for run in _unique(EXPERIMENTS.declared_runs()):
        if run.key not in thesis:
            continue
        result = result_of(results, run.key)
        for dof in DOFS:
            lines.append(
                _thesis_row(
                    f"{run.name}: {dof.upper()}",
                    result.recovery(dof),
                    thesis[run.key][dof],
                    result.oracle_recovery(dof),
                    bound=result.prioritized(dof),
                )
            )
    return "\n".join(lines)


def _sweep(experiment: Experiment, runs: tuple[Run, ...], results: Results) -> str:
    lines = [
        "| value | AP | IE | AP oracle | IE oracle | J | J oracle | IE excess step [deg] |",
        "|---|---|---|---|---|---|---|---|",
    ]

    def text(value: float | None) -> str:
        return "-" if value is None else f"{value:.1f}"

    for value, run in zip(experiment.values, runs, strict=True):
        r = result_of(results, run.key)
        lines.append(
            f"| {value:g} | {r.recovery('ap'):.1f} | {r.recovery('ie'):.1f} | "
            f"{r.oracle_recovery('ap'):.1f} | {r.oracle_recovery('ie'):.1f} | "
            f"{text(r.weighted())} | {text(r.weighted(oracle=True))} | "
            f"{r.chatter['ie_excess_step_deg']:.4f} |"
        )
    lines += ["", f"![{experiment.xlabel}]({experiment.figure})"]
    return "\n".join(lines)


def _priority_name(run: Run) -> str:
    r = run.settings.priority_r
    return {1.0: "AP-prioritization", 0.0: "IE-prioritization"}.get(r, f"r = {r:g}")


def _windows(experiment: Experiment, runs: tuple[Run, ...], results: Results) -> str:
    thesis = thesis_recoveries()
    lines = [
        "| | ours first 2 strides | thesis [0, 2] s | ours last 2 strides | thesis [10, 12] s |",
        "|---|---|---|---|---|",
    ]
    for run in runs:
        r = result_of(results, run.key)
        published = thesis.get(run.key, {})
        for dof in DOFS:
            first, last = published.get(f"first_{dof}"), published.get(dof)
            lines.append(
                f"| {dof.upper()} {_priority_name(run)} | {r.recovery(dof, first=True):.1f} | "
                f"{'-' if first is None else f'{first:.1f}'} | {r.recovery(dof):.1f} | "
                f"{'-' if last is None else f'{last:.1f}'} |"
            )
    return "\n".join(lines)


def _replicates(experiment: Experiment, runs: tuple[Run, ...], results: Results) -> str:
    """Each base run (no perturbation) beside the replicates declared after it."""
    rows: list[tuple[RunResult, list[RunResult]]] = []
    for run in runs:
        result = result_of(results, run.key)
        if run.perturbation_seed is None:
            rows.append((result, []))
        else:
            rows[-1][1].append(result)
    lines = [
        "| run | AP base | AP replicates | IE base | IE replicates | largest spread [pp] |",
        "|---|---|---|---|---|---|",
    ]
    for base, reps in rows:
        cells = [base.key]
        for dof in DOFS:
            cells += [
                f"{base.recovery(dof):.1f}",
                ", ".join(f"{r.recovery(dof):.1f}" for r in reps),
            ]
        spread = max(
            (abs(r.recovery(dof) - base.recovery(dof)) for r in reps for dof in DOFS), default=0.0
        )
        cells.append(f"{spread:.2g}")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _force_steps(experiment: Experiment, runs: tuple[Run, ...], results: Results) -> str:
    lines = [
        "| inverse plant | AP | IE | largest force step between samples [N] "
        "| sign-alternating samples [%] |",
        "|---|---|---|---|---|",
    ]
    for run in runs:
        r = result_of(results, run.key)
        lines.append(
            f"| {run.name} | {r.recovery('ap'):.1f} | {r.recovery('ie'):.1f} | "
            f"{r.chatter['force_step_n']:.2f} | {r.chatter['sign_alternating_pct']:.2f} |"
        )
    return "\n".join(lines)


def _chatter(experiment: Experiment, runs: tuple[Run, ...], results: Results) -> str:
    lines = []
    for run in runs:
        c = result_of(results, run.key).chatter
        windows = {
            dof: ", ".join(f"{a:.1f}-{b:.1f} %" for a, b in c[f"ilc_{dof}_alternating_phase_pct"])
            or "nowhere"
            for dof in DOFS
        }
        lines.append(
            f"- `{run.key}`: the learned signal zig-zags from cycle to cycle at these phases of "
            f"the gait cycle: AP {windows['ap']}; IE {windows['ie']}."
        )
    return "\n".join(lines)


#: How each :data:`~kneebrace.experiments.registry.TableKind` is drawn.
TABLES: dict[TableKind, Callable[[Experiment, tuple[Run, ...], Results], str]] = {
    "sweep": _sweep,
    "windows": _windows,
    "replicates": _replicates,
    "force_steps": _force_steps,
    "chatter": _chatter,
}


def _section(experiment: Experiment, results: Results, values: dict[str, str]) -> str:
    assert experiment.table is not None
    table = TABLES[experiment.table](experiment, experiment.runs(), results)
    prose = TEMPLATES / "sections" / f"{experiment.name}.md"
    body = (
        string.Template(prose.read_text(encoding="utf-8")).substitute(values, table=table).strip()
        if prose.is_file()
        else table
    )
    return f"### {experiment.title}\n\n{body}"


def _claims(claims: dict[str, dict[str, object]]) -> str:
    return "\n".join(
        f"- `{name}`: {'holds' if claim['holds'] else '**does not hold**'}. "
        f"Evidence: `{json.dumps(claim['evidence'], default=float)}`"
        for name, claim in claims.items()
    )


def _claim_explanations(claims: dict[str, dict[str, object]], values: dict[str, str]) -> str:
    """Why each finding holds or not on our model, where there is prose for its verdict."""
    items = []
    for name, claim in claims.items():
        prose = TEMPLATES / "claims" / f"{name}.{'holds' if claim['holds'] else 'fails'}.md"
        if not prose.is_file():
            continue
        text = string.Template(prose.read_text(encoding="utf-8")).substitute(values).strip()
        verdict = "holds" if claim["holds"] else "does not hold"
        items.append(f"- **`{name}` ({verdict}).** " + text.replace("\n", "\n  "))
    return "\n".join(items)


def _save_series_figures(series: pd.DataFrame, title: str, motion: Path, forces: Path) -> None:
    save_figure(plot_motion(series, title=title), motion)
    save_figure(plot_forces(series, title=title), forces)


def _draw_figures(results: Results, out: Path, pool: Executor | None) -> str:
    """The sweep figures here, the time-series figures in ``pool`` if given; their markdown."""
    drawn = []
    markdown = []
    for run in _unique(EXPERIMENTS.declared_runs()):
        series = result_of(results, run.key).series
        if run.figure is None or series is None:
            continue
        paths = (out / f"{run.key}_motion.png", out / f"{run.key}_forces.png")
        if pool is None:
            _save_series_figures(series, run.figure, *paths)
        else:
            drawn.append(pool.submit(_save_series_figures, series, run.figure, *paths))
        markdown.append(
            f"![{run.figure}]({paths[0].name})\n![{run.figure}: forces]({paths[1].name})"
        )
    for experiment in EXPERIMENTS:
        if experiment.table == "sweep" and experiment.figure is not None:
            runs = [result_of(results, run.key) for run in experiment.runs()]
            curves = {
                **{dof.upper(): [r.recovery(dof) for r in runs] for dof in DOFS},
                **{f"{dof.upper()} oracle": [r.oracle_recovery(dof) for r in runs] for dof in DOFS},
            }
            figure = plot_sweep(list(experiment.values), curves, xlabel=experiment.xlabel)
            save_figure(figure, out / experiment.figure)
    for task in drawn:
        task.result()
    return "\n".join(markdown)


def write_report(
    results: Results, out: Path, *, duration_s: float, pool: Executor | None = None
) -> Path:
    """``report.md`` with tables, figures and the claim checks (the time-series figures drawn
    in ``pool`` if given)."""
    out.mkdir(parents=True, exist_ok=True)
    figures = _draw_figures(results, out, pool)
    values = template_values(results, duration_s=duration_s)
    claims = check_claims(results)
    sections = [_section(e, results, values) for e in EXPERIMENTS if e.table is not None]
    text = _read("report.md").substitute(
        values,
        thesis_table=thesis_table(results),
        sections="\n\n".join(sections),
        claims=_claims(claims),
        claim_explanations=_claim_explanations(claims, values),
        figures=figures,
    )
    path = out / "report.md"
    path.write_text(text)
    return path
