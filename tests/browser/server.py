"""``kneebrace serve`` for the browser tests, started the way ``make run`` starts it (empty
data dir, no terminal: the one-time admin password lands in the data dir's owner-only file)."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx

CHROMIUM = Path("/usr/bin/chromium")
REPO = Path(__file__).resolve().parents[2]
ARTIFACTS = REPO / "test-artifacts"
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
#: The admin's own password after the forced change of the one-time password.
ADMIN_PASSWORD = "the admin's own long password"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def kneebrace_command() -> list[str]:
    """The installed ``kneebrace`` entry point of this interpreter (what ``make run`` calls)."""
    script = Path(sys.executable).with_name("kneebrace")
    return [str(script)] if script.exists() else [sys.executable, "-m", "kneebrace"]


@dataclass(frozen=True)
class LiveApp:
    base: str
    password: str
    env: dict[str, str]
    log_path: Path


@contextmanager
def serve(data_dir: Path) -> Iterator[LiveApp]:
    """A server on a free port; ``password`` is the one-time admin password it created."""
    # Fails rather than skips: CI installs chromium (.ci/run), and so must a developer.
    assert CHROMIUM.exists(), "/usr/bin/chromium is missing: apt-get install chromium"
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    env = dict(os.environ, KNEEBRACE_DATA_DIR=str(data_dir))  # origins: the served port
    log_path = data_dir / "server.log"
    with log_path.open("w") as log:
        process = subprocess.Popen(
            [*kneebrace_command(), "serve", "--host", "127.0.0.1", "--port", str(port)],
            cwd=REPO, env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True,
        )  # fmt: skip
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            try:
                if httpx.get(f"{base}/health", timeout=1).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            assert process.poll() is None, log_path.read_text()
            time.sleep(0.2)
        else:
            raise AssertionError("server did not start:\n" + log_path.read_text())
        password = (data_dir / "initial-admin-password").read_text().strip()
        yield LiveApp(base, password, env, log_path)
    finally:
        process.terminate()
        process.wait(10)


def change_one_time_password(app: LiveApp, new_password: str = ADMIN_PASSWORD) -> None:
    """What the forced change at the first sign-in does, over REST."""
    # 60 s: a hang guard, not a speed limit (two argon2 hashes on a loaded 2-core machine)
    with httpx.Client(base_url=app.base, headers={"Origin": app.base}, timeout=60) as client:
        login = client.post("/api/auth/login", json={"username": "admin", "password": app.password})
        assert login.status_code == 200 and login.json()["must_change_password"], login.text
        changed = client.post(
            "/api/auth/password",
            json={"current_password": app.password, "new_password": new_password},
        )
        assert changed.status_code == 200, changed.text
        assert not changed.json()["must_change_password"]


def wait_for(predicate: Any, timeout_s: float = 20.0) -> Any:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.2)
    raise AssertionError("condition not met in time")


def sessions(page: Any, base: str) -> list[dict[str, Any]]:
    response = page.request.get(f"{base}/api/dashboard/sessions")
    assert response.ok, response.text()
    return list(response.json())


def sign_in(page: Any, base: str, user: str, password: str) -> None:
    page.goto(f"{base}/viser/")
    page.fill("#u", user)
    page.fill("#p", password)
    page.click("#f button[type=submit]")
    # Generous: on a loaded 2-core machine a software-WebGL tab takes a while to build.
    page.wait_for_selector("canvas", timeout=60_000)
    page.get_by_text("Priority: rotation").first.wait_for(timeout=60_000)
