"""schemathesis against the OpenAPI schema, in-process, with a valid read-write API key:
no 5xx, and every response matches its documented schema and content type."""

from __future__ import annotations

import atexit
import io
import shutil
import tempfile
from pathlib import Path

import schemathesis
from argon2 import PasswordHasher
from hypothesis import HealthCheck, settings
from schemathesis.checks import not_a_server_error
from schemathesis.specs.openapi.checks import (
    content_type_conformance,
    response_schema_conformance,
)

import app.security
from app.main import create_app
from app.security import Principal
from app.services import accounts
from app.services.bootstrap import first_start
from tests.app.conftest import make_settings

app.security._hasher = PasswordHasher(time_cost=1, memory_cost=8, parallelism=1)
_DATA = Path(tempfile.mkdtemp(prefix="kneebrace-fuzz-"))
_SETTINGS = make_settings(_DATA)
APP = create_app(_SETTINGS)
first_start(APP.state.db, _SETTINGS, APP.state.profiles, stream=io.StringIO())
_CLINIC = accounts.get_or_create_clinic(APP.state.db, "Fuzz clinic")
_, KEY = accounts.create_api_key(APP.state.db, clinic_id=_CLINIC, name="fuzz", scope="read-write")
APP.state.profiles.create_patient(
    Principal(None, _CLINIC, "clinician", "apikey", "read-write", "setup"),
    "P-0001",
    __import__("app.schemas", fromlist=["ProfileData"]).ProfileData(),
)

atexit.register(shutil.rmtree, _DATA, ignore_errors=True)

schema = schemathesis.openapi.from_asgi("/openapi.json", APP)
#: A synchronous simulation runs the whole closed loop (knee fits, inverse plant, oracle) for
#: every generated case, and schemathesis' coverage phase adds boundary cases beyond
#: max_examples: POST .../simulations is left to tests/app/test_simulations.py (its request
#: validation is FastAPI's, as everywhere else). The job route GET /api/simulations/{id} is
#: fuzzed. Fuzzing the POST once found a 500 (job pool gone after a lifespan restart), fixed in
#: app.services.jobs and tested there.
FUZZED = schema.exclude(method="POST", path_regex="/simulations$")


@FUZZED.parametrize()
@settings(max_examples=15, deadline=None, suppress_health_check=list(HealthCheck), derandomize=True)
def test_api_conforms_to_its_schema(case: schemathesis.Case) -> None:
    case.call_and_validate(
        headers={"Authorization": f"Bearer {KEY}"},
        checks=[not_a_server_error, response_schema_conformance, content_type_conformance],
        excluded_checks=[],
    )
