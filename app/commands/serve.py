"""``kneebrace serve``: the REST API and the clinician dashboard under uvicorn."""

from __future__ import annotations

import argparse
import sys


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--host", default="127.0.0.1", help="bind address (default 127.0.0.1)")
    parser.add_argument("--port", type=int, default=8000, help="port (default 8000)")
    parser.add_argument("--log-level", default="info", choices=["debug", "info", "warning"])


def public_url(host: str, port: int) -> str:
    """The address a browser on this machine opens (every interface -> 127.0.0.1)."""
    shown = "127.0.0.1" if host in ("0.0.0.0", "::", "") else host
    shown = f"[{shown}]" if ":" in shown else shown
    return f"http://{shown}:{port}"


def run(args: argparse.Namespace) -> int:
    import uvicorn

    from app.core.config import Settings
    from app.main import create_app

    # The served address is what the default allowed Origins and Hosts are derived from.
    settings = Settings(host=args.host, port=args.port)
    app = create_app(settings)
    base = public_url(args.host, args.port)
    print(
        f"kneebrace: dashboard {base}/viser/  REST API {base}/docs",
        file=sys.stderr,
        flush=True,
    )
    # One worker: the SQLite database and the dashboard's live sessions live in this process.
    uvicorn.run(app, host=args.host, port=args.port, log_level=args.log_level)
    return 0
