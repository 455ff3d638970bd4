"""Where a study's chunks run: local worker processes (default) or a Dask cluster.

A study is split into chunks of patients (:func:`kneebrace.cohort.study.simulate_chunk`); a
chunk's table depends on its rows and the arms only, so the engine and the chunk size never
change the result (``tests/kneebrace/test_cohort_engine.py`` checks a 2-worker Dask
``LocalCluster`` against the local run). Dask (``distributed``, pure-Python wheels) is an
optional extra, ``pip install 'kneebrace[cluster]'``; ``docs/cohort.md`` says why Dask and not
Ray.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Final, Literal

import pandas as pd

from kneebrace.cohort.population import check_cohort
from kneebrace.cohort.study import StudyArm, simulate_chunk

__all__ = ["ENGINES", "Engine", "run_study"]

Engine = Literal["local", "dask"]
ENGINES: Final[tuple[Engine, ...]] = ("local", "dask")

#: Patients per chunk by default: small enough for a smooth progress bar and for both cores
#: to stay busy to the end, large enough that a chunk's fixed costs are small.
DEFAULT_CHUNK_PATIENTS: Final = 25

#: Called with (patients done, patients in all) after each chunk.
Progress = Callable[[int, int], None]


def _chunks(cohort: pd.DataFrame, size: int) -> list[pd.DataFrame]:
    return [cohort.iloc[i : i + size].reset_index(drop=True) for i in range(0, len(cohort), size)]


def run_study(
    cohort: pd.DataFrame,
    arms: Sequence[StudyArm],
    *,
    duration_s: float = 12.0,
    engine: Engine = "local",
    address: str | None = None,
    workers: int | None = None,
    chunk_patients: int | None = None,
    with_oracle: bool = True,
    progress: Progress | None = None,
) -> pd.DataFrame:
    """Every patient of ``cohort`` under every arm: the study table, rows in cohort order.

    Parameters
    ----------
    cohort, arms:
        Patients (:func:`kneebrace.cohort.draw_cohort`) and arms
        (:func:`kneebrace.cohort.controller_arms`).
    duration_s:
        Walking per run, s.
    engine:
        ``"local"``: worker processes on this machine; ``"dask"``: a Dask cluster, the one at
        ``address`` (``tcp://host:8786``) or, without one, a ``LocalCluster`` started here.
    address:
        The Dask scheduler (``engine="dask"`` only).
    workers:
        Local processes, or the workers of a started ``LocalCluster`` (default: CPU cores).
    chunk_patients:
        Patients per chunk (does not change the result; default: at most
        :data:`DEFAULT_CHUNK_PATIENTS`, at least four chunks per worker).
    with_oracle:
        Solve the oracle bound per patient (:func:`~kneebrace.cohort.study.simulate_chunk`).
    progress:
        Called after each chunk with (patients done, patients in all).
    """
    if engine not in ENGINES:
        raise ValueError(f"engine must be one of {', '.join(ENGINES)}, got {engine!r}")
    if address is not None and engine != "dask":
        raise ValueError("address applies to engine='dask'")
    rows = check_cohort(cohort)
    n_workers = max(1, workers or os.cpu_count() or 1)
    if chunk_patients is None:
        chunk_patients = max(1, min(DEFAULT_CHUNK_PATIENTS, -(-len(rows) // (4 * n_workers))))
    if chunk_patients < 1:
        raise ValueError(f"chunk_patients must be >= 1, got {chunk_patients}")
    chunks = _chunks(rows, chunk_patients)
    options = {"arms": tuple(arms), "duration_s": duration_s, "with_oracle": with_oracle}
    done = 0
    tables: dict[int, pd.DataFrame] = {}

    def finished(index: int, table: pd.DataFrame) -> None:
        nonlocal done
        tables[index] = table
        done += len(chunks[index])
        if progress is not None:
            progress(done, len(rows))

    if engine == "local" and n_workers == 1:
        for index, chunk in enumerate(chunks):
            finished(index, simulate_chunk(chunk, **options))  # type: ignore[arg-type]
    elif engine == "local":
        with ProcessPoolExecutor(max_workers=min(n_workers, len(chunks))) as pool:
            futures = {
                pool.submit(simulate_chunk, chunk, **options): i  # type: ignore[arg-type]
                for i, chunk in enumerate(chunks)
            }
            for future in as_completed(futures):
                finished(futures[future], future.result())
    else:
        _run_on_dask(chunks, options, address, n_workers, finished)
    return pd.concat([tables[i] for i in range(len(chunks))], ignore_index=True)


def _run_on_dask(
    chunks: list[pd.DataFrame],
    options: dict[str, object],
    address: str | None,
    n_workers: int,
    finished: Callable[[int, pd.DataFrame], None],
) -> None:
    from distributed import Client, LocalCluster, as_completed  # the optional [cluster] extra

    if address is None:
        cluster = LocalCluster(
            n_workers=n_workers, threads_per_worker=1, processes=True, dashboard_address=None
        )
        client = Client(cluster)
    else:
        cluster, client = None, Client(address)
    try:
        futures = [client.submit(simulate_chunk, chunk, **options, pure=False) for chunk in chunks]
        index = {future.key: i for i, future in enumerate(futures)}
        for future in as_completed(futures):
            finished(index[future.key], future.result())
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
