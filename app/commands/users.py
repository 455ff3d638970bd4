"""``kneebrace users``: clinician accounts and clinics from the command line.

    kneebrace users add NAME --clinic "Clinic A" [--role admin] [--create-clinic]
    kneebrace users list
    kneebrace users set-password NAME
    kneebrace users disable NAME | enable NAME
    kneebrace users set-clinic NAME --clinic "Clinic B"
    kneebrace users clinics | add-clinic "Clinic B"

Passwords are read from the terminal (or ``--password-stdin``) and never echoed; ``add``
without a password generates one and prints it once.
"""

from __future__ import annotations

import argparse
import getpass
import sys

from app.security import ROLES, generate_password
from app.services import accounts


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", required=True, metavar="ACTION")
    add = sub.add_parser("add", help="create a user")
    add.add_argument("username")
    add.add_argument("--clinic", required=True, help="clinic name")
    add.add_argument("--role", choices=ROLES, default="clinician")
    add.add_argument("--create-clinic", action="store_true", help="create the clinic if new")
    add.add_argument("--password-stdin", action="store_true", help="read the password from stdin")
    sub.add_parser("list", help="list users")
    pw = sub.add_parser("set-password", help="set a new password (ends the user's sessions)")
    pw.add_argument("username")
    pw.add_argument("--password-stdin", action="store_true")
    for name in ("disable", "enable"):
        p = sub.add_parser(name, help=f"{name} a user")
        p.add_argument("username")
    sc = sub.add_parser("set-clinic", help="move a user to another clinic")
    sc.add_argument("username")
    sc.add_argument("--clinic", required=True)
    sub.add_parser("clinics", help="list clinics")
    ac = sub.add_parser("add-clinic", help="create a clinic")
    ac.add_argument("name")


def _password(args: argparse.Namespace, *, generate: bool) -> tuple[str, bool]:
    if args.password_stdin:
        return sys.stdin.readline().rstrip("\n"), False
    if generate and not sys.stdin.isatty():
        return generate_password(), True
    first = getpass.getpass("new password: ")
    if not first and generate:
        return generate_password(), True
    if getpass.getpass("repeat: ") != first:
        raise accounts.AccountError("the passwords differ")
    return first, False


def run(args: argparse.Namespace) -> int:
    from app.commands._common import open_database

    db = open_database()
    try:
        if args.action == "add":
            if args.create_clinic:
                clinic_id = accounts.get_or_create_clinic(db, args.clinic)
            else:
                clinic_id = accounts.clinic_id_by_name(db, args.clinic)
            password, generated = _password(args, generate=True)
            user_id = accounts.create_user(
                db, username=args.username, password=password, role=args.role, clinic_id=clinic_id
            )
            print(f"created user {args.username!r} (id {user_id}, {args.role}, {args.clinic})")
            if generated:
                print(f"one-time password (shown only now): {password}")
        elif args.action == "list":
            for u in accounts.list_users(db):
                state = "disabled" if u["disabled"] else "active"
                print(f"{u['id']:>4}  {u['username']:<24} {u['role']:<10} {state:<9} {u['clinic']}")
        elif args.action == "set-password":
            password, _ = _password(args, generate=False)
            accounts.set_password(db, args.username, password)
            print(f"password of {args.username!r} changed; their sessions were ended")
        elif args.action in ("disable", "enable"):
            accounts.set_disabled(db, args.username, args.action == "disable")
            print(f"{args.username!r} {args.action}d")
        elif args.action == "set-clinic":
            accounts.set_clinic(db, args.username, accounts.clinic_id_by_name(db, args.clinic))
            print(f"{args.username!r} moved to {args.clinic!r}")
        elif args.action == "clinics":
            for clinic_id, name in accounts.list_clinics(db):
                print(f"{clinic_id:>4}  {name}")
        elif args.action == "add-clinic":
            print(f"clinic {args.name!r} has id {accounts.get_or_create_clinic(db, args.name)}")
    except accounts.AccountError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    finally:
        db.dispose()
    return 0
