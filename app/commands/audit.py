"""``kneebrace audit``: the deployment admin's view of the audit log.

    kneebrace audit verify                 check the hash chain; report the first broken row
    kneebrace audit failed-logins [--hours H]
                                           failed logins of unknown names and locked accounts,
                                           counted per name, client address and window

Exit status of ``verify``: 0 intact, 1 broken. Names and addresses are printed with control
characters replaced (an attacker chooses them).
"""

from __future__ import annotations

import argparse
import sys
from datetime import UTC, datetime, timedelta

from app.core.text import printable


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", required=True, metavar="ACTION")
    sub.add_parser("verify", help="check the audit log's hash chain")
    failed = sub.add_parser("failed-logins", help="aggregated failed logins (unknown/locked)")
    failed.add_argument("--hours", type=float, default=24.0, help="look back this far (24)")


def run(args: argparse.Namespace) -> int:
    from app.commands._common import open_database
    from app.services import accounts, audit

    db = open_database()
    try:
        if args.action == "verify":
            with db.read() as session:
                report = audit.verify(session)
            if report.ok:
                print(f"audit chain intact: {report.rows} rows, head {report.head}")
                return 0
            print(
                f"audit chain BROKEN at row id {report.broken_id}: {report.problem} "
                f"({report.rows} rows before it verified)",
                file=sys.stderr,
            )
            return 1
        since = datetime.now(UTC) - timedelta(hours=args.hours)
        rows = accounts.failed_logins(db, since=since)
        print(f"{'window start (UTC)':<26} {'reason':<8} {'count':>6}  address  user name")
        for row in rows:
            print(
                f"{str(row['window_start']):<26} {row['reason']!s:<8} {row['count']:>6}  "
                f"{printable(str(row['address']))}  {printable(str(row['username']))}"
            )
        return 0
    finally:
        db.dispose()
