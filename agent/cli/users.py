"""``stepagent users``: the service's users, on its database, each change audited."""

from __future__ import annotations

import argparse
import sys

from agent.cli.arguments import Subcommands
from agent.settings import Settings

__all__ = ["add_parser", "command"]


def add_parser(sub: Subcommands) -> None:
    """The ``stepagent users`` arguments."""
    users = sub.add_parser("users", help="the service's users")
    users_sub = users.add_subparsers(dest="users_command", required=True)
    roles = ["viewer", "operator", "engineer", "admin"]
    add = users_sub.add_parser("add", help="add a user (password from a prompt, or stdin)")
    add.add_argument("name", help="the user's name")
    add.add_argument("--role", required=True, choices=roles)
    users_sub.add_parser("list", help="every user, their role and tokens")
    remove = users_sub.add_parser("remove", help="remove a user (their tokens refused at once)")
    remove.add_argument("name", help="the user's name")
    set_role = users_sub.add_parser("set-role", help="give a user another role")
    set_role.add_argument("name", help="the user's name")
    set_role.add_argument("role", choices=roles)
    set_password = users_sub.add_parser(
        "set-password", help="a new password (from a prompt, or stdin); signs the user out"
    )
    set_password.add_argument("name", help="the user's name")


def command(args: argparse.Namespace, settings: Settings) -> int:
    """``stepagent users add|list|remove|set-role|set-password``: on the service's
    database, each change audited as done from the command line."""
    import getpass
    from datetime import UTC, datetime

    from sqlalchemy.orm import Session

    from agent.service.db import Database, default_url
    from agent.service.schema import AuditRow
    from agent.service.users import Role, add_user, list_users, remove_user, set_password, set_role

    def password() -> str:
        if sys.stdin.isatty():
            return getpass.getpass(f"password for {args.name}: ")
        return sys.stdin.readline().rstrip("\n")

    def audited(session: Session, said: str) -> None:
        session.add(
            AuditRow(
                at=datetime.now(UTC),
                instance=settings.instance[:80],
                user=f"cli ({getpass.getuser()})"[:80],
                action=f"users {args.users_command}",
                status=0,
                detail=said,
            )
        )
        print(said)

    url = settings.database_url.get_secret_value() if settings.database_url else None
    db = Database(url or default_url(settings.data_dir))
    try:
        db.migrate()
        with db.session() as session:
            if args.users_command == "list":
                for e in list_users(session):
                    print(f"{e.name:<24} {e.role.value:<9} signed in {e.tokens}")
            elif args.users_command == "add":
                user = add_user(session, args.name, Role(args.role), password())
                audited(session, f"user {user.name!r} added as {user.role.value}")
            elif args.users_command == "remove":
                remove_user(session, args.name)
                audited(session, f"user {args.name!r} removed, signed out everywhere")
            elif args.users_command == "set-role":
                user = set_role(session, args.name, Role(args.role))
                audited(session, f"user {user.name!r} is now {user.role.value}")
            elif args.users_command == "set-password":
                user = set_password(session, args.name, password())
                audited(session, f"user {user.name!r} has a new password, signed out everywhere")
    finally:
        db.close()
    return 0
