"""What every example shares: the command line (``--fast``, ``--out``)."""

from __future__ import annotations

import argparse
from pathlib import Path


def parse_args(description: str, argv: list[str] | None = None) -> argparse.Namespace:
    """``--fast`` (a short run, for tests and a first look) and ``--out DIR`` (figures)."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--fast", action="store_true", help="a short run (seconds, not minutes)")
    parser.add_argument(
        "--out", type=Path, default=Path("example_output"), help="folder for figures and tables"
    )
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    return args
