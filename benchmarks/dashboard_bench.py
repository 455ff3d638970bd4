"""Dashboard load benchmark: N browser-like tabs through the authenticated proxy.

Starts the dashboard (``mount_dashboard``) on a FastAPI app under uvicorn, opens N websocket
clients on ``/viser`` in a separate process (as browsers are: their receiving and decompressing
costs the server nothing), each sends the camera message a browser sends and then only receives,
and lets every session's loop run for the given time: 1 kHz simulated control rate, 30 Hz
pushes with the real scene, GUI and uPlot messages. Once every tab has its scene, it measures
for ``--seconds``: deadline misses per minute, push and sample rates (1000 samples/s = real
time), dropped samples and the cost of one push per session, bytes received per tab, the
server process's CPU share of the machine's two cores and per thread, and the 1-minute load
average before and after (other work on the machine).

``--advance-hours H`` first steps the first tab H simulated hours (as fast as the loop runs),
so its per-push cost after a long run stands beside the fresh tabs' in the same measurement.

    .venv/bin/python benchmarks/dashboard_bench.py --sessions 8 --seconds 60
    .venv/bin/python benchmarks/dashboard_bench.py --sessions 8 --seconds 30 --advance-hours 24
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import multiprocessing
import os
import socket
import sys
import threading
import time
from dataclasses import dataclass
from typing import Any

import msgspec
import uvicorn
import viser
import websockets
from fastapi import FastAPI
from viser import _messages

from app.dashboard import mount_dashboard


@dataclass(frozen=True)
class BenchPrincipal:
    clinic_id: int
    display_name: str


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


async def _tab(url: str, origin: str, stop: Any, received: Any, index: int) -> None:
    camera = _messages.ViewerCameraMessage(
        wxyz=(1.0, 0.0, 0.0, 0.0), position=(0.45, -0.45, 0.12), fov=1.0, near=0.01, far=100.0,
        image_height=900, image_width=1400, look_at=(0.0, 0.0, -0.05), up_direction=(0.0, 0.0, 1.0),
    )  # fmt: skip
    async with websockets.connect(
        url,
        additional_headers={"Origin": origin, "Cookie": "bench=1"},
        subprotocols=[websockets.Subprotocol(f"viser-v{viser.__version__}")],
        max_size=None,
    ) as ws:
        await ws.send(msgspec.msgpack.encode(camera.as_serializable_dict()))
        while not stop.is_set():
            try:
                raw = await asyncio.wait_for(ws.recv(), timeout=0.5)
            except TimeoutError:
                continue
            except websockets.ConnectionClosed:
                break
            received[index] += len(raw)


def _tabs_process(url: str, origin: str, sessions: int, stop: Any, received: Any) -> None:
    """The browser tabs, in their own process: bytes received per tab into ``received``."""

    async def all_tabs() -> None:
        await asyncio.gather(*(_tab(url, origin, stop, received, i) for i in range(sessions)))

    asyncio.run(all_tabs())


def _advance(session: Any, hours: float) -> float:
    """Step ``session`` ``hours`` simulated hours in one-minute chunks; wall seconds taken."""
    begin = time.monotonic()
    chunk = 60_000
    for _ in range(int(round(hours * 3600 * 1000 / chunk))):
        session.advance(chunk)
    return time.monotonic() - begin


def _thread_cpu_s() -> dict[str, float]:
    """CPU seconds per thread name (Linux /proc; empty elsewhere), summed over equal names."""
    tick = os.sysconf("SC_CLK_TCK")
    out: dict[str, float] = {}
    for thread in threading.enumerate():
        try:
            with open(f"/proc/self/task/{thread.native_id}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        name = thread.name.split("-")[0] if thread.name.startswith("ThreadPool") else thread.name
        out[name] = out.get(name, 0.0) + (int(fields[11]) + int(fields[12])) / tick
    return out


def run(sessions: int, seconds: float, *, advance_hours: float = 0.0) -> dict[str, Any]:
    port = _free_port()
    origin = f"http://127.0.0.1:{port}"

    async def principal(conn: Any, *, touch: bool = True) -> BenchPrincipal | None:
        return BenchPrincipal(1, "bench") if conn.cookies.get("bench") == "1" else None

    app = FastAPI()
    manager = mount_dashboard(app, None, principal_provider=principal, origin_check=lambda c: True)
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True, name="uvicorn+proxy")
    thread.start()
    while not server.started:
        time.sleep(0.05)
    context = multiprocessing.get_context("spawn")
    received = context.Array("q", sessions, lock=False)
    stop = context.Event()
    tabs = context.Process(
        target=_tabs_process,
        args=(f"ws://127.0.0.1:{port}/viser", origin, sessions, stop, received),
        name="bench-tabs",
    )
    tabs.start()
    principal_ = BenchPrincipal(1, "bench")
    deadline = time.monotonic() + 60.0
    while len(manager.sessions_for(principal_)) < sessions and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(1.0)  # every tab has its scene and GUI; measure the steady state from here
    advanced, advance_s = None, 0.0
    if advance_hours > 0:
        advanced = manager.sessions_for(principal_)[0]["session_id"]
        advance_s = _advance(manager.session_for(principal_, advanced), advance_hours)
        time.sleep(1.0)
    load0 = os.getloadavg()[0]
    bytes0 = list(received)
    threads0 = _thread_cpu_s()
    cpu0, wall0 = os.times(), time.monotonic()
    start = {s["session_id"]: s["loop"] for s in manager.sessions_for(principal_)}
    time.sleep(seconds)
    cpu1, wall1 = os.times(), time.monotonic()
    threads1 = _thread_cpu_s()
    end = {s["session_id"]: s for s in manager.sessions_for(principal_)}
    load1 = os.getloadavg()[0]
    bytes_received = [r - b0 for r, b0 in zip(received, bytes0, strict=True)]
    stop.set()
    tabs.join(10)
    server.should_exit = True
    thread.join(5)
    manager.close()
    wall = wall1 - wall0
    cpu = (cpu1.user - cpu0.user) + (cpu1.system - cpu0.system)
    per_session = []
    for sid, state in end.items():
        a, b = start.get(sid), state["loop"]
        if a is None:
            continue
        misses = b["deadline_misses"] - a["deadline_misses"]
        pushes = b["pushes"] - a["pushes"]
        per_session.append(
            {
                "session_id": sid,
                "simulated_time_s": round(state["time_s"], 2),
                "deadline_misses_per_min": round(misses / wall * 60.0, 1),
                "push_rate_hz": round(pushes / wall, 2),
                "simulated_per_wall": round((b["samples"] - a["samples"]) / 1000.0 / wall, 3),
                "skipped_rounds": b["skipped"] - a["skipped"],
                "dropped_samples": b["dropped_samples"] - a["dropped_samples"],
                "step_share_of_wall": round(
                    (b["busy_s"] - a["busy_s"] - (b["push_s"] - a["push_s"])) / wall, 3
                ),
                "push_share_of_wall": round((b["push_s"] - a["push_s"]) / wall, 3),
                "ms_per_push": round((b["push_s"] - a["push_s"]) / max(pushes, 1) * 1e3, 3),
            }
        )
    fresh = [p["ms_per_push"] for p in per_session if p["session_id"] != advanced]
    long_run = next((p for p in per_session if p["session_id"] == advanced), None)
    return {
        "sessions": sessions,
        "seconds": round(wall, 2),
        "load_average_1min": [round(load0, 2), round(load1, 2)],
        "cpu_share_of_2_cores": round(cpu / wall / 2.0, 3),
        # The server's CPU per tab per simulated second (what 8 real-time tabs need, whatever
        # the load: 8 x 125 ms fills one core).
        "cpu_ms_per_tab_simulated_s": round(
            cpu / max(sum(p["simulated_per_wall"] for p in per_session) * wall, 1e-9) * 1e3, 1
        ),
        "cpu_share_of_one_core_per_thread": {
            name: round((threads1[name] - threads0.get(name, 0.0)) / wall, 3)
            for name in sorted(threads1)
            if threads1[name] - threads0.get(name, 0.0) > 0.005 * wall
        },
        "deadline_misses_per_min_total": round(
            sum(p["deadline_misses_per_min"] for p in per_session), 1
        ),
        "min_push_rate_hz": min((p["push_rate_hz"] for p in per_session), default=0.0),
        "min_simulated_per_wall": min((p["simulated_per_wall"] for p in per_session), default=0.0),
        "dropped_samples_total": sum(p["dropped_samples"] for p in per_session),
        "bytes_per_tab_per_s": [round(b / wall) for b in bytes_received],
        "long_run": None
        if long_run is None
        else {
            "advanced_hours": advance_hours,
            "advance_wall_s": round(advance_s, 1),
            "ms_per_push": long_run["ms_per_push"],
            "fresh_tabs_ms_per_push_median": sorted(fresh)[len(fresh) // 2] if fresh else None,
        },
        "per_session": per_session,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sessions", type=int, default=5)
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument(
        "--advance-hours", type=float, default=0.0, help="step the first tab this long first"
    )
    args = parser.parse_args()
    with contextlib.redirect_stdout(sys.stderr):  # viser prints its banner to stdout
        result = run(args.sessions, args.seconds, advance_hours=args.advance_hours)
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
