"""``kneebrace cohort``: a virtual-cohort study, every patient under every arm, with a report.

The arms are every ``--controllers`` kind crossed with every value given to a settings flag
(``--priority 1 0.5`` runs each controller at both r). Writes into ``--out``: ``cohort.csv``
(the patients, editable and usable again with ``--cohort``), ``results.csv`` (the study table,
:data:`kneebrace.cohort.RESULT_COLUMNS`), ``summary.csv`` and the plots
(:mod:`kneebrace.cohort.report`), with a progress bar on standard error.
"""

from __future__ import annotations

import argparse
import itertools
import os
import time
from pathlib import Path

from tqdm import tqdm

from kneebrace.cohort import StudyArm, draw_cohort, read_cohort_csv, write_cohort_csv
from kneebrace.cohort.engine import ENGINES, run_study
from kneebrace.cohort.report import arm_summary, write_report
from kneebrace.commands import add_setting_flags
from kneebrace.settings import CONTROLLER_KINDS, BraceSettings, number_specs

__all__ = ["add_arguments", "arms_from_args", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    source = parser.add_mutually_exclusive_group()
    source.add_argument(
        "--patients", type=int, default=100, metavar="N", help="patients to draw (default 100)"
    )
    source.add_argument(
        "--cohort", type=Path, default=None, metavar="CSV", help="a cohort CSV instead"
    )
    parser.add_argument("--seed", type=int, default=0, help="cohort seed (default 0)")
    parser.add_argument(
        "--controllers",
        nargs="+",
        choices=CONTROLLER_KINDS,
        default=list(CONTROLLER_KINDS),
        help="controller kinds to compare (default: all)",
    )
    parser.add_argument(
        "--duration", type=float, default=12.0, metavar="S", help="walking per run (default 12 s)"
    )
    parser.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    parser.add_argument("--engine", choices=ENGINES, default="local")
    parser.add_argument(
        "--address", default=None, help="Dask scheduler address (default: start a LocalCluster)"
    )
    parser.add_argument(
        "--workers", type=int, default=None, help="processes or Dask workers (default: cores)"
    )
    parser.add_argument(
        "--no-oracle", dest="oracle", action="store_false", help="skip the oracle bound"
    )
    settings = parser.add_argument_group("settings (each value given makes arms)")
    add_setting_flags(settings, many=True)


def arms_from_args(args: argparse.Namespace) -> tuple[StudyArm, ...]:
    """Every controller crossed with every combination of the given settings values."""
    given = {n: getattr(args, n) for n in number_specs() if getattr(args, n, None) is not None}
    arms = []
    for controller in dict.fromkeys(args.controllers):
        for values in itertools.product(*given.values()):
            changes = dict(zip(given, values, strict=True))
            settings = BraceSettings(controller=controller, **changes)
            label = " ".join(f"{number_specs()[n].cli_flag[2:]}={v:g}" for n, v in changes.items())
            arms.append(StudyArm(f"{controller} {label}".strip(), settings))
    return tuple(arms)


def run(args: argparse.Namespace) -> int:
    cohort = (
        read_cohort_csv(args.cohort)
        if args.cohort is not None
        else draw_cohort(args.patients, seed=args.seed)
    )
    arms = arms_from_args(args)
    args.out.mkdir(parents=True, exist_ok=True)
    write_cohort_csv(cohort, args.out / "cohort.csv")
    start = time.perf_counter()
    with tqdm(total=len(cohort), unit="patient", desc="cohort") as bar:

        def progress(done: int, total: int) -> None:
            bar.update(done - bar.n)

        table = run_study(
            cohort,
            arms,
            duration_s=args.duration,
            engine=args.engine,
            address=args.address,
            workers=args.workers,
            with_oracle=args.oracle,
            progress=progress,
        )
    seconds = time.perf_counter() - start
    write_report(table, args.out)
    load = ", ".join(f"{v:.2f}" for v in os.getloadavg())
    print(
        f"{len(cohort)} patients x {len(arms)} arms x {args.duration:g} s in {seconds:.1f} s "
        f"(engine {args.engine}, load average {load}); written to {args.out}"
    )
    print(arm_summary(table).to_string(index=False))
    return 0
