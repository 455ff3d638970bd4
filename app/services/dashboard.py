"""The seam to the live dashboard (``app.dashboard``, another module).

``app.dashboard.mount_dashboard(app, settings)`` may set ``app.state.dashboard_manager`` to an
object (``app.dashboard.manager.DashboardManager``) with the two methods of
:class:`DashboardManager`. The REST routes
``/api/dashboard/sessions`` and ``/api/dashboard/sessions/{session_id}/faults`` call it; without
a manager they report no sessions.
"""

from __future__ import annotations

from typing import Any, Protocol

from app.security import Principal


class DashboardManager(Protocol):
    def sessions_for(self, principal: Principal) -> list[dict[str, Any]]:
        """The principal's own live sessions (same clinic and user; JSON-ready dicts)."""
        ...

    def fault_log(self, principal: Principal, session_id: str) -> list[dict[str, Any]] | None:
        """The safety supervisor's log of one session, or None if the principal cannot see it."""
        ...
