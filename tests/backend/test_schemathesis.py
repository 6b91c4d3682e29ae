"""schemathesis over every operation of the API's OpenAPI schema, against a running uvicorn (the conftest
``server``), checking that no request makes the server fail (no 5xx).

Bounded: ``GENU_SCHEMATHESIS_EXAMPLES`` (default 20) generated examples per operation, plus schemathesis's
coverage cases (boundaries, wrong types): about 2000 requests, a minute, per database. The suite runs it
on SQLite; ``GENU_SCHEMATHESIS_BACKENDS=sqlite,postgresql`` adds PostgreSQL (the regression tests of what
it found run on both anyway). To fuzz longer::

    GENU_SCHEMATHESIS_EXAMPLES=500 GENU_SCHEMATHESIS_BACKENDS=sqlite,postgresql \
        .venv/bin/python -m pytest tests/backend/test_schemathesis.py -q

Requests carry a therapist's token, an admin's for the admin-only ``/users`` and ``/audit``. Nothing is
skipped; three adjustments keep the fuzzer from testing itself out of the run:

* ``POST /auth/logout`` gets a fresh token each time (it revokes the token it is sent);
* ``PATCH /users/{user_id}`` aimed at one of the test's own accounts is redirected to a throwaway account
  (deactivating or demoting the test's admin would turn every later case into a 401 or 403);
* no control core runs here, so the operations that talk to a robot's core over Zenoh (``CORE_OPERATIONS``)
  may answer 503 naming the robot or its core, which is their documented answer to "no core"; any other
  5xx there, and any 5xx elsewhere, fails. They get fewer examples (``CORE_EXAMPLES``): each waits for
  the missing core's timeout, and the SSE stream is read for a short, bounded time only.
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta

import httpx
import pytest
import schemathesis
from hypothesis import HealthCheck, settings
from schemathesis.checks import not_a_server_error

from backend.config import Settings
from backend.main import create_app
from tests.backend.conftest import client_for, new_patient, unique

EXAMPLES = int(os.environ.get("GENU_SCHEMATHESIS_EXAMPLES", "20"))
pytestmark = pytest.mark.parametrize(
    "server", os.environ.get("GENU_SCHEMATHESIS_BACKENDS", "sqlite").split(","), indirect=True, scope="module"
)
CORE_EXAMPLES = max(1, EXAMPLES // 4)
ADMIN_PATHS = re.compile(r"^/api/v1/(users|audit)\b")
CORE_OPERATIONS = {
    "POST /api/v1/sessions",
    "POST /api/v1/sessions/{session_id}/{verb}",
    "GET /api/v1/robots/{robot}/live",
    "GET /api/v1/robots/{robot}/status",
    "GET /api/v1/robots/{robot}/state",
}
SSE_TIMEOUT_S = 0.5
TIMEOUT_S = 30.0
POSE = "0.048800 0.729100 0.072600 -0.024000\n"


@dataclass
class Accounts:
    """Tokens the cases are sent with, and the user ids PATCH /users must not touch."""

    server: object
    admin: str
    therapist: str
    therapist_name: str
    protected: set[int]
    throwaway: int

    def token_for(self, case) -> str:
        if case.operation.label == "POST /api/v1/auth/logout":
            # from an address of its own: the fuzzer's failed logins from 127.0.0.1 get that address throttled
            with httpx.Client(transport=httpx.HTTPTransport(local_address="127.0.0.9")) as c:
                r = c.post(
                    f"{self.server.url}/api/v1/auth/login",
                    data={"username": self.therapist_name, "password": "secret-pass-word"},
                )
            return r.json()["access_token"]
        return self.admin if ADMIN_PATHS.match(case.operation.path) else self.therapist


@pytest.fixture(scope="module")
def accounts(server, admin, server_db) -> Iterator[Accounts]:
    """A therapist of the fuzzer's own (and the module's admin), and rows for the small ids the fuzzer likes
    to try: a patient, a profile, a schedule and a finished session (without ticks)."""
    from db.models import Session

    name = unique("fuzz-therapist")
    r = admin.post("/users", json={"name": name, "role": "therapist", "password": "secret-pass-word"})
    assert r.status_code == 201, r.text
    spare = admin.post("/users", json={"name": unique("fuzz-target"), "role": "viewer", "password": "secret-pass-word"})
    assert spare.status_code == 201, spare.text
    with client_for(server, name, "secret-pass-word") as therapist:
        patient = new_patient(therapist)
        profile = therapist.post("/profiles", data={"name": unique("fuzz-")}, files={"position": ("p", POSE * 101)})
        assert profile.status_code == 201, profile.text
        body = {
            "patient_id": patient["id"],
            "profile_id": profile.json()["id"],
            "robot": "genu-fuzz",
            "start": (datetime.now(UTC) + timedelta(days=400)).isoformat(),
            "params": {"gain_adm": [0.01] * 4, "speed_scale": 1.0},
        }
        sched = therapist.post("/schedules", json=body)
        assert sched.status_code == 201, sched.text
        with server_db() as db:
            run = Session(
                schedule_id=sched.json()["id"],
                robot="genu-fuzz",
                session_key=unique("fuzz-key-"),
                state="finished",
                outcome="finished",
                ticks_stored=0,
            )
            db.add(run)
            db.commit()
        token = therapist.headers["Authorization"].removeprefix("Bearer ")
        ids = {admin.get("/auth/me").json()["id"], therapist.get("/auth/me").json()["id"]}
        yield Accounts(
            server,
            admin.headers["Authorization"].removeprefix("Bearer "),
            token,
            name,
            ids,
            spare.json()["id"],
        )


# The schema of the app the server fixture runs, taken at collection (no lifespan: no database, no Zenoh);
# the cases are sent over HTTP to the running uvicorn. (schemathesis.pytest.from_fixture, which would
# fetch /openapi.json from the server, fails under pytest 9: its lazy loader sets Function._nodeid.)
schema = schemathesis.openapi.from_dict(create_app(Settings(database_url="sqlite://")).openapi())


def _call(case, accounts: Accounts):
    if case.operation.label == "PATCH /api/v1/users/{user_id}":
        uid = case.path_parameters.get("user_id")
        if isinstance(uid, int) and uid in accounts.protected:
            case.path_parameters["user_id"] = accounts.throwaway
    headers = {"Authorization": f"Bearer {accounts.token_for(case)}"}
    timeout = SSE_TIMEOUT_S if case.operation.label == "GET /api/v1/robots/{robot}/live" else TIMEOUT_S
    return case.call(base_url=accounts.server.url, headers=headers, timeout=timeout)


@schema.exclude(name=sorted(CORE_OPERATIONS)).parametrize()
@settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=list(HealthCheck))
def test_no_operation_answers_a_server_error(case, accounts):
    response = _call(case, accounts)
    case.validate_response(response, checks=[not_a_server_error])


@schema.include(name=sorted(CORE_OPERATIONS)).parametrize()
@settings(max_examples=CORE_EXAMPLES, deadline=None, suppress_health_check=list(HealthCheck))
def test_core_operations_answer_no_server_error_but_503_for_the_missing_core(case, accounts):
    response = _call(case, accounts)
    if response.status_code == 503:
        assert re.search(r"robot|core", response.text), response.text  # "no core" named, not a crash
    else:
        case.validate_response(response, checks=[not_a_server_error])
