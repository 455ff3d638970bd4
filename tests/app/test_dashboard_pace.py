"""The real-time factor a tab shows (``app.dashboard.loop.Pace``), on a synthetic clock."""

from __future__ import annotations

import pytest

from app.dashboard.loop import OVERLOADED_BELOW, PACE_WINDOW_S, Pace


def _run(pace: Pace, *, seconds: float, hz: float, factor: float, speed: float = 1.0) -> None:
    """Renders at ``hz`` for ``seconds`` of wall time, simulated time advancing at
    ``factor * speed`` of it."""
    for k in range(int(seconds * hz) + 1):
        t = k / hz
        pace.mark(t * factor * speed, speed=speed, paused=False, now_s=t)


def test_a_tab_keeping_up_shows_its_real_time_factor_and_update_rate() -> None:
    pace = Pace()
    _run(pace, seconds=10.0, hz=30.0, factor=1.0)
    assert pace.factor() == pytest.approx(1.0, abs=1e-12)
    assert pace.updates_hz() == pytest.approx(30.0, rel=1e-9)
    assert not pace.overloaded()
    assert pace.status_line() == "real time x1.00, 30 updates/s"


@pytest.mark.parametrize(
    ("factor", "hz", "overloaded"),
    [(0.78, 30.0, True), (0.99, 30.0, False), (1.0, 20.0, True), (1.0, 29.7, False)],
)
def test_a_tab_falling_behind_says_the_server_is_overloaded(
    factor: float, hz: float, overloaded: bool
) -> None:
    pace = Pace()
    _run(pace, seconds=10.0, hz=hz, factor=factor)
    assert pace.factor() == pytest.approx(factor, rel=1e-9)
    assert pace.overloaded() is overloaded
    line = pace.status_line()
    assert line.startswith("Server overloaded:") is overloaded
    assert f"{factor:.2f}" in line and f"{hz:.0f} updates/s" in line


def test_the_window_covers_the_last_seconds_only() -> None:
    pace = Pace()
    _run(pace, seconds=20.0, hz=30.0, factor=0.5)  # a slow start ...
    for k in range(1, int(PACE_WINDOW_S * 30) + 2):  # ... then one window at real time
        t = 20.0 + k / 30.0
        pace.mark(10.0 + k / 30.0, speed=1.0, paused=False, now_s=t)
    assert pace.factor() == pytest.approx(1.0, rel=1e-9)


def test_pause_and_speed_changes_start_a_new_window() -> None:
    pace = Pace()
    _run(pace, seconds=5.0, hz=30.0, factor=1.0)
    pace.mark(5.0, speed=1.0, paused=True, now_s=5.1)
    assert pace.factor() is None and pace.status_line() == "real time: paused"
    assert not pace.overloaded()
    # At 2x the factor is relative to the speed asked for; too early to tell at first.
    pace.mark(5.0, speed=2.0, paused=False, now_s=6.0)
    pace.mark(5.2, speed=2.0, paused=False, now_s=6.1)
    assert pace.factor() is None and pace.status_line() == "real time: measuring"
    for k in range(2, 100):
        pace.mark(5.0 + 2.0 * k / 30.0 * 0.9, speed=2.0, paused=False, now_s=6.0 + k / 30.0)
    assert pace.factor() == pytest.approx(0.9, rel=1e-9)
    assert pace.overloaded() is (0.9 < OVERLOADED_BELOW)
