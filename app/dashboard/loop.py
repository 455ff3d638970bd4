"""The real-time loop of one session: step at 1 kHz (simulated), push to the browser at ~30 Hz.

Each tick advances ``speed * 1000 / push_rate_hz`` samples (about 33 at 1x), one
``kneebrace.simulation.ClosedLoop.step`` each, and then calls ``push``. A tick that finishes
after the next tick's deadline is a deadline miss; the loop then re-synchronises instead of
bursting to catch up, so simulated time slips rather than the browser freezing.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from app.dashboard.session import DashboardSession


@dataclass
class LoopStats:
    """Counters of one loop since it started (read by the REST state and the benchmark)."""

    ticks: int = 0
    pushes: int = 0
    samples: int = 0
    deadline_misses: int = 0
    busy_s: float = 0.0
    started_at: float = 0.0

    def as_dict(self) -> dict[str, float | int]:
        elapsed = max(time.monotonic() - self.started_at, 1e-9)
        return {
            "ticks": self.ticks,
            "pushes": self.pushes,
            "samples": self.samples,
            "deadline_misses": self.deadline_misses,
            "push_rate_hz": self.pushes / elapsed,
            "busy_fraction": self.busy_s / elapsed,
        }


class SessionLoop:
    """Background thread driving one :class:`DashboardSession`."""

    def __init__(
        self,
        session: DashboardSession,
        push: Callable[[], None],
        *,
        push_rate_hz: float = 30.0,
    ) -> None:
        if not 1.0 <= push_rate_hz <= 120.0:
            raise ValueError("push_rate_hz must be 1-120")
        self.session = session
        self.push = push
        self.period_s = 1.0 / push_rate_hz
        self.stats = LoopStats()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="kneebrace-session", daemon=True)
        self._owed_samples = 0.0
        self.error: BaseException | None = None

    def start(self) -> None:
        self.stats.started_at = time.monotonic()
        self._thread.start()

    def stop(self, timeout_s: float = 2.0) -> None:
        self._stop.set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout_s)

    @property
    def running(self) -> bool:
        return self._thread.is_alive()

    def tick(self) -> int:
        """One loop iteration without sleeping: step the owed samples, push. Returns samples."""
        session = self.session
        n = 0
        if not session.paused:
            rate = session.engine.sample_rate_hz
            self._owed_samples += session.speed * rate * self.period_s
            n = int(self._owed_samples)
            self._owed_samples -= n
            if n:
                session.advance(n)
        self.push()
        self.stats.ticks += 1
        self.stats.pushes += 1
        self.stats.samples += n
        return n

    def _run(self) -> None:
        deadline = time.monotonic() + self.period_s
        try:
            while not self._stop.is_set():
                begin = time.monotonic()
                self.tick()
                end = time.monotonic()
                self.stats.busy_s += end - begin
                if end > deadline:
                    self.stats.deadline_misses += 1
                    deadline = end + self.period_s
                    continue
                self._stop.wait(max(0.0, deadline - end))
                deadline += self.period_s
        except BaseException as error:  # surfaced in the fault log, never silently lost
            self.error = error
            self.session.record_error("loop_stopped", repr(error))
            raise
