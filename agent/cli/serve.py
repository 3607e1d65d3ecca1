"""``stepagent serve``: the service (schedules, approvals, the HTTP API, the catalog)."""

from __future__ import annotations

import argparse
import asyncio

from agent.cli.arguments import Subcommands
from agent.settings import Settings

__all__ = ["add_parser", "command"]


def add_parser(sub: Subcommands) -> None:
    """The ``stepagent serve`` arguments."""
    serve = sub.add_parser(
        "serve", help="the service: scheduled and approved tests over an HTTP API, a model catalog"
    )
    serve.add_argument("--host", help="address to listen on (default STEPAGENT_SERVICE_HOST)")
    serve.add_argument("--port", type=int, help="TCP port (default STEPAGENT_SERVICE_PORT)")
    serve.add_argument(
        "--lockstep",
        action="store_true",
        help="simulation only: plant time moves only while tests wait on it (the embedded "
        "one, or a `stepagent sim --lockstep` at STEPAGENT_DCS_ENDPOINT)",
    )
    serve.add_argument(
        "--insecure-http",
        action="store_true",
        help="serve plain HTTP on a host beyond loopback (without it: TLS only there, "
        "STEPAGENT_TLS_CERT and STEPAGENT_TLS_KEY)",
    )


def command(args: argparse.Namespace, settings: Settings) -> int:
    """Serve until stopped."""
    from agent.service.server import serve

    asyncio.run(
        serve(
            settings,
            host=args.host or settings.service_host,
            port=settings.service_port if args.port is None else args.port,
            lockstep=args.lockstep,
            insecure_http=args.insecure_http,
        )
    )
    return 0
