"""The Dask engine gives the local run's table, bit for bit, on a 2-worker LocalCluster."""

from __future__ import annotations

import pandas as pd
import pytest

from kneebrace.cohort import controller_arms, draw_cohort
from kneebrace.cohort.engine import run_study
from kneebrace.settings import BraceSettings


@pytest.mark.slow
def test_a_two_worker_dask_cluster_matches_the_local_run() -> None:
    from distributed import Client, LocalCluster

    cohort = draw_cohort(6, seed=21)
    arms = controller_arms(["thesis"]) + controller_arms(
        ["thesis"], settings=BraceSettings(priority_r=0.5, gamma_ap_n_per_mm=6.0)
    )
    options = {"duration_s": 3.0, "chunk_patients": 2}
    local = run_study(cohort, arms, engine="local", workers=1, **options)
    with (
        LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
        ) as cluster,
        Client(cluster) as client,
    ):
        assert len(client.scheduler_info()["workers"]) == 2
        seen: list[int] = []
        remote = run_study(
            cohort,
            arms,
            engine="dask",
            address=cluster.scheduler_address,
            progress=lambda done, total: seen.append(done),
            **options,
        )
    pd.testing.assert_frame_equal(remote, local)
    assert seen[-1] == 6 and len(seen) == 3
    assert remote["oracle_ap_pct"].notna().all()


def test_an_address_needs_the_dask_engine() -> None:
    with pytest.raises(ValueError, match="address applies"):
        run_study(draw_cohort(1, seed=0), controller_arms(["thesis"]), address="tcp://x:1")
