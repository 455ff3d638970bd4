"""One patient, one loop, everywhere: REST, the CLI on the profile's export, and a dashboard
session run the same numbers (issue "one patient, one closed loop").

For each profile the REST simulation's summary and series, ``kneebrace simulate --profile
<export> --json`` and a dashboard session stepped over the same samples must agree to 1e-9 in
recovery (every window and every gait cycle) and in the PAM forces.
"""

from __future__ import annotations

import io
import json
from typing import Any

import numpy as np
import pytest

from app.dashboard.session import DashboardSession, PatientContext
from app.schemas import ProfileData
from app.security import Principal
from app.services import datasets as ds
from kneebrace.cli import main as cli
from kneebrace.gait import normative_gait
from tests.app.conftest import World
from tests.app.test_uploads import LAXITY

WRITE = "A:read-write"
DURATION_S = 3.3  # three strides: learning shows, and CI stays quick
TOLERANCE = 1e-9


def _deficient_ap_csv() -> bytes:
    """The cadaver's injured-knee AP table with 15 % more anterior laxity: another patient."""
    import pandas as pd

    table = pd.read_csv(LAXITY / "acl_deficient_ap.csv")
    anterior = table["ap_displacement_mm"] > 0
    table.loc[anterior, "ap_displacement_mm"] *= 1.15
    return table.to_csv(index=False).encode()


def _gait_csv() -> bytes:
    buffer = io.StringIO()
    gait = normative_gait(duration_s=4.4, body_weight_kg=70.0, stride_time_s=1.1, rate_hz=100.0)
    gait.write_csv(buffer)
    return buffer.getvalue().encode()


#: name -> (profile fields, uploads as (path, query, content))
PROFILES: dict[str, tuple[dict[str, Any], list[tuple[str, bytes]]]] = {
    "default": ({}, []),
    "uploaded deficient laxity": (
        {},
        [("laxity/deficient/ap?file_name=knee_ap.csv", _deficient_ap_csv())],
    ),
    "uploaded gait": (
        {"body_weight_kg": 70.0},
        [("gait?format=csv&file_name=walk.csv", _gait_csv())],
    ),
    "tuned settings": (
        {
            "knee_side": "left",
            "settings": {
                "priority_r": 0.4,
                "gamma_ap_n_per_mm": 6.0,
                "gamma_ie_n_per_deg": 2.0,
                "slew_rate_n_per_s": 640.0,
                "f_max_n": 60.0,
            },
        },
        [],
    ),
}


def _create(world: World, code: str, fields: dict[str, Any], uploads: list[tuple[str, bytes]]):
    headers = world.key_headers(WRITE)
    created = world.client.post(
        "/api/patients", json={"code": code, "profile": fields}, headers=headers
    )
    assert created.status_code == 201, created.text
    etag = created.json()["etag"]
    for path, content in uploads:
        up = world.client.put(
            f"/api/patients/{code}/{path}",
            content=content,
            headers=headers | {"If-Match": etag, "Content-Type": "text/csv"},
        )
        assert up.status_code == 200, up.text
        etag = up.json()["patient"]["etag"]


def _recoveries(summary: dict[str, Any]) -> np.ndarray:
    """Every recovery a summary states, in a fixed order (None as NaN)."""
    values = [
        summary[w][f"recovery_{d}_pct"]
        for w in ("last_window", "first_window")
        for d in ("ap", "ie")
    ]
    for cycle in summary["per_cycle"]:
        values += [cycle["recovery_ap_pct"], cycle["recovery_ie_pct"]]
    return np.array([np.nan if v is None else v for v in values], dtype=float)


@pytest.mark.parametrize("name", list(PROFILES))
def test_rest_cli_and_dashboard_run_the_same_patient_the_same_way(
    sqlite_world: World, tmp_path, capsys, name: str
) -> None:
    world = sqlite_world
    code = "P-" + str(list(PROFILES).index(name) + 1)
    fields, uploads = PROFILES[name]
    _create(world, code, fields, uploads)
    headers = world.key_headers(WRITE)

    # 1. REST: a synchronous simulation of the stored profile, left at its defaults but length.
    rest = world.client.post(
        f"/api/patients/{code}/simulations", json={"duration_s": DURATION_S}, headers=headers
    )
    assert rest.status_code == 200, rest.text
    rest_summary, rest_series = rest.json()["summary"], rest.json()["series"]

    # 2. The CLI on the profile's export, as a researcher reproduces a clinic's run.
    export = world.client.get(f"/api/patients/{code}/export", headers=headers)
    assert export.status_code == 200
    path = tmp_path / "export.json"
    path.write_text(export.text)
    capsys.readouterr()
    assert cli(["simulate", "--profile", str(path), "--duration", str(DURATION_S), "--json"]) == 0
    cli_summary = json.loads(capsys.readouterr().out)

    # 3. A dashboard session of the same stored patient, stepped over the same samples.
    profiles = world.app.state.profiles
    principal = Principal(None, world.clinic_ids["A"], "clinician", "apikey", "read-write", "t")
    stored = profiles.get_profile(principal, code)
    profile = ProfileData.model_validate(stored["profile"])
    files = profiles.stored_files(principal, list(ds.referenced_files(profile)))
    session = DashboardSession(PatientContext(code, profile, files, stored=True))
    total = int(round(DURATION_S * 1000)) + 1
    batches = [session.advance(k) for k in (1, 499, 1000, 37, total - 1537)]
    live = {
        key: np.concatenate([getattr(b, key) for b in batches])
        for key in ("f_medial_n", "f_lateral_n", "time_s")
    }
    assert live["time_s"].size == total

    # The same run: every recovery the summaries state, and the forces sample by sample.
    assert rest_summary["settings"] == cli_summary["settings"]
    assert rest_summary["sources"] == cli_summary["sources"]
    rest_rec, cli_rec = _recoveries(rest_summary), _recoveries(cli_summary)
    assert np.array_equal(np.isnan(rest_rec), np.isnan(cli_rec))
    assert np.nanmax(np.abs(rest_rec - cli_rec)) <= TOLERANCE
    step = int(np.ceil(total / 2000))
    for ours, theirs in (("f_medial_n", "medial_n"), ("f_lateral_n", "lateral_n")):
        rest_forces = np.asarray(rest_series[theirs], dtype=float)
        assert np.abs(live[ours][::step] - rest_forces).max() <= TOLERANCE, ours
    cli_peaks = cli_summary["peak_force_n"]
    assert abs(cli_peaks["medial"] - live["f_medial_n"].max()) <= TOLERANCE
    assert abs(cli_peaks["lateral"] - live["f_lateral_n"].max()) <= TOLERANCE
    dashboard_cycles = session.recovery_table()
    for row, rest_row in zip(dashboard_cycles, rest_summary["per_cycle"], strict=False):
        for dof in ("ap", "ie"):
            ours, theirs = row[f"{dof}_recovery_pct"], rest_row[f"recovery_{dof}_pct"]
            assert (ours is None) == (theirs is None)
            if ours is not None:
                assert abs(ours - theirs) <= TOLERANCE
    assert len(dashboard_cycles) == len(rest_summary["per_cycle"]) - 1  # the last is in progress
    force_gap = max(
        float(np.abs(live[o][::step] - np.asarray(rest_series[t], dtype=float)).max())
        for o, t in (("f_medial_n", "medial_n"), ("f_lateral_n", "lateral_n"))
    )
    cycle_gap = max(
        (
            abs(row[f"{d}_recovery_pct"] - rest_row[f"recovery_{d}_pct"])
            for row, rest_row in zip(dashboard_cycles, rest_summary["per_cycle"], strict=False)
            for d in ("ap", "ie")
            if row[f"{d}_recovery_pct"] is not None
        ),
        default=0.0,
    )
    print(
        f"\n{name}: REST vs CLI recovery max |diff| {np.nanmax(np.abs(rest_rec - cli_rec)):.1e} pp;"
        f" REST vs dashboard forces max |diff| {force_gap:.1e} N, per-cycle recovery"
        f" {cycle_gap:.1e} pp; AP recovery last 2 s "
        f"{rest_summary['last_window']['recovery_ap_pct']:.2f} %"
    )
    assert live["f_medial_n"].max() > 1.0  # the brace pulls: no trivial agreement of zeros
