"""Fixtures shared by the kneebrace tests."""

from __future__ import annotations

import pytest

from kneebrace.kernel import KernelSupervisor
from kneebrace.reference_supervisor import SafetySupervisor

#: Both implementations of the safety supervisor: every behaviour test runs against each.
SUPERVISORS = {"reference": SafetySupervisor, "kernel": KernelSupervisor}


@pytest.fixture(scope="module", params=sorted(SUPERVISORS))
def supervisor_type(request: pytest.FixtureRequest) -> type:
    """The supervisor class under test (module scope, so hypothesis tests may use it)."""
    return SUPERVISORS[request.param]
