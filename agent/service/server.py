"""``stepagent serve``: one long-running process around a :class:`Service`.

On start, in this order: the database migrated; the instance locked (one process per
instance name: a file lock on SQLite, an advisory lock on PostgreSQL, both released by
the kernel or the server when the process dies); an ``admin`` made on a first start; the
simulated heater served in-process when no DCS endpoint is configured; unfinished runs
of this instance recovered; the schedules handed to the scheduler; the HTTP API opened.
On SIGTERM or SIGINT: the scheduler stops, and the password checks (those waiting are
answered 503); every running test is stopped through its return; then the API closes,
giving requests still in progress :data:`SHUTDOWN_GRACE_S`; the process exits without
collecting its heap again (:mod:`agent.service.heap`).
"""

from __future__ import annotations

import asyncio
import fcntl
import os
import signal
from collections.abc import AsyncIterator, Iterator
from contextlib import asynccontextmanager, contextmanager
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

import uvicorn
from fastapi import FastAPI
from sqlalchemy import text

from agent.dcs.client import DcsClient
from agent.dcs.connect import connection_timing, dcs_client
from agent.dcs.simclock import simulation_advance
from agent.errors import SettingsError
from agent.history.verdicts import DriftRule
from agent.logs import get_logger
from agent.plan import Plan
from agent.run.kernel.approval import ApprovalKeys
from agent.run.kernel.lease import LeaseTable
from agent.run.record.clock import Clock, LockstepClock, WallClock
from agent.service.admission import STOP_RESERVE, Admission
from agent.service.api import create_app
from agent.service.approvals import ApprovalLimits
from agent.service.db import Database, default_url, private_dir
from agent.service.health import HealthWatch
from agent.service.heap import exit_stopped, settled_heap
from agent.service.leases import BothLeases, DbLeases
from agent.service.monitoring import Monitor
from agent.service.plans import PlanBook, embedded_endpoint
from agent.service.scheduler import Scheduling
from agent.service.service import DcsFactory, Service, ServiceParts
from agent.service.signin import SignInLimits
from agent.service.surface import Listening, Surface, head_timeout_protocol, listening
from agent.service.users import ensure_admin
from agent.settings import Settings
from agent.sim import NAMESPACE_URI, Plant, SimServer, free_loopback_port, load_plant_file

__all__ = ["Served", "serve", "serving"]

_log = get_logger(__name__)
KEEP_ALIVE_S = 5  # an idle kept-alive connection is closed after this, s (uvicorn's unit)
MAX_HEAD_BYTES = 16 * 1024  # largest request line and headers h11 buffers, bytes
SHUTDOWN_GRACE_S = 2  # the runs back, requests still in progress get this long, s
CONNECTIONS_PER_REQUEST = 4  # connections kept open per request taken at once (idle ones)


@dataclass(frozen=True)
class Served:
    """A service up and listening.

    Attributes
    ----------
    service
        The service.
    url
        Its API's base URL (``http://127.0.0.1:8080``, ``https://`` with TLS).
    listening
        Where and how it listens (TLS or not, the Host names it answers to).
    plant, sim
        The embedded simulated plant and its server, when no DCS is configured.
    admin_password_file
        Where a first start wrote the admin's password (``None`` otherwise).
    recovered
        One line per unfinished run taken up on start.
    """

    service: Service
    url: str
    listening: Listening
    health: HealthWatch
    plant: Plant | None
    sim: SimServer | None
    admin_password_file: Path | None
    recovered: tuple[str, ...]


class _Uvicorn(uvicorn.Server):
    """uvicorn without its own signal handlers: the service decides how it stops."""

    @contextmanager
    def capture_signals(self) -> Iterator[None]:
        yield


@contextmanager
def _instance_lock(db: Database, instance: str, data_dir: Path) -> Iterator[None]:
    """One process per instance name, released however the process ends.

    Raises
    ------
    SettingsError
        When another process runs this instance.
    """
    busy = SettingsError(
        "environment",
        "STEPAGENT_INSTANCE",
        instance,
        "another stepagent serve runs this instance (its lock is held)",
    )
    folder = private_dir(data_dir / "service")
    fd = os.open(folder / "instance.lock", os.O_RDWR | os.O_CREAT, 0o640)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise busy from None
        if db.backend != "postgresql":
            yield
            return
        # Keyed by database and schema as well: the same name in another schema is
        # another set of tables, as far as the service is concerned.
        key = (
            "hashtext(current_database() || '.' || current_schema() || ' stepagent instance '"
            " || :name)"
        )
        with db.engine.connect() as connection:  # held open: the lock lives with it
            got = connection.execute(
                text(f"SELECT pg_try_advisory_lock({key})"), {"name": instance}
            )
            if not got.scalar():
                raise busy
            try:
                yield
            finally:
                connection.execute(text(f"SELECT pg_advisory_unlock({key})"), {"name": instance})
    finally:
        os.close(fd)


def _plant(settings: Settings) -> Plant:
    return Plant(load_plant_file(settings.config_dir / "plants" / "fired_heater.yaml"))


@asynccontextmanager
async def serving(
    settings: Settings,
    *,
    host: str | None = None,
    port: int | None = None,
    lockstep: bool = False,
    plant: Plant | None = None,
    insecure_http: bool = False,
) -> AsyncIterator[Served]:
    """The whole service, for the ``with`` block: built, recovered, scheduled, listening.

    Parameters
    ----------
    settings
        The process's settings (database, instance, DCS endpoint, data directory).
    host, port
        Where the API listens (default from settings; port 0: a free one).
    lockstep
        With the embedded simulation: plant time moves only while tests wait on it
        (tests, demonstrations), instead of in real time.
    plant
        The embedded simulated plant to serve (default: the fired heater).
    insecure_http
        Serve plain HTTP on a host beyond loopback (``--insecure-http``).

    Raises
    ------
    SettingsError
        A host beyond loopback without TLS (and without ``insecure_http``), a TLS
        certificate or key that does not load: before anything is opened or written.
    """
    listen = listening(settings, host or settings.service_host, insecure_http=insecure_http)
    url = settings.database_url.get_secret_value() if settings.database_url else None
    db = Database(url or default_url(settings.data_dir))
    db.migrate()
    try:
        with _instance_lock(db, settings.instance, settings.data_dir):
            async with _built(settings, db, listen, port, lockstep, plant) as served:
                yield served
    finally:
        db.close()


@dataclass(frozen=True)
class _DcsSide:
    """What the service's runs talk to: the embedded simulation (``None`` with a DCS
    configured), the plans offered, how a plan's client is made, the clock the runs
    keep, and the client driving a lockstep simulation at the configured endpoint
    (``None`` otherwise)."""

    sim: SimServer | None
    plans: PlanBook
    dcs: DcsFactory
    clock: Clock
    sim_client: DcsClient | None

    async def close(self) -> None:
        """Close the lockstep client, then stop the embedded simulation."""
        if self.sim_client is not None:
            await self.sim_client.close()
        if self.sim is not None:
            await self.sim.stop()


@asynccontextmanager
async def _built(
    settings: Settings,
    db: Database,
    listen: Listening,
    port: int | None,
    lockstep: bool,
    plant: Plant | None,
) -> AsyncIterator[Served]:
    """The service on ``db``, started in the order the module's docstring gives, and
    stopped as it says: the runs back through their return before the API closes."""
    with db.session() as session:
        admin_file = ensure_admin(session, settings.data_dir / "service")
    keys = ApprovalKeys.load_or_create(settings.data_dir / "keys")
    side = await _dcs_side(settings, lockstep, plant)
    try:  # from here on, a failure to start stops the embedded simulation too
        service = Service(_parts(settings, db, keys, side))
        scheduling = Scheduling(db.url, settings.instance)
        async with service.running():
            recovered = tuple(await service.recover_unfinished())  # before anything else
            await service.schedules.schedule_all(scheduling)
            every = settings.monitor_every_s
            monitor = Monitor(service, every or 3600.0, DriftRule(windows=settings.monitor_windows))
            monitor.register()
            scheduling.put_monitoring(every)
            scheduling.start(service.schedules)

            watch = _health_watch(db, side)
            background: list[asyncio.Task[None]] = [service.spawn(watch.run(), "health")]

            async def health() -> dict[str, Any]:
                return _health(service, scheduling, watch, side.sim)

            app = create_app(
                service,
                token_ttl_s=settings.token_ttl_s,
                health=health,
                signin=_limits(settings),
                site_timezone=settings.site_timezone,
            )
            server = _Uvicorn(_uvicorn_config(app, settings, listen, port))
            listening = service.spawn(server.serve(), "http")
            if side.sim is not None and not lockstep:
                background.append(service.spawn(side.sim.run_free(), "simulated plant"))
            url = await _url_once_started(server, listening, listen)
            try:
                with settled_heap():  # no full collection of the start's heap pauses STOP
                    yield Served(
                        service,
                        url,
                        listen,
                        watch,
                        side.sim.plant if side.sim else None,
                        side.sim,
                        admin_file,
                        recovered,
                    )
            finally:
                scheduling.shutdown()
                monitor.unregister()
                app.state.signin.close()  # its checks answered 503 at once: none holds on
                app.state.trends.close()
                await service.stop_all("the service is stopping")
                server.should_exit = True
                await listening  # within SHUTDOWN_GRACE_S, then what is left is cancelled
                for task in background:
                    task.cancel()
    finally:
        await side.close()


async def _dcs_side(settings: Settings, lockstep: bool, plant: Plant | None) -> _DcsSide:
    """The embedded simulation started (when no DCS endpoint is configured), the plans
    read, and the clock the runs keep: the simulation's in lockstep, else the wall's.
    A failure after the simulation started stops it (its port and task are not left)."""
    sim = await _embedded_sim(settings, lockstep, plant)
    try:
        return await _around(settings, lockstep, sim)
    except BaseException:
        if sim is not None:
            await sim.stop()
        raise


async def _around(settings: Settings, lockstep: bool, sim: SimServer | None) -> _DcsSide:
    """:func:`_dcs_side` once the embedded simulation (if any) runs."""
    clock: Clock = _lockstep_clock(sim) if sim is not None and lockstep else WallClock()
    plans = PlanBook(
        settings.config_dir / "plans",
        embedded=embedded_endpoint(settings.instance) if sim is not None else None,
        endpoint=settings.dcs_endpoint,
    )
    dcs = _dcs_factory(settings, sim)
    sim_client: DcsClient | None = None
    if lockstep and sim is None:
        # A stepagent simulation at the configured endpoint, in lockstep: its clock is
        # driven over OPC UA (Simulation.Advance), as `stepagent run --lockstep` does.
        offered = [e.plan for e in plans.all() if e.plan is not None]
        if not offered:
            raise SettingsError(
                "environment", "STEPAGENT_DCS_ENDPOINT", settings.dcs_endpoint, "no plan names it"
            )
        sim_client = dcs(offered[0])
        try:
            await sim_client.connect()
            driven = await simulation_advance(sim_client)
        except BaseException:
            await sim_client.close()  # a server that is no stepagent simulation: let it go
            raise
        clock = LockstepClock(driven.start, driven.advance)
    return _DcsSide(sim, plans, dcs, clock, sim_client)


async def _embedded_sim(
    settings: Settings, lockstep: bool, plant: Plant | None
) -> SimServer | None:
    """The simulated plant served in-process, started, when no DCS endpoint is set."""
    if settings.dcs_endpoint is not None:
        return None
    sim = SimServer(
        plant or _plant(settings), port=free_loopback_port(), lockstep=lockstep, allow_insecure=True
    )
    await sim.start()
    return sim


def _lockstep_clock(sim: SimServer) -> LockstepClock:
    """The embedded simulation's clock: plant time moves only while a run waits on it."""

    async def advance(seconds: float) -> datetime:
        await sim.advance(seconds)
        return sim.plant.now

    return LockstepClock(sim.plant.now, advance)


def _dcs_factory(settings: Settings, sim: SimServer | None) -> DcsFactory:
    """How a plan's DCS client is made: to the embedded simulation, or as configured."""

    def dcs(plan: Plan) -> DcsClient:
        if sim is not None:
            return DcsClient(
                sim.endpoint,
                NAMESPACE_URI,
                policy="None",
                mode="None",
                node_ids=plan.tags,
                **connection_timing(plan),
            )
        return dcs_client(plan, settings)

    return dcs


def _parts(settings: Settings, db: Database, keys: ApprovalKeys, side: _DcsSide) -> ServiceParts:
    """The service's parts: its database, plans, keys, clock, DCS, runs and leases."""
    runs_dir = settings.data_dir / "runs"
    db_leases = DbLeases(db, settings.instance)
    return ServiceParts(
        db=db,
        instance=settings.instance,
        plans=side.plans,
        keys=keys,
        clock=side.clock,
        dcs=side.dcs,
        runs_dir=runs_dir,
        leases=BothLeases(db_leases, LeaseTable(runs_dir / ".leases")),
        db_leases=db_leases,
        approval_limits=ApprovalLimits(settings.standing_max_days, settings.standing_max_runs),
    )


def _health_watch(db: Database, side: _DcsSide) -> HealthWatch:
    """The watch on the database and the DCS of the first valid plan (if any)."""
    valid = [e.plan for e in side.plans.all() if e.plan is not None]
    if side.sim is not None:  # where it listens now (its plans name it otherwise)
        endpoint: str | None = side.sim.endpoint
    else:
        endpoint = valid[0].server.endpoint if valid else None
    return HealthWatch(db, lambda: side.dcs(valid[0]) if valid else None, endpoint=endpoint)


def _limits(settings: Settings) -> SignInLimits:
    """How password checks are held back, from the settings."""
    return SignInLimits(
        max_failures=settings.signin_max_failures,
        max_failures_per_address=settings.signin_max_failures_per_address,
        window_s=settings.signin_window_s,
        lockout_s=settings.signin_lockout_s,
        workers=settings.signin_workers,
        queue=settings.signin_queue,
    )


def _uvicorn_config(
    app: FastAPI, settings: Settings, listen: Listening, port: int | None
) -> uvicorn.Config:
    """uvicorn around the app: the admission outermost (with STOP's reserve), then the
    surface (hosts, body size, request timeout); no uvicorn-wide limit that would
    refuse a STOP; idle connections bounded by the head-timeout protocol."""
    return uvicorn.Config(
        Admission(
            Surface(
                app,
                hosts=listen.hosts,
                max_body_bytes=settings.service_max_body_bytes,
                timeout_s=settings.service_request_timeout_s,
            ),
            max_requests=settings.service_max_connections,
        ),
        host=listen.host,
        port=settings.service_port if port is None else port,
        log_level="warning",
        lifespan="off",
        http=head_timeout_protocol(
            settings.service_request_timeout_s,
            max_connections=CONNECTIONS_PER_REQUEST * settings.service_max_connections
            + STOP_RESERVE,
        ),
        limit_concurrency=None,  # it would refuse a STOP too: agent.service.admission
        timeout_keep_alive=KEEP_ALIVE_S,
        h11_max_incomplete_event_size=MAX_HEAD_BYTES,
        ssl_certfile=listen.tls_cert,
        ssl_keyfile=listen.tls_key,
        server_header=False,
        timeout_graceful_shutdown=SHUTDOWN_GRACE_S,
    )


async def _url_once_started(
    server: uvicorn.Server, listening: asyncio.Task[None], listen: Listening
) -> str:
    """The API's base URL, once uvicorn listens (a port it cannot take raised here)."""
    while not server.started:
        if listening.done():
            listening.result()  # a port that cannot be taken: raise it here
        await asyncio.sleep(0.01)  # uvicorn has no ready event; startup is ms
    bound = server.servers[0].sockets[0].getsockname()
    shown = f"[{bound[0]}]" if ":" in bound[0] else bound[0]
    return f"{listen.scheme}://{shown}:{bound[1]}"


def _health(
    service: Service, scheduling: Scheduling, watch: HealthWatch, sim: SimServer | None
) -> dict[str, Any]:
    """The whole report, from memory (the API shows only ``status`` to the unsigned)."""
    details = watch.details()
    details["dcs"]["embedded"] = sim is not None
    ok = watch.ok and scheduling.running
    return {
        "status": "ok" if ok else "degraded",
        "instance": service.instance,
        **details,
        "scheduler": {"running": scheduling.running},
        "runs": sorted(service.live),
    }


async def serve(
    settings: Settings, *, host: str, port: int, lockstep: bool, insecure_http: bool = False
) -> None:
    """Run the service until SIGTERM or SIGINT (``stepagent serve``), then end the
    process (status 0) once it has stopped: :func:`~agent.service.heap.exit_stopped`.
    An error on the way out is raised as before."""
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    async with serving(
        settings, host=host, port=port, lockstep=lockstep, insecure_http=insecure_http
    ) as served:
        print(f"stepagent service '{served.service.instance}' at {served.url}", flush=True)
        print(f"  served   : {served.listening.notice}")
        print(f"  answers  : Host {', '.join(served.listening.hosts)}")
        print(f"  API docs : {served.url}/api/v1/docs")
        print(f"  database : {served.service.db.shown}")
        if served.sim is not None:
            clock = "lockstep" if lockstep else "real time"
            print(f"  DCS      : simulated fired heater at {served.sim.endpoint} ({clock})")
        if served.admin_password_file is not None:
            print(f"  first start: user 'admin', password in {served.admin_password_file}")
        for line in served.recovered:
            print(f"  {line}")
        await stop.wait()
        print("stopping: running tests go back through their return first", flush=True)
    # Stopped: every run ended, its catalog row and the audit log written, the database
    # closed. The interpreter's teardown of the heap would take seconds more.
    exit_stopped()
