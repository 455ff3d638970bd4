"""The real-time loop of the sessions: step at 1 kHz (simulated), push to the browser at ~30 Hz.

Every ``1 / push_rate_hz`` s the :class:`LoopScheduler` visits each registered
:class:`SessionLoop` in turn (round-robin, one thread for all tabs). A visit advances
``speed * 1000 / push_rate_hz`` samples (about 33 at 1x), one
``kneebrace.simulation.ClosedLoop.step`` each, and then calls ``push``. One thread instead of one
per tab: all the stepping is Python under one GIL anyway, and five stepping threads plus the viser
and uvicorn event loops spent their time handing the GIL to each other (the tab loops were busy
45 % of the wall time for 10 % of a core of work each).

A visit that ends after the round's deadline is a deadline miss for that session. A round that
ends less than one period late is made up by starting the next round at once (so a busy moment
does not cost simulated time); a round more than one period late re-synchronises instead of
bursting to catch up, so after a stall simulated time slips rather than the browser freezing.
A session whose lock is held (an upload being refitted, about 50 ms) is skipped for that
round rather than stalling every other tab. A tab faster than 1x gets its extra samples only
while its share of the round (``period / tabs``) lasts, so one 10x tab cannot slow the others.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from app.dashboard.session import DashboardSession

log = logging.getLogger("kneebrace.dashboard")

#: Wall time (s) over which a tab's real-time factor is measured.
PACE_WINDOW_S = 3.0
#: Below this real-time factor, or this share of the push rate, a tab says the server is
#: overloaded (the acceptance target is 0.99; the margin keeps timer jitter from flickering it).
OVERLOADED_BELOW = 0.98


@dataclass
class LoopStats:
    """Counters of one loop since it started (read by the REST state and the benchmark)."""

    ticks: int = 0
    pushes: int = 0
    samples: int = 0
    deadline_misses: int = 0
    skipped: int = 0
    dropped: int = 0
    busy_s: float = 0.0
    push_s: float = 0.0
    started_at: float = 0.0

    def as_dict(self) -> dict[str, float | int]:
        elapsed = max(time.monotonic() - self.started_at, 1e-9)
        return {
            "ticks": self.ticks,
            "pushes": self.pushes,
            "samples": self.samples,
            "deadline_misses": self.deadline_misses,
            "skipped": self.skipped,
            "dropped_samples": self.dropped,
            "push_rate_hz": self.pushes / elapsed,
            "busy_fraction": self.busy_s / elapsed,
            "push_fraction": self.push_s / elapsed,
            "busy_s": self.busy_s,
            "push_s": self.push_s,
        }


class LoopScheduler:
    """One background thread stepping every registered :class:`SessionLoop` round-robin."""

    def __init__(self, *, push_rate_hz: float = 30.0, name: str = "kneebrace-loops") -> None:
        if not 1.0 <= push_rate_hz <= 120.0:
            raise ValueError("push_rate_hz must be 1-120")
        self.period_s = 1.0 / push_rate_hz
        self._loops: list[SessionLoop] = []
        # Held while one loop is visited: after remove() returns, that loop is never ticked again.
        self._visit = threading.RLock()
        self._wake = threading.Condition()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self.rounds = 0

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()

    def add(self, loop: SessionLoop) -> None:
        with self._visit, self._wake:
            if loop not in self._loops:
                self._loops.append(loop)
            if not self._thread.is_alive() and not self._stop.is_set():
                self._thread.start()
            self._wake.notify_all()

    def remove(self, loop: SessionLoop) -> None:
        with self._visit, self._wake:
            if loop in self._loops:
                self._loops.remove(loop)

    def __contains__(self, loop: object) -> bool:
        with self._wake:
            return loop in self._loops

    def __len__(self) -> int:
        with self._wake:
            return len(self._loops)

    def stop(self, timeout_s: float = 2.0) -> None:
        self._stop.set()
        with self._wake:
            self._wake.notify_all()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout_s)

    def _run(self) -> None:
        deadline = time.monotonic() + self.period_s
        while not self._stop.is_set():
            with self._wake:
                while not self._loops and not self._stop.is_set():
                    self._wake.wait()
                    deadline = time.monotonic() + self.period_s
                if not self._loops:  # woken by stop() with no tab left
                    break
                # Start each round at the next tab, so lateness is shared, not always the last's.
                k = self.rounds % len(self._loops)
                loops = self._loops[k:] + self._loops[:k]
            for loop in loops:
                with self._visit:
                    if loop not in self._loops:
                        continue  # removed while we were visiting the previous one
                    begin = time.monotonic()
                    try:
                        loop.tick(budget_s=self.period_s / len(loops))
                    except Exception as error:  # one broken tab must not stop the others
                        log.exception("dashboard session loop stopped")
                        loop.error = error
                        loop.session.record_error("loop_stopped", repr(error))
                        self._loops.remove(loop)
                    end = time.monotonic()
                loop.stats.busy_s += end - begin
                if end > deadline:
                    loop.stats.deadline_misses += 1
            self.rounds += 1
            now = time.monotonic()
            if now > deadline + self.period_s:
                # More than a period behind (a stall): re-synchronise, simulated time slips.
                deadline = now + self.period_s
                continue
            if now < deadline:
                self._stop.wait(deadline - now)
            # A round that ran a little late is made up by starting the next one at once.
            deadline += self.period_s


class SessionLoop:
    """The real-time loop of one :class:`DashboardSession`, run by a :class:`LoopScheduler`.

    Without a ``scheduler`` the loop gets a private one (its own thread).
    """

    def __init__(
        self,
        session: DashboardSession,
        push: Callable[[], None],
        *,
        push_rate_hz: float = 30.0,
        scheduler: LoopScheduler | None = None,
    ) -> None:
        if not 1.0 <= push_rate_hz <= 120.0:
            raise ValueError("push_rate_hz must be 1-120")
        if scheduler is not None and abs(scheduler.period_s * push_rate_hz - 1.0) > 1e-9:
            raise ValueError("push_rate_hz differs from the scheduler's")
        self.session = session
        self.push = push
        self.period_s = 1.0 / push_rate_hz
        self.stats = LoopStats()
        self._own_scheduler = scheduler is None
        if scheduler is None:  # (not ``or``: an empty scheduler has len 0)
            scheduler = LoopScheduler(push_rate_hz=push_rate_hz, name="kneebrace-session")
        self.scheduler = scheduler
        self._owed_samples = 0.0
        self.error: BaseException | None = None

    def start(self) -> None:
        self.stats.started_at = time.monotonic()
        self.scheduler.add(self)

    def stop(self, timeout_s: float = 2.0) -> None:
        self.scheduler.remove(self)
        if self._own_scheduler:
            self.scheduler.stop(timeout_s)

    @property
    def running(self) -> bool:
        return self in self.scheduler and self.scheduler.alive

    def tick(self, *, budget_s: float | None = None) -> int:
        """One loop iteration without sleeping: step the owed samples, push. Returns samples.

        ``budget_s`` bounds the stepping beyond one real-time share (``rate * period``, 33
        samples at 30 Hz): a tab faster than 1x steps its extra samples in 1x-sized chunks while
        the budget lasts and drops the rest (``LoopStats.dropped``), so a 10x tab cannot starve
        the 1x tabs sharing the scheduler. The first 1x share is always stepped.
        """
        session = self.session
        n = 0
        if not session.paused:
            rate = session.run.sample_rate_hz
            self._owed_samples += session.speed * rate * self.period_s
            owed = int(self._owed_samples)
            self._owed_samples -= owed
            if owed:
                n = self._step(owed, max(1, math.ceil(rate * self.period_s)), budget_s)
        begin = time.monotonic()
        self.push()
        self.stats.push_s += time.monotonic() - begin
        self.stats.ticks += 1
        self.stats.pushes += 1
        self.stats.samples += n
        return n

    def _step(self, owed: int, share: int, budget_s: float | None) -> int:
        session = self.session
        begin = time.monotonic()
        first = min(owed, share)
        if session.try_advance(first) is None:
            self.stats.skipped += 1  # busy (an upload refit): time slips, no burst
            return 0
        done = first
        while done < owed and (budget_s is None or time.monotonic() - begin < budget_s):
            chunk = min(owed - done, share)
            if session.try_advance(chunk) is None:
                break
            done += chunk
        self.stats.dropped += owed - done
        return done


class Pace:
    """A tab's real-time factor as the clinician sees it: simulated time per wall time per
    ``speed``, and updates per second, over the last :data:`PACE_WINDOW_S` of renders.

    The view marks every render; a pause or a change of speed starts a new window.
    """

    def __init__(self, *, push_rate_hz: float = 30.0, window_s: float = PACE_WINDOW_S) -> None:
        self.push_rate_hz = push_rate_hz
        self.window_s = window_s
        self._marks: deque[tuple[float, float]] = deque()
        self._mode: tuple[float, bool] | None = None

    def mark(
        self, simulated_s: float, *, speed: float, paused: bool, now_s: float | None = None
    ) -> None:
        """One render at wall time ``now_s`` (default: now) showing ``simulated_s``."""
        now = time.monotonic() if now_s is None else now_s
        if self._mode != (speed, paused):
            self._mode = (speed, paused)
            self._marks.clear()
        self._marks.append((now, simulated_s))
        while len(self._marks) > 2 and now - self._marks[1][0] >= self.window_s:
            self._marks.popleft()

    def _span(self) -> tuple[float, float, int] | None:
        if self._mode is None or self._mode[1] or len(self._marks) < 2:
            return None
        (t0, s0), (t1, s1) = self._marks[0], self._marks[-1]
        if t1 - t0 < 0.5 * self.window_s:
            return None
        return t1 - t0, s1 - s0, len(self._marks) - 1

    def factor(self) -> float | None:
        """Simulated seconds per wall second per ``speed`` (1 = real time); None while paused
        or before half a window has passed."""
        span = self._span()
        if span is None or self._mode is None:
            return None
        wall, simulated, _ = span
        return simulated / wall / self._mode[0]

    def updates_hz(self) -> float | None:
        """Renders per wall second (the push rate the browser gets)."""
        span = self._span()
        return None if span is None else span[2] / span[0]

    def overloaded(self) -> bool:
        factor, hz = self.factor(), self.updates_hz()
        if factor is None or hz is None:
            return False
        return factor < OVERLOADED_BELOW or hz < OVERLOADED_BELOW * self.push_rate_hz

    def status_line(self) -> str:
        """The status line: the real-time factor, or that the server is overloaded."""
        factor, hz = self.factor(), self.updates_hz()
        if factor is None or hz is None:
            return "real time: paused" if self._mode and self._mode[1] else "real time: measuring"
        if self.overloaded():
            return (
                f"Server overloaded: the simulation runs at {factor:.2f} of real time, "
                f"{hz:.0f} updates/s (wanted 1.00 and {self.push_rate_hz:.0f})"
            )
        return f"real time x{factor:.2f}, {hz:.0f} updates/s"
