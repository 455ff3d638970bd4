"""Reproduce the thesis's Chapter 5 experiments and compare with its published numbers.

The full run (``kneebrace experiments``) writes report.md, results.json and the figures of
Figs. 5.1-5.9. ``--fast`` runs two of the plan's runs (ILC only at 30 deg flexion and the
gait run, both at AP priority r = 1) and prints them beside the thesis's values, read from
``kneebrace/data/thesis_reference.csv``.

    python examples/03_reproduce_chapter5.py [--fast] [--out DIR]
"""

from __future__ import annotations

from _common import parse_args

from kneebrace.experiments import experiment_plan, run_experiments, run_plan
from kneebrace.reference import thesis_value

FAST_RUNS = ("ilc_only_r1", "gait_r1")


def main(argv: list[str] | None = None) -> dict[str, float]:
    args = parse_args(__doc__.splitlines()[0], argv)
    if not args.fast:
        run_experiments(args.out)
        print(f"report: {args.out / 'report.md'}")
        return {}
    plan = [run for run in experiment_plan() if run.key in FAST_RUNS]
    results = run_plan(plan, duration_s=12.0, workers=1, progress=False)
    ours: dict[str, float] = {}
    print(f"{'run':14s} {'DOF':3s} {'kneebrace':>10s} {'thesis':>8s}   (recovery, last 2 s)")
    for key in FAST_RUNS:
        window = results[key].summary["last_window"]
        value = float(window["recovery_ap_pct"])  # type: ignore[index]
        ours[key] = value
        print(f"{key:14s} AP  {value:9.1f} % {thesis_value('recovery_last_2s', key, 'ap'):7.1f} %")
    return ours


if __name__ == "__main__":
    main()
