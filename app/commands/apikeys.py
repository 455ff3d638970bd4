"""``kneebrace apikeys``: API keys for clinic software (shown once, stored as sha256).

kneebrace apikeys create --clinic "Clinic A" --name "EHR bridge" [--scope read-write]
kneebrace apikeys list
kneebrace apikeys revoke ID
"""

from __future__ import annotations

import argparse
import sys

from app.security import SCOPES
from app.services import accounts


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", required=True, metavar="ACTION")
    create = sub.add_parser("create", help="create a key (printed once)")
    create.add_argument("--clinic", required=True, help="clinic name")
    create.add_argument("--name", required=True, help="what the key is for")
    create.add_argument("--scope", choices=SCOPES, default="read")
    sub.add_parser("list", help="list keys (never the keys themselves)")
    revoke = sub.add_parser("revoke", help="revoke a key")
    revoke.add_argument("key_id", type=int)


def run(args: argparse.Namespace) -> int:
    from app.commands._common import open_database

    db = open_database()
    try:
        if args.action == "create":
            clinic_id = accounts.clinic_id_by_name(db, args.clinic)
            key_id, key = accounts.create_api_key(
                db, clinic_id=clinic_id, name=args.name, scope=args.scope
            )
            print(f"API key {key_id} ({args.scope}, {args.clinic}); shown only now:")
            print(key)
        elif args.action == "list":
            for k in accounts.list_api_keys(db):
                state = "revoked" if k["revoked"] else "active"
                print(
                    f"{k['id']:>4}  {k['prefix']}...  {k['scope']:<10} {state:<8} "
                    f"{k['clinic']}  {k['name']}  last used {k['last_used_at'] or 'never'}"
                )
        elif args.action == "revoke":
            accounts.revoke_api_key(db, args.key_id)
            print(f"API key {args.key_id} revoked")
    except accounts.AccountError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    finally:
        db.dispose()
    return 0
