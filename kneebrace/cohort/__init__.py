"""Virtual cohorts: many simulated ACL-deficient patients, studies over them, per-patient tuning.

* :mod:`kneebrace.cohort.population`: the cohort table, drawn from stated distributions
  (``docs/cohort.md``) or read from an edited CSV;
* :mod:`kneebrace.cohort.virtual`: one row as knees, brace, inverse plant and walking;
* :mod:`kneebrace.cohort.study`: cohort x arms -> a tidy table, in chunks on the kernel;
* :mod:`kneebrace.cohort.engine`: where the chunks run (local processes or a Dask cluster);
* :mod:`kneebrace.cohort.report`: the study's plots and summary.
"""

from kneebrace.cohort.population import (
    COHORT_COLUMNS,
    CohortSpec,
    check_cohort,
    draw_cohort,
    read_cohort_csv,
    write_cohort_csv,
)
from kneebrace.cohort.study import RESULT_COLUMNS, StudyArm, controller_arms, simulate_chunk

__all__ = [
    "COHORT_COLUMNS",
    "RESULT_COLUMNS",
    "CohortSpec",
    "StudyArm",
    "check_cohort",
    "controller_arms",
    "draw_cohort",
    "read_cohort_csv",
    "simulate_chunk",
    "write_cohort_csv",
]
