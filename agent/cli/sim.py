"""``stepagent sim``: serve a simulated plant over OPC UA."""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import signal
import sys
from pathlib import Path

from agent.cli.arguments import Subcommands, default_plant
from agent.settings import Settings

__all__ = ["add_parser", "command"]


def add_parser(sub: Subcommands) -> None:
    """The ``stepagent sim`` arguments."""
    sim = sub.add_parser("sim", help="serve a simulated plant over OPC UA")
    sim.add_argument("--plant", type=Path, help="plant file (default: the fired heater)")
    sim.add_argument("--host", default="127.0.0.1", help="address to listen on")
    sim.add_argument("--port", type=int, default=4840, help="TCP port")
    clock = sim.add_mutually_exclusive_group()
    clock.add_argument(
        "--speed", type=float, default=1.0, help="plant seconds per wall second (free-running)"
    )
    clock.add_argument(
        "--lockstep", action="store_true", help="advance only through Simulation.Advance"
    )
    sim.add_argument(
        "--allow-insecure",
        action="store_true",
        help="also serve the None policy with anonymous access (loopback development only)",
    )
    sim.add_argument(
        "--float32",
        action="append",
        default=[],
        metavar="TAG.PARAM",
        help="serve this analog tag as Float, as many DCSs do (repeat for several)",
    )
    sim.add_argument(
        "--layout",
        choices=["isa", "fieldbus"],
        default="isa",
        help="node names and modes: TAG.PV and mode numbers (isa), or TAG/PV.CV with "
        "Fieldbus target/actual mode bits, DeltaV style (fieldbus)",
    )
    sim.add_argument(
        "--once", action="store_true", help="start, print the endpoint and tags, and stop"
    )


def command(args: argparse.Namespace, settings: Settings) -> int:
    """Serve until SIGINT or SIGTERM (or, ``--once``, print the endpoint and stop)."""
    with contextlib.suppress(KeyboardInterrupt):
        asyncio.run(_run_sim(args, settings))
    return 0


async def _run_sim(args: argparse.Namespace, settings: Settings) -> None:
    from agent.sim import NAMESPACE_URI, Plant, SimServer, load_plant_file
    from agent.sim.security import check_insecure_host, ensure_users

    if args.allow_insecure:
        check_insecure_host(args.host)  # before the credentials file is written
    plant = Plant(load_plant_file(args.plant or default_plant(settings)))
    users, cred_file = ensure_users(settings.sim_users, settings.data_dir)
    server = SimServer(
        plant,
        host=args.host,
        port=args.port,
        lockstep=args.lockstep,
        speed=args.speed,
        allow_insecure=args.allow_insecure,
        users=users,
        pki_dir=settings.data_dir / "sim" / "pki",
        float32=set(args.float32),
        layout=args.layout,
    )
    async with server:
        print(f"stepagent simulated plant '{plant.spec.name}'")
        print(f"  endpoint : {server.endpoint}")
        print(f"  namespace: {NAMESPACE_URI}")
        print(f"  security : {', '.join(server.policies)}")
        print(f"  users    : {', '.join(sorted(users))}", end="")
        print(f" (password in {cred_file})" if cred_file else " (from STEPAGENT_SIM_USERS)")
        clock = "lockstep (call Simulation.Advance)" if args.lockstep else f"x{args.speed:g}"
        print(f"  clock    : {clock}, plant time {plant.now.isoformat()}")
        print(f"  {'tag':<16}{'units':>6}  {'range':<16}{'access':<7}description")
        for name, info in plant.tags.items():
            rng = f"{info.eu_range[0]:g} .. {info.eu_range[1]:g}" if info.eu_range else ""
            access = ("rw" if info.writable else "r") + (" F" if name in args.float32 else "")
            shown = server.served_name(name)  # the NodeId string (the layout's)
            print(f"  {shown:<16}{info.units:>6}  {rng:<16}{access:<7}{info.description}")
        sys.stdout.flush()
        if args.once:
            return
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        async with asyncio.TaskGroup() as tg:
            if not args.lockstep:
                runner = tg.create_task(server.run_free())
            await stop.wait()
            if not args.lockstep:
                runner.cancel()
