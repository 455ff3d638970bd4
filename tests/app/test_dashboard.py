"""Dashboard session logic, loop, mesh build and proxy guards, without a browser."""

from __future__ import annotations

import asyncio
import contextlib
import io
import json
import socket
import threading
import time
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import pypdf
import pytest
from starlette.requests import Request as StarletteRequest

from app.dashboard.loop import SessionLoop
from app.dashboard.session import (
    NUMBER_SETTINGS,
    DashboardSession,
    PatientContext,
    SessionRefused,
    SettingRefused,
)
from app.schemas import ProfileData, SettingsModel
from kneebrace.loop import ClosedLoop, SensorReadings
from kneebrace.patient import sha256_hex
from tests.utils import assert_close

REPO = Path(__file__).resolve().parents[2]


def _context(
    *, body_weight_kg: float = 87.5, knee_side: str = "right", **settings: Any
) -> PatientContext:
    profile = ProfileData(
        body_weight_kg=body_weight_kg,
        knee_side=knee_side,  # type: ignore[arg-type]
        settings=SettingsModel(**settings),
    )
    return PatientContext(patient_code="P-1", profile=profile)


def _session(**settings: Any) -> DashboardSession:
    return DashboardSession(_context(**settings))


class FakeStore:
    """The profile service as a tab sees it: checks run, files and saves recorded."""

    def __init__(self) -> None:
        self.files: dict[str, bytes] = {}
        self.saved: list[ProfileData] = []

    def store_upload(self, kind: str, content: bytes, file_name: str, check: Any) -> Any:
        check(content, file_name)
        self.files[sha256_hex(content)] = content
        return sha256_hex(content), datetime(2026, 12, 18, tzinfo=UTC)

    def save(self, profile: ProfileData) -> list[dict[str, Any]]:
        from app.services.profiles import diff_profiles

        before = (self.saved[-1] if self.saved else ProfileData()).model_dump(mode="json")
        changes = diff_profiles(before, profile.model_dump(mode="json"))
        if changes:
            self.saved.append(profile)
        return changes


def _learned_ap(session: DashboardSession) -> np.ndarray:
    """The learned AP signal the session's loop plays (ILC memory, N)."""
    return session.run.loop.learned_signal_n()[0]


# ------------------------------------------------------------------------- settings
def test_browser_values_are_clamped_and_validated() -> None:
    session = _session()
    assert session.set_value("gamma_ap_n_per_mm", 1e9) == NUMBER_SETTINGS["gamma_ap_n_per_mm"].high
    assert session.set_value("priority_r", -3) == 0.0
    assert session.run.settings.priority_r == 0.0
    with pytest.raises(ValueError):
        session.set_value("gamma_ie_n_per_deg", float("nan"))
    with pytest.raises(ValueError):
        session.set_value("f_max_n", True)
    with pytest.raises(ValueError):
        session.set_value("f_max_n", "80")
    with pytest.raises(ValueError):
        session.set_value("inverse_plant", 1)
    with pytest.raises(KeyError):
        session.set_value("__class__", 1.0)
    assert session.run.settings.gamma_ie_n_per_deg == 1.0  # refused values change nothing


def test_stored_settings_are_what_runs() -> None:
    session = _session(gamma_ap_n_per_mm=20.0, priority_r=0.25, inverse_plant=False)
    assert session.run.loop.settings == session.run.settings
    assert session.run.settings.gamma_ap_n_per_mm == 20.0
    assert session.run.settings.priority_r == 0.25
    assert session.run.settings.inverse_plant is False
    assert session.run.loop.supervisor.limits.rise_rate_n_per_s == 1280.0


def test_every_range_the_gui_offers_is_the_engines_and_the_schemas() -> None:
    """One range per setting: the slider's ends are accepted by the REST schema, the engine's
    settings type and a live run, and one step beyond is refused by all of them."""
    from kneebrace.settings import number_specs

    for name, spec in number_specs().items():
        assert NUMBER_SETTINGS[name] is spec
        for end in (spec.low, spec.high):
            session = _session(**{name: end})
            assert session.run.settings.to_dict()[name] == end
        for beyond in (spec.low - spec.step, spec.high + spec.step):
            with pytest.raises(ValueError, match=name):
                SettingsModel(**{name: beyond})
            assert _session().set_value(name, beyond) in (spec.low, spec.high)  # clamped


def test_moving_r_changes_the_allocation_at_the_next_sample() -> None:
    # f_max = 5 N saturates the PAMs, so the handler's r decides the split (Sec. 4.5.1).
    a, b = _session(f_max_n=5.0), _session(f_max_n=5.0)
    for session in (a, b):
        session.set_value("slew_rate_n_per_s", 5120.0)
        for _ in range(40):
            session.advance(33)
    assert a.latest is not None and b.latest is not None
    assert_close(a.latest.f_medial_n, b.latest.f_medial_n)  # deterministic twins
    b.set_value("priority_r", 0.0)
    batch_a, batch_b = a.advance(200), b.advance(200)
    diff_a = batch_a.f_medial_n - batch_a.f_lateral_n
    diff_b = batch_b.f_medial_n - batch_b.f_lateral_n
    assert np.max(np.abs(diff_a - diff_b)) > 0.5


def test_gain_controls_learning_and_reset_learning_forgets() -> None:
    # The thesis controller's gains (the phase-learning controller's speed: test_phase_learning).
    learning = _session(controller="thesis", inverse_plant=False)
    frozen = _session(
        controller="thesis", inverse_plant=False, gamma_ap_n_per_mm=0.0, gamma_ie_n_per_deg=0.0
    )
    for _ in range(40):
        learning.advance(33)
        frozen.advance(33)
    # No gain, no inverse plant: the PAMs never pull and the braced knee is the deficient one.
    assert frozen.latest is not None
    assert_close(frozen.latest.f_medial_n, 0.0)
    assert_close(frozen.latest.braced_ap_mm, frozen.latest.deficient_ap_mm, atol=1e-6)
    assert_close(_learned_ap(frozen), 0.0)
    loop = learning.run.loop
    assert np.abs(_learned_ap(learning)).max() > 1.0
    learned = _learned_ap(learning)
    learning.set_value("gamma_ap_n_per_mm", 2.0)  # a setting change keeps the learned signal
    assert learning.run.loop is loop and loop.settings.gamma_ap_n_per_mm == 2.0
    assert_close(_learned_ap(learning), learned)
    learning.reset_learning()
    assert_close(_learned_ap(learning), 0.0)
    # The ILC's iteration stays one gait cycle: its phase follows the gait after the reset.
    phases = loop.controller_state.ilc_phase[0]
    assert phases[0] == phases[1] == learning.run.phase != 0


def test_session_steps_exactly_like_the_batch_run_of_its_patient() -> None:
    from kneebrace.simulation import simulate_patient

    session = _session(priority_r=0.5, slew_rate_n_per_s=640.0, gamma_ie_n_per_deg=2.0)
    n = 3 * session.run.cycle_data.n_samples + 1
    batch = session.advance(n)
    result = simulate_patient(
        session.patient, session.run.settings, duration_s=(n - 1) / 1000.0, with_oracle=False
    )
    series = result.series
    for ours, theirs in (
        ("braced_ap_mm", "braced_ap_mm"),
        ("braced_ie_deg", "braced_ie_deg"),
        ("f_medial_n", "medial_n"),
        ("f_lateral_n", "lateral_n"),
        ("intact_ap_mm", "intact_ap_mm"),
    ):
        assert_close(getattr(batch, ours), series[theirs].to_numpy(), atol=1e-9, err_msg=ours)
    assert batch.f_medial_n.max() > 1.0  # the controller pulls: not a trivial zero match


def test_learning_raises_ap_recovery_over_cycles() -> None:
    # The thesis controller: its inverse plant alone against it with the ILC.
    learning = _session(controller="thesis", slew_rate_n_per_s=5120.0)
    fixed = _session(
        controller="thesis", slew_rate_n_per_s=5120.0, gamma_ap_n_per_mm=0.0, gamma_ie_n_per_deg=0.0
    )
    cycle_samples = learning.run.cycle_data.n_samples
    for session in (learning, fixed):
        for _ in range(5):
            session.advance(cycle_samples)
        session.advance(1)
    table = learning.recovery_table()
    baseline = fixed.recovery_table()
    assert [row["cycle"] for row in table] == [0, 1, 2, 3, 4]
    ap = [row["ap_recovery_pct"] for row in table]
    # The inverse plant alone gives a fixed recovery every cycle; the ILC adds to it (Eq. 4.3).
    assert_close([row["ap_recovery_pct"] for row in baseline[1:]], baseline[1]["ap_recovery_pct"])
    assert all(b > a for a, b in zip(ap, ap[1:], strict=False))  # type: ignore[operator]
    assert ap[-1] > baseline[-1]["ap_recovery_pct"] + 10.0  # type: ignore[operator]
    state = learning.state_dict()
    assert state["cycle"] == 5
    assert state["latest_recovery"]["cycle"] == 4
    json.dumps(state)


# --------------------------------------------------------------------------- safety
def test_every_force_of_the_session_passes_the_supervisor() -> None:
    """The session steps the compiled loop, whose PAMs take the supervisor's command of each
    sample and nothing else (docs/safety.md): one command per sample, the delivered force is
    the supervised one (same slew, the 80 N rating above f_max), and a command the PAMs did
    not take (issued outside the loop) stops the loop before any PAM moves."""
    from kneebrace.safety import UnsupervisedCommandError

    session = _session(slew_rate_n_per_s=5120.0)
    supervisor = session.run.loop.supervisor
    batch = session.advance(250)
    for _ in range(50):
        one = session.advance(1)
        status = supervisor.status()
        assert (status["medial_n"], status["lateral_n"]) == (one.f_medial_n[0], one.f_lateral_n[0])
    assert supervisor.sample_count == 300
    assert batch.f_medial_n.max() > 1.0  # the controller is actually pulling
    delivered = session.run.loop.delivered_n
    supervisor.step(80.0, 80.0, None)  # a command that did not come through the loop
    with pytest.raises(UnsupervisedCommandError):
        session.advance(1)
    assert session.run.loop.delivered_n == delivered


def _nan_sensor(first_sample: int, n: int) -> SensorReadings:
    return SensorReadings(ap_offset_mm=float("nan"))  # the AP sensor returns garbage


def test_nan_sensor_latches_a_fault_ramps_to_zero_and_needs_a_valid_reset() -> None:
    session = _session()
    loop: ClosedLoop = session.run.loop
    perfect = loop.sensor
    before = session.advance(500)
    assert max(before.f_medial_n.max(), before.f_lateral_n.max()) > 1.0
    loop.sensor = _nan_sensor
    batch = session.advance(200)  # 1280 N/s ramp: 80 N reach 0 within 62.5 ms
    assert_close(batch.f_medial_n[-100:], 0.0)
    assert_close(batch.f_lateral_n[-100:], 0.0)
    state = session.state_dict()
    assert state["fault"]["kind"] == "non_finite_measurement"
    kinds = [e["kind"] for e in session.fault_log() if e["severity"] == "fault"]
    assert kinds == ["non_finite_measurement"]  # logged once, not every sample
    json.dumps(session.fault_log(), allow_nan=False)
    assert not session.reset()  # a simulation reset must not clear the fault
    assert not session.reset_fault()  # the sensor still gives NaN
    loop.sensor = perfect
    session.advance(1)
    assert session.reset_fault()
    assert session.state_dict()["fault"] is None
    after = session.advance(600)
    assert max(after.f_medial_n.max(), after.f_lateral_n.max()) > 1.0  # the brace pulls again
    assert session.reset() and session.run.loop.supervisor.fault_log() == []
    assert any(e["kind"] == "non_finite_measurement" for e in session.fault_log())  # archived


def test_profile_soft_limits_reach_the_supervisor_and_restrain() -> None:
    rows = [{"flexion_deg": 0.0, "max_anterior_ap_mm": 0.0, "max_internal_ie_deg": None}]
    limited = DashboardSession(
        _context(
            knee_side="left",
            body_weight_kg=70.0,
            controller="thesis",  # its gains at zero: no controller force at all
            priority_r=0.5,
            gamma_ap_n_per_mm=0.0,
            gamma_ie_n_per_deg=0.0,
            soft_limits=rows,
        )
    )
    limits = limited.run.loop.supervisor.limits
    assert limits.soft_limits is not None and limits.soft_limits.max_ap_mm_at(45.0) == 0.0
    assert limited.run.settings.priority_r == 0.5 and limited.patient.body_weight_kg == 70.0
    assert limited.run.geometry.knee_side == "left"
    free = DashboardSession(_context(body_weight_kg=70.0, controller="thesis"))
    for session in (limited, free):
        session.set_value("inverse_plant", False)
        session.set_value("gamma_ap_n_per_mm", 0.0)
        session.set_value("gamma_ie_n_per_deg", 0.0)
    a, b = limited.advance(1100), free.advance(1100)
    assert_close(b.f_medial_n, 0.0)  # no controller force at all without the limit
    # Past the 0 mm anterior limit the supervisor adds posterior pull on both PAMs (Sec. 2.4.2).
    assert a.f_medial_n.max() > 5.0
    assert np.mean(a.braced_ap_mm) < np.mean(b.braced_ap_mm) - 0.5


def test_a_heavy_patient_runs_extrapolated_and_only_the_hard_limit_is_refused() -> None:
    session = _session()
    cycle = session.run.cycle_data
    # 200 kg: the normative gait's -914 N posterior peak is beyond the +-800 N hard limit.
    with pytest.raises(SettingRefused, match=r"hard limit.*fit up to 175\.\d kg|hard limit"):
        session.set_value("body_weight_kg", 200.0)
    assert session.patient.body_weight_kg == 87.5
    assert session.run.cycle_data is cycle
    assert session.fault_log()[-1]["kind"] == "setting_refused"
    # 110 kg leaves the thesis's +-400 N range: it runs, extrapolated and counted.
    assert session.set_value("body_weight_kg", 110.0) == 110.0
    assert_close(session.run.cycle_data.ap_force_n.min(), cycle.ap_force_n.min() * 110.0 / 87.5)
    session.advance(2 * cycle.stride_samples)
    last = session.state_dict()["extrapolation"]["last_step"]
    assert last["samples"] == cycle.stride_samples
    assert 0 < last["extrapolated_pct"] < 100 and last["beyond_thesis_range_pct"] > 0
    assert last["notice"].startswith("outside the measured cadaver range: ")
    summary = session.summary()
    assert summary["extrapolation"]["session"]["samples"] == 2 * cycle.stride_samples
    # The clinical report says it too, for the session and the last step.
    page = pypdf.PdfReader(io.BytesIO(session.export_pdf())).pages[0].extract_text()
    assert "Knee model" in page and page.count("outside the measured cadaver range:") == 2
    with zipfile.ZipFile(io.BytesIO(session.export_report())) as raw:
        assert json.loads(raw.read("summary.json"))["extrapolation"] == summary["extrapolation"]
        assert "extrapolated" in raw.read("timeseries.csv").decode().splitlines()[0]
    assert session.set_value("body_weight_kg", 60.0) == 60.0  # lighter is fine: loads rescale
    # A stored profile beyond the hard limit is refused loudly, with the reason; 120 kg runs.
    with pytest.raises(SessionRefused, match="hard limit"):
        DashboardSession(_context(body_weight_kg=250.0))
    assert DashboardSession(_context(body_weight_kg=120.0)).patient.body_weight_kg == 120.0


def test_slew_setting_limits_the_force_rate_from_the_next_sample() -> None:
    slow, fast = _session(), _session()
    for session in (slow, fast):
        session.advance(200)
    assert slow.latest is not None
    previous = (slow.latest.f_medial_n[-1], slow.latest.f_lateral_n[-1])
    slow.set_value("slew_rate_n_per_s", 80.0)
    a, b = slow.advance(1100), fast.advance(1100)
    for start, forces in zip(previous, (a.f_medial_n, a.f_lateral_n), strict=True):
        assert np.max(np.abs(np.diff(np.concatenate([[start], forces])))) <= 0.08 + 1e-9
    steps_fast = np.abs(np.diff(b.f_medial_n)).max(initial=0.0)
    assert steps_fast > 0.5  # the default 1280 N/s lets the controller move faster


def test_drawing_mirrors_a_left_knee_and_rotates_internally_about_the_long_axis() -> None:
    right = _session().run
    left = DashboardSession(_context(knee_side="left")).run
    # Body frame y points to the subject's left: medial for a right knee, lateral for a left.
    (femur_r, _), _ = right.pam_endpoints_mm(0.0, 0.0, 0.0)
    (femur_l, _), _ = left.pam_endpoints_mm(0.0, 0.0, 0.0)
    assert femur_r[1] > 0 > femur_l[1]
    # Internal rotation turns the tibia's anterior surface towards medial (kneebrace.geometry).
    rot_r, _ = right.tibia_pose(0.0, 0.0, 10.0)
    rot_l, _ = left.tibia_pose(0.0, 0.0, 10.0)
    assert_close(rot_r[:, 0], [np.cos(np.radians(10)), np.sin(np.radians(10)), 0.0])
    assert_close(rot_l[:, 0], [np.cos(np.radians(10)), -np.sin(np.radians(10)), 0.0])


# -------------------------------------------------------------------------- uploads
GOOD_LAXITY = b"""flexion_deg,ap_force_n,ap_displacement_mm
0,-100,-3
0,0,0
0,100,9
90,-100,8
90,0,13
90,100,30
"""


def test_invalid_laxity_upload_is_refused_with_row_and_column_and_changes_nothing() -> None:
    store = FakeStore()
    session = DashboardSession(_context(), store=store)
    session.advance(100)
    plant = session.run.plant
    before = session.state_dict()
    bad = GOOD_LAXITY.replace(b"90,0,13", b"90,zero,13").replace(b"0,100,9", b"0,900,9")
    problems = session.upload_laxity("mine.csv", bad)
    where = {(p.row, p.column) for p in problems}
    assert (5, "ap_force_n") in where  # the non-number
    assert (3, "ap_force_n") in where  # 900 N is outside the operating range
    assert all(p.file == "mine.csv" for p in problems)
    assert session.run.plant is plant and session.run.loop.plant is plant
    assert session.state_dict()["sources"] == before["sources"]
    assert session.upload_laxity("x.csv", b"a,b\n1,2\n")
    assert session.upload_laxity("big.csv", b"0" * 2_000_000)[0].reason.startswith("file larger")
    assert store.files == {}  # nothing refused was stored


def test_valid_laxity_upload_is_stored_runs_keeps_learning_and_saves_exactly_that() -> None:
    store = FakeStore()
    session = DashboardSession(PatientContext("P-1", ProfileData(), stored=True), store=store)
    for _ in range(40):
        session.advance(33)
    learned = _learned_ap(session)
    assert session.upload_laxity("mine.csv", GOOD_LAXITY) == []
    assert sha256_hex(GOOD_LAXITY) in store.files  # stored by the service, not only in the tab
    source = session.state_dict()["sources"]["deficient_ap"]
    assert source["name"] == "mine.csv" and source["shown_as"] == "mine.csv, uploaded 2026-12-18"
    assert_close(_learned_ap(session), learned)
    assert session.run.loop.plant is session.run.plant  # the loop runs the new knee
    # The refitted curve is what the plant now uses; the upload says 100 N -> 9 mm at 0 deg,
    # the cadaver deficient knee 6.6 mm at 72.7 N (data README).
    knee = session.run.plant.deficient
    assert_close(knee.ap_displacement_mm(100.0, 0.0), 9.0, atol=0.5)
    assert_close(knee.ap_displacement_mm(100.0, 90.0), 30.0, atol=1.0)
    message = session.save()
    assert "laxity.deficient.ap" in message and "mine.csv" in message
    saved = store.saved[-1]
    assert saved.laxity.deficient.ap.sha256 == sha256_hex(GOOD_LAXITY)  # type: ignore[union-attr]
    assert session.save().startswith("Nothing to save")  # a second save changes nothing
    assert len(store.saved) == 1


def test_gait_upload_validates_and_switches() -> None:
    session = _session()
    rows = ["time_s,flexion_deg,ap_force_pct_bw,ie_torque_pct_bw_m"]
    rows += [f"{t / 100:.2f},{30 + 20 * np.sin(t / 10):.3f},5,0.1" for t in range(100)]
    good = ("\n".join(rows) + "\n").encode()
    bad = good.replace(b"0.05,", b"0.05x,", 1)
    problems = session.upload_gait("g.csv", bad)
    assert problems and problems[0].column == "time_s" and problems[0].row == 6
    assert session.upload_gait("g.csv", good) == []
    assert session.state_dict()["gait"] == "g.csv"
    batch = session.advance(10)
    weight_n = session.patient.body_weight_kg * 9.81
    assert_close(batch.ap_force_n, 0.05 * weight_n)
    assert session.use_default_gait() == [] and session.gait == "normative level walking"
    assert session.use_uploaded_gait() == [] and session.gait == "g.csv"


def test_a_12_s_gait_csv_and_a_one_stride_motion_file_run_in_the_dashboard() -> None:
    """What REST accepts the dashboard accepts: the 12 s CSV that `kneebrace gait` writes, an
    OpenSim one-stride .mot and a one-stride C3D with both knees (the patient's side chosen)."""
    from kneebrace.gait import normative_gait
    from tests.c3d_files import one_stride_c3d
    from tests.kneebrace.test_one_loop import _one_stride_mot

    session = _session()
    buffer = io.StringIO()
    normative_gait(duration_s=12.0).write_csv(buffer)
    assert session.upload_gait("gait.csv", buffer.getvalue().encode()) == []
    assert session.run.cycle_data.n_strides == 10
    assert session.upload_gait("normal_gait.mot", _one_stride_mot(-1.0), side="left") == []
    assert "left knee" in session.run.cycle_data.details
    assert session.run.cycle_data.stride_samples == 1000
    assert session.upload_gait("lab.c3d", one_stride_c3d(), side="left") == []
    assert session.run.cycle_data.details == "C3D, left knee angles, normative loads"
    assert session.upload_gait("bad.c3d", b"x")[0].reason.startswith("not a readable C3D")
    assert session.upload_gait("gait.txt", b"x")[0].reason.startswith("unknown gait file type")


# ----------------------------------------------------------------- loop and report
def test_loop_tick_advances_speed_times_real_time_and_pauses() -> None:
    session = _session()
    pushes: list[int] = []
    loop = SessionLoop(session, lambda: pushes.append(1), push_rate_hz=30.0)
    assert sum(loop.tick() for _ in range(30)) == 1000  # 1 s of 1 kHz at 1x
    session.set_value("speed", 2.0)
    assert sum(loop.tick() for _ in range(30)) == 2000
    session.pause()
    assert loop.tick() == 0 and len(pushes) == 61
    session.resume()
    assert loop.tick() == 67 or loop.tick() >= 66


def test_loop_thread_runs_and_stops() -> None:
    session = _session()
    loop = SessionLoop(session, lambda: None, push_rate_hz=30.0)
    loop.start()
    deadline = time.monotonic() + 10.0
    while loop.stats.samples < 100 and time.monotonic() < deadline:
        time.sleep(0.02)
    loop.stop()
    assert not loop.running and loop.error is None
    assert loop.stats.samples >= 100


def _wait_until(predicate: object, timeout_s: float = 20.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate() and time.monotonic() < deadline:  # type: ignore[operator]
        time.sleep(0.01)
    assert predicate(), "condition not met in time"  # type: ignore[operator]


def test_one_scheduler_steps_every_tab_round_robin_on_one_thread() -> None:
    from app.dashboard.loop import LoopScheduler

    scheduler = LoopScheduler(push_rate_hz=30.0)
    threads: dict[int, set[int]] = {0: set(), 1: set(), 2: set()}

    def recorder(i: int) -> Callable[[], None]:
        return lambda: threads[i].add(threading.get_ident())

    def broken_push() -> None:
        raise ZeroDivisionError("a broken view")

    loops = [
        SessionLoop(_session(), recorder(i), push_rate_hz=30.0, scheduler=scheduler)
        for i in range(3)
    ]
    broken = SessionLoop(_session(), broken_push, scheduler=scheduler)
    try:
        for loop in (*loops, broken):
            loop.start()
        _wait_until(lambda: all(loop.stats.pushes >= 5 for loop in loops))
        (thread,) = set().union(*threads.values())  # one thread for every tab
        assert thread != threading.get_ident()
        # The broken tab stopped with its error logged; the others go on.
        assert isinstance(broken.error, ZeroDivisionError) and not broken.running
        assert broken.session.fault_log()[-1]["kind"] == "loop_stopped"
        assert all(loop.running for loop in loops)
        # Round-robin: tabs are visited equally often (within the round in progress).
        pushes = [loop.stats.pushes for loop in loops]
        assert max(pushes) - min(pushes) <= 1
        # After stop() returns a tab is never visited again.
        loops[0].stop()
        stopped_at, rounds = loops[0].stats.pushes, scheduler.rounds
        _wait_until(lambda: scheduler.rounds >= rounds + 3)
        assert loops[0].stats.pushes == stopped_at and not loops[0].running
        assert loops[1].stats.pushes > stopped_at
    finally:
        scheduler.stop()
    assert not scheduler.alive


def test_a_busy_session_is_skipped_not_waited_for_and_owes_no_burst() -> None:
    session = _session()
    loop = SessionLoop(session, lambda: None, push_rate_hz=30.0)
    held, release = threading.Event(), threading.Event()

    def hold() -> None:
        with session.run.lock:  # what applying a change does while it runs
            held.set()
            release.wait(10)

    holder = threading.Thread(target=hold)
    holder.start()
    held.wait(10)
    try:
        assert loop.tick() == 0 and loop.stats.skipped == 1 and loop.stats.pushes == 1
    finally:
        release.set()
        holder.join(10)
    # The skipped round's samples are dropped (simulated time slips), not stepped in a burst.
    assert loop.tick() in (33, 34)
    assert session.run.sample_index == loop.stats.samples


def test_a_fast_tab_gets_its_extra_samples_only_within_its_budget() -> None:
    session = _session()
    session.set_value("speed", 10.0)
    loop = SessionLoop(session, lambda: None, push_rate_hz=30.0)
    # No budget left: one real-time share (34 samples at 30 Hz) is stepped, the rest dropped.
    assert loop.tick(budget_s=0.0) == 34
    assert loop.stats.dropped == 333 - 34
    # Unbounded (a tab alone, or no scheduler): all 10x samples.
    assert loop.tick(budget_s=None) == 333
    session.set_value("speed", 1.0)  # a 1x tab is never cut, whatever the budget
    assert sum(loop.tick(budget_s=0.0) for _ in range(30)) in (999, 1000, 1001)
    assert session.run.sample_index == loop.stats.samples


def test_export_report_contains_csv_png_and_json() -> None:
    session = _session()
    n = session.run.cycle_data.n_samples
    session.advance(n + 5)
    session.set_value("priority_r", 0.5)
    with zipfile.ZipFile(io.BytesIO(session.export_report())) as archive:
        assert sorted(archive.namelist()) == [
            "forces.png",
            "motion.png",
            "recovery.png",
            "summary.json",
            "timeseries.csv",
        ]
        csv_text = archive.read("timeseries.csv").decode()
        assert csv_text.splitlines()[0].startswith("time_s,cycle,flexion_deg")
        assert len(csv_text.splitlines()) == n + 6
        assert archive.read("motion.png")[:8] == b"\x89PNG\r\n\x1a\n"
        summary = json.loads(archive.read("summary.json"))
        assert summary["recovery_per_cycle"][0]["cycle"] == 0
        change = summary["settings_changes"][-1]
        assert (change["what"], change["old"], change["new"]) == ("priority_r", 1.0, 0.5)


def test_meshes_are_reproducible_from_the_script(tmp_path: Path) -> None:
    import importlib.util

    spec = importlib.util.spec_from_file_location("build_meshes", REPO / "scripts/build_meshes.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    for name, path in module.build_all(tmp_path).items():
        assert path.read_bytes() == (REPO / "assets" / "meshes" / f"{name}.stl").read_bytes()


def test_pam_lines_are_drawn_from_the_physics_geometry() -> None:
    from kneebrace.geometry import brace_loads

    stepper = _session().run
    (femur0, tibia0), _ = stepper.pam_endpoints_mm(0.0, 0.0, 0.0)
    (femur5, tibia5), _ = stepper.pam_endpoints_mm(0.0, 5.0, 0.0)
    assert_close(femur5, femur0)  # femur ends are fixed
    assert_close(tibia5 - tibia0, [5.0, 0.0, 0.0])  # tibia ends move with the AP translation
    rotation, origin = stepper.tibia_pose(0.0, 5.0, 0.0)
    assert_close(origin, [5.0, 0.0, 0.0])
    assert_close(rotation, np.eye(3), atol=1e-12)
    # The same geometry object drives the plant: equal pulls are posterior and torque-free.
    assert stepper.loop.geometry is stepper.geometry
    ap, ie = brace_loads(stepper.geometry, 30.0, 0.0, 0.0, 20.0, 20.0)
    assert float(ap) < 0 and abs(float(ie)) < 1e-9


# --------------------------------------------------------------------------- proxy
def test_share_messages_and_garbage_are_not_forwarded() -> None:
    from app.dashboard.proxy import client_message_allowed

    assert not client_message_allowed(msgspec.msgpack.encode({"type": "ShareUrlRequest"}))
    assert not client_message_allowed(msgspec.msgpack.encode({"type": "ShareUrlDisconnect"}))
    assert not client_message_allowed(b"\xc1not msgpack")
    assert not client_message_allowed(msgspec.msgpack.encode([1, 2]))
    update = {"type": "GuiUpdateMessage", "uuid": "u", "updates": {"value": 1.0}}
    assert client_message_allowed(msgspec.msgpack.encode(update))
    # viser would setattr any key of a control's state: only "value" is forwarded
    extra = dict(update, updates={"value": 1.0, "update_cb": []})
    assert not client_message_allowed(msgspec.msgpack.encode(extra))
    assert not client_message_allowed(msgspec.msgpack.encode({"type": "GuiUpdateMessage"}))
    assert not client_message_allowed(msgspec.msgpack.encode(dict(update, updates=[1])))


@dataclass(frozen=True)
class FakePrincipal:
    clinic_id: int
    display_name: str


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def served_app():
    import uvicorn
    from fastapi import FastAPI

    from app.dashboard import mount_dashboard

    port = _free_port()
    origin = f"http://127.0.0.1:{port}"

    from fastapi import HTTPException

    from app.api.deps import current_principal
    from app.api.errors import install_error_handlers
    from app.api.routes import dashboard as dashboard_routes

    async def principal(conn, *, touch=True):
        return FakePrincipal(1, "alice") if conn.cookies.get("kb") == "ok" else None

    async def rest_principal(request: StarletteRequest) -> FakePrincipal:
        found = await principal(request)
        if found is None:
            raise HTTPException(status_code=401, detail="sign in first")
        return found

    app = FastAPI()
    install_error_handlers(app)
    app.include_router(dashboard_routes.router, prefix="/api")
    app.dependency_overrides[current_principal] = rest_principal
    manager = mount_dashboard(
        app,
        None,
        principal_provider=principal,
        origin_check=lambda c: c.headers.get("origin") == origin,
    )
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 15
    while not server.started and time.monotonic() < deadline:
        time.sleep(0.05)
    yield port, origin, manager
    server.should_exit = True
    thread.join(5)
    manager.close()


def _camera_message() -> dict[str, object]:
    from viser import _messages

    message = _messages.ViewerCameraMessage(
        wxyz=(1.0, 0.0, 0.0, 0.0),
        position=(0.5, 0.5, 0.5),
        fov=1.0,
        near=0.01,
        far=100.0,
        image_height=480,
        image_width=640,
        look_at=(0.0, 0.0, 0.0),
        up_direction=(0.0, 0.0, 1.0),
    )
    return message.as_serializable_dict()


def _ws_status(url: str, headers: dict[str, str]) -> str:
    import viser
    import websockets

    async def attempt() -> str:
        try:
            async with websockets.connect(
                url,
                additional_headers=headers,
                subprotocols=[websockets.Subprotocol(f"viser-v{viser.__version__}")],
            ) as ws:
                await ws.send(msgspec.msgpack.encode(_camera_message()))
                await asyncio.wait_for(ws.recv(), 5)
                await asyncio.wait_for(ws.recv(), 5)
                return "open"
        except websockets.InvalidStatus as error:
            return f"http {error.response.status_code}"
        except websockets.ConnectionClosed as error:
            return f"closed {error.rcvd.code if error.rcvd else None}"

    return asyncio.run(attempt())


def test_proxy_refuses_websocket_without_session_or_with_foreign_origin(served_app) -> None:
    port, origin, _ = served_app
    url = f"ws://127.0.0.1:{port}/viser"
    assert _ws_status(url, {"Origin": origin}) == "http 403"
    assert _ws_status(url, {"Origin": "http://evil.example", "Cookie": "kb=ok"}) == "http 403"
    assert _ws_status(url, {"Cookie": "kb=ok"}) == "http 403"
    assert _ws_status(url, {"Origin": origin, "Cookie": "kb=ok"}) == "open"


def test_viser_port_refuses_connections_that_bypass_the_proxy(served_app) -> None:
    _, _, manager = served_app
    status = _ws_status(f"ws://127.0.0.1:{manager.port}", {})
    assert status == "closed 1008"


def test_viser_page_needs_a_session(served_app) -> None:
    import httpx

    port, _, _ = served_app
    anonymous = httpx.get(f"http://127.0.0.1:{port}/viser/", follow_redirects=False)
    assert anonymous.status_code == 401 and b"/api/auth/login" in anonymous.content
    page = httpx.get(f"http://127.0.0.1:{port}/viser/", cookies={"kb": "ok"})
    assert page.status_code == 200 and b'<div id="root">' in page.content
    sessions = httpx.get(f"http://127.0.0.1:{port}/api/dashboard/sessions")
    assert sessions.status_code == 401


def test_rest_fault_log_shows_a_fault_injected_in_a_live_session(served_app) -> None:
    import httpx
    import viser
    import websockets

    port, origin, manager = served_app
    base = f"http://127.0.0.1:{port}"
    cookies = {"kb": "ok"}

    async def scenario() -> list[dict[str, object]]:
        async with websockets.connect(
            f"ws://127.0.0.1:{port}/viser",
            additional_headers={"Origin": origin, "Cookie": "kb=ok"},
            subprotocols=[websockets.Subprotocol(f"viser-v{viser.__version__}")],
            max_size=None,
        ) as ws:
            await ws.send(msgspec.msgpack.encode(_camera_message()))
            async with httpx.AsyncClient(base_url=base, cookies=cookies) as http:
                sessions: list[dict[str, object]] = []
                for _ in range(200):
                    with contextlib.suppress(asyncio.TimeoutError):
                        await asyncio.wait_for(ws.recv(), 0.05)
                    sessions = (await http.get("/api/dashboard/sessions")).json()
                    if sessions:
                        break
                session_id = str(sessions[-1]["session_id"])
                session = manager.session_for(FakePrincipal(1, "alice"), session_id)
                assert session is not None
                session.run.loop.sensor = _nan_sensor
                for _ in range(200):
                    with contextlib.suppress(asyncio.TimeoutError):
                        await asyncio.wait_for(ws.recv(), 0.05)
                    if session.run.loop.supervisor.fault is not None:
                        break
                faults = (await http.get(f"/api/dashboard/sessions/{session_id}/faults")).json()
                missing = await http.get("/api/dashboard/sessions/nope/faults")
                assert missing.status_code == 404
            async with httpx.AsyncClient(base_url=base) as stranger:
                anonymous = await stranger.get(f"/api/dashboard/sessions/{session_id}/faults")
                assert anonymous.status_code == 401
                return list(faults)

    faults = asyncio.run(scenario())
    latched = [f for f in faults if f["severity"] == "fault"]
    assert latched and latched[0]["kind"] == "non_finite_measurement"
    assert latched[0]["source"] == "supervisor"


def test_the_control_method_switches_live_and_starts_learning_afresh() -> None:
    session = _session(slew_rate_n_per_s=5120.0)
    assert session.settings_dict()["controller"] == "phase_learning"  # the default
    session.advance(1200)
    loop = session.run.loop
    assert loop.controller_state.phase_memory[0].max() > 1.0  # it learned
    with pytest.raises(SettingRefused, match="unknown control method"):
        session.set_controller("pid")
    assert session.set_controller("thesis") == "thesis"
    assert session.settings_dict()["controller"] == "thesis"
    assert np.all(loop.controller_state.phase_memory[0] == 0.0)
    batch = session.advance(50)
    assert np.all(np.isfinite(batch.f_medial_n))
    change = session.run.changes[-1]
    assert (change.what, change.old, change.new) == ("controller", "phase_learning", "thesis")
