"""Thesis Chapter 5, reproduced: every experiment, our numbers beside the thesis's and the oracle's.

``kneebrace experiments --out DIR`` writes ``results.json`` and ``report.md`` with PNG figures.
The thesis's findings are treated as claims to check (:func:`check_claims`), not as numbers to
tune to: where one does not hold on our model, the report says so and why. The thesis's numbers
come from ``kneebrace/data/thesis_reference.csv`` (:mod:`kneebrace.reference`).

One topic per module:

* :mod:`kneebrace.experiments.registry`: :class:`Run`, :class:`Experiment` and the
  ``@EXPERIMENTS.add`` / ``@EXPERIMENTS.sweep`` registry (runs shared between experiments are
  simulated once);
* :mod:`kneebrace.experiments.chapter5`: every Chapter-5 experiment, registered in
  :data:`EXPERIMENTS` (adding a run or an experiment is one edit there);
* :mod:`kneebrace.experiments.runner`: the plan in a process pool, runs grouped by their
  oracle, :func:`run_experiments`;
* :mod:`kneebrace.experiments.chatter`: where the learned signal zig-zags, force steps;
* :mod:`kneebrace.experiments.claims`: the thesis's findings checked;
* :mod:`kneebrace.experiments.report`: ``report.md`` from the template and prose in
  ``kneebrace/data/experiments/``.

The names below are importable from ``kneebrace.experiments`` directly.
"""

from kneebrace.experiments.chapter5 import (
    EXPERIMENTS,
    GAMMAS,
    PERTURBATION,
    PRIORITIES,
    REPLICATES,
    SENSITIVITY_RUNS,
    SLEW_RATES_NMAX_PER_S,
    THESIS_SETTINGS,
    experiment_plan,
)
from kneebrace.experiments.chatter import chatter_metrics, ilc_alternation
from kneebrace.experiments.claims import check_claims, result_of
from kneebrace.experiments.registry import Experiment, ExperimentRegistry, Run
from kneebrace.experiments.report import write_report
from kneebrace.experiments.results import MEANINGFUL_ORACLE_PCT, RunResult, pct_of_oracle
from kneebrace.experiments.runner import run_experiments, run_plan

__all__ = [
    "EXPERIMENTS",
    "GAMMAS",
    "MEANINGFUL_ORACLE_PCT",
    "PERTURBATION",
    "PRIORITIES",
    "REPLICATES",
    "SENSITIVITY_RUNS",
    "SLEW_RATES_NMAX_PER_S",
    "THESIS_SETTINGS",
    "Experiment",
    "ExperimentRegistry",
    "Run",
    "RunResult",
    "chatter_metrics",
    "check_claims",
    "experiment_plan",
    "ilc_alternation",
    "pct_of_oracle",
    "result_of",
    "run_experiments",
    "run_plan",
    "write_report",
]
