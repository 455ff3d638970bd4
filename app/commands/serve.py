"""``kneebrace serve``: the REST API and the clinician dashboard under uvicorn."""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--host", default="127.0.0.1", help="bind address (default 127.0.0.1)")
    parser.add_argument("--port", type=int, default=8000, help="port (default 8000)")
    parser.add_argument("--log-level", default="info", choices=["debug", "info", "warning"])


def run(args: argparse.Namespace) -> int:
    import uvicorn

    from app.main import create_app

    # One worker: the SQLite database and the dashboard's live sessions live in this process.
    uvicorn.run(create_app(), host=args.host, port=args.port, log_level=args.log_level)
    return 0
