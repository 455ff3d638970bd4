"""Frames per second and main-thread load of the dashboard in headless Chromium (software WebGL).

Starts ``kneebrace serve`` on a free port with an empty data dir (as ``make run`` does), signs in
as the first-start admin (changing the one-time password where the server asks for it), lets the
demo patient run, and measures over ``--seconds`` each:

* running, then paused (the Pause button);
* fps = ``requestAnimationFrame`` callbacks per second in the page;
* main-thread load = the growth of Chrome's ``TaskDuration`` metric (DevTools protocol,
  ``Performance.getMetrics``) per second of wall time.

A measurement, not a test (the machine is shared: run before/after in one session and compare
ratios). Prints one JSON line per state.

    .venv/bin/python scripts/measure_dashboard_fps.py --seconds 4
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx

CHROMIUM = "/usr/bin/chromium"
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--no-first-run"]
NEW_PASSWORD = "measure-fps long password"
FPS_SCRIPT = """(ms) => new Promise((done) => {
  let frames = 0; const t0 = performance.now();
  const tick = () => { frames++; if (performance.now() - t0 < ms) requestAnimationFrame(tick);
    else done(frames * 1000 / (performance.now() - t0)); };
  requestAnimationFrame(tick);
})"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _task_s(cdp: Any) -> float:
    metrics = cdp.send("Performance.getMetrics")["metrics"]
    return float(next(m["value"] for m in metrics if m["name"] == "TaskDuration"))


def measure(page: Any, cdp: Any, seconds: float) -> dict[str, float]:
    wall0, task0 = time.monotonic(), _task_s(cdp)
    fps = float(page.evaluate(FPS_SCRIPT, seconds * 1000))
    wall, task = time.monotonic() - wall0, _task_s(cdp) - task0
    return {"fps": round(fps, 1), "main_thread_busy_pct": round(100 * task / wall, 1)}


def main() -> int:
    from playwright.sync_api import sync_playwright

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=4.0)
    parser.add_argument("--width", type=int, default=1366)
    parser.add_argument("--height", type=int, default=768)
    parser.add_argument(
        "--source",
        type=Path,
        default=None,
        help="run the server from this source tree instead (e.g. an exported older commit, "
        "for a before/after comparison in one session)",
    )
    args = parser.parse_args()
    repo = args.source or Path(__file__).resolve().parents[1]
    data_dir = Path(tempfile.mkdtemp(prefix="kneebrace-fps-"))
    port = _free_port()
    base = f"http://127.0.0.1:{port}"
    env = dict(os.environ, KNEEBRACE_DATA_DIR=str(data_dir))
    if args.source is not None:
        env["PYTHONPATH"] = str(args.source)
    kneebrace = Path(sys.executable).with_name("kneebrace")
    server = subprocess.Popen(
        [str(kneebrace), "serve", "--host", "127.0.0.1", "--port", str(port)],
        cwd=repo, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        start_new_session=True,
    )  # fmt: skip
    try:
        for _ in range(300):
            try:
                if httpx.get(f"{base}/health", timeout=1).status_code == 200:
                    break
            except httpx.HTTPError:
                time.sleep(0.2)
        password = (data_dir / "initial-admin-password").read_text().strip()
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            page = browser.new_page(viewport={"width": args.width, "height": args.height})
            page.goto(f"{base}/viser/")
            page.fill("#u", "admin")
            page.fill("#p", password)
            page.click("button[type=submit]")
            first = page.wait_for_selector("#np, canvas", timeout=30_000)
            if first is not None and first.get_attribute("id") == "np":
                page.fill("#np", NEW_PASSWORD)  # the current one is kept from the sign-in
                page.fill("#np2", NEW_PASSWORD)
                page.click("#change button[type=submit]")
            page.wait_for_selector("canvas", timeout=30_000)
            page.wait_for_timeout(5000)  # the first cycles, plots filled
            cdp = page.context.new_cdp_session(page)
            cdp.send("Performance.enable")
            running = measure(page, cdp, args.seconds)
            print(json.dumps({"state": "running", **running}))
            page.get_by_text("Pause", exact=True).click(force=True)
            page.wait_for_timeout(1000)
            paused = measure(page, cdp, args.seconds)
            print(json.dumps({"state": "paused", **paused}))
            browser.close()
    finally:
        server.terminate()
        server.wait(10)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
