"""Login hardening figures (issue 10, finding 2): write latency under a login flood with
made-up names, and login timing for unknown / wrong / locked names.

    .venv/bin/python benchmarks/login_bench.py [--attackers 10] [--seconds 20]

Starts the app under uvicorn on a free loopback port with a fresh SQLite data dir and real
argon2; ``--attackers`` clients post logins with made-up names while one writer creates
patients with an API key. Prints JSON: write latencies (median, p95, max), writes done,
login answers by status, then the median time of 10 logins per kind. Runs against whatever
``app`` is importable (PYTHONPATH), so main and a branch can be compared.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import statistics
import tempfile
import threading
import time
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import httpx
import uvicorn
from sqlalchemy import update

from app.core.config import Settings
from app.db.models import User
from app.main import create_app
from app.services import accounts

PASSWORD = "correct horse battery staple"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def run(attackers: int, seconds: float, login_rate: int | None) -> dict[str, Any]:
    if login_rate is not None:  # a branch without the setting ignores the variable
        os.environ["KNEEBRACE_LOGIN_RATE_PER_MINUTE"] = str(login_rate)
    port = _free_port()
    base = f"http://127.0.0.1:{port}"
    data = Path(tempfile.mkdtemp(prefix="kneebrace-login-bench-"))
    settings = Settings.model_validate(
        {"data_dir": data, "dashboard": False, "import_examples": False,
         "allowed_origins": (base,)}
    )  # fmt: skip
    app = create_app(settings)
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="error"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    while not server.started:
        time.sleep(0.05)
    db = app.state.db
    clinic = accounts.get_or_create_clinic(db, "Clinic A")
    for name in ("wrong_one", "locked_one"):
        accounts.create_user(db, username=name, password=PASSWORD, role="clinician",
                             clinic_id=clinic)  # fmt: skip
    with db.write() as session:
        session.execute(
            update(User).where(User.username == "locked_one")
            .values(locked_until=datetime.now(UTC) + timedelta(hours=1))
        )  # fmt: skip
    _, key = accounts.create_api_key(db, clinic_id=clinic, name="w", scope="read-write")
    statuses: list[int] = []
    stop = threading.Event()

    def flood(k: int) -> None:
        with httpx.Client(base_url=base, timeout=60) as client:
            n = 0
            while not stop.is_set():
                n += 1
                r = client.post(
                    "/api/auth/login", json={"username": f"made-up-{k}-{n}", "password": "x" * 12}
                )
                statuses.append(r.status_code)

    threads = [threading.Thread(target=flood, args=(k,)) for k in range(attackers)]
    for t in threads:
        t.start()
    latencies, write_status = [], []
    begin = time.monotonic()
    with httpx.Client(base_url=base, timeout=60,
                      headers={"Authorization": f"Bearer {key}"}) as writer:  # fmt: skip
        i = 0
        while time.monotonic() - begin < seconds:
            i += 1
            t0 = time.monotonic()
            try:
                r = writer.post("/api/patients", json={"code": f"P-{i:04d}", "profile": {}})
                write_status.append(r.status_code)
            except httpx.HTTPError:
                write_status.append(0)
            latencies.append(time.monotonic() - t0)
    stop.set()
    for t in threads:
        t.join(60)
    timing: dict[str, float] = {}
    with httpx.Client(base_url=base, timeout=60) as client:
        for name in ("someone_unknown", "wrong_one", "locked_one"):
            times = []
            for _ in range(10):
                t0 = time.perf_counter()
                client.post("/api/auth/login", json={"username": name, "password": "nope" * 3})
                times.append(time.perf_counter() - t0)
            timing[name] = round(statistics.median(times) * 1000, 1)
    server.should_exit = True
    thread.join(10)
    latencies.sort()
    return {
        "attackers": attackers,
        "seconds": seconds,
        "writes": len(latencies),
        "write_status": {str(s): write_status.count(s) for s in sorted(set(write_status))},
        "write_latency_ms": {
            "median": round(statistics.median(latencies) * 1000, 1),
            "p95": round(latencies[int(0.95 * (len(latencies) - 1))] * 1000, 1),
            "max": round(latencies[-1] * 1000, 1),
        },
        "logins": {str(s): statuses.count(s) for s in sorted(set(statuses))},
        "login_median_ms": timing,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--attackers", type=int, default=10)
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument(
        "--login-rate", type=int, default=None,
        help="KNEEBRACE_LOGIN_RATE_PER_MINUTE (e.g. 100000: as if the flood came from many "
        "addresses; also needed for the timing figures, which a limited address cannot get)",
    )  # fmt: skip
    args = parser.parse_args()
    print(json.dumps(run(args.attackers, args.seconds, args.login_rate), indent=2))


if __name__ == "__main__":
    main()
