"""The login route's per-client-address limit, on the ``limits`` library (moving window)."""

from __future__ import annotations

import time

from limits import RateLimitItemPerMinute
from limits.storage import MemoryStorage
from limits.strategies import MovingWindowRateLimiter


class AddressLimiter:
    """At most ``per_minute`` hits per key (a client address) in any 60 s; in memory, per
    server process (several servers each allow that many)."""

    def __init__(self, *, per_minute: int) -> None:
        self.item = RateLimitItemPerMinute(per_minute)
        self._limiter = MovingWindowRateLimiter(MemoryStorage())

    def hit(self, key: str) -> float | None:
        """Count one attempt; None if allowed, else the seconds until one is allowed again."""
        if self._limiter.hit(self.item, "login", key):
            return None
        stats = self._limiter.get_window_stats(self.item, "login", key)
        return max(0.0, stats.reset_time - time.time())
