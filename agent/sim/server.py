"""The simulated plant served over OPC UA (asyncua).

Address space (namespace ``urn:stepagent:sim``, see the README):

- ``Objects/<TAG>``: an object per loop or indicator, with variables whose string NodeIds
  are ``TAG.PARAM`` — ``PV``, ``SP``, ``OP`` (AnalogItemType, Double, with EURange and
  EngineeringUnits), ``MODE`` (Int32 with EnumStrings ``MAN``, ``AUTO``, ``CAS`` = 0, 1,
  2) and the tuning ``KC``, ``TI``, ``TD``. Historised variables carry an
  ``HA Configuration`` object (Part 11) and PI-like properties ``Compressing``,
  ``CompDev`` and ``ExcDev``.
- ``Objects/Simulation``: ``SimTime`` (DateTime) and ``SimSeconds`` (Double) and the
  methods ``Advance``, ``InjectDisturbance``, ``SetStatus``, ``Freeze``, ``SetMode``,
  ``OperatorWrite`` and ``SetCompression``.

Writes go to the plant under the DCS rules; a write the mode forbids is answered
``BadNotWritable``, a value outside its range ``BadOutOfRange``, and a value of another
VariantType than the node's ``BadTypeMismatch``.

Sessions end as a server's should: one closed (by the client, or idle past its timeout,
which may be as short as :data:`~agent.sim.sessions.MIN_SESSION_TIMEOUT_S`) refuses
whatever still arrives on it with ``BadSessionClosed`` — a write the network held back
does not land after its session has gone (asyncua's own server would still apply it).

:class:`SimServer` is the server's life (start, stop, outages, the lockstep clock) and the
plant's side of its writes and methods; its parts are modules of their own:
:mod:`~agent.sim.served` (layout, node types, the nodes served), :mod:`~agent.sim.tagnodes`
(the address space from the plant's tags), :mod:`~agent.sim.haconfig` (the history side),
:mod:`~agent.sim.simulation` (the Simulation object and its methods),
:mod:`~agent.sim.writes` (client writes), :mod:`~agent.sim.sessions` and
:mod:`~agent.sim.publishing` (the values served, stamped as a DCS does);
:mod:`~agent.sim.security` the users and certificates.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import socket
from collections.abc import Awaitable, Callable
from datetime import timedelta
from pathlib import Path
from types import TracebackType
from typing import Any, Literal, Self

from asyncua import Server, ua
from asyncua.server.binary_server_asyncio import BinaryServer
from asyncua.server.internal_session import SessionState
from pydantic import SecretStr

from agent.errors import SimulationError
from agent.logs import get_logger
from agent.sim.aspace import (
    paused_collection,
    release_nodes,
    remember_subtypes,
    use_shared_standard_nodes,
)
from agent.sim.compression import CompressionSpec
from agent.sim.haconfig import publish_compression, serve_history
from agent.sim.pid import Mode
from agent.sim.plant import Plant, TagInfo, TagKind, WriteOutcome
from agent.sim.publishing import Publisher
from agent.sim.security import (
    INSECURE_POLICIES,
    SECURE_POLICIES,
    PasswordUserManager,
    check_insecure_host,
    ensure_certificate,
)
from agent.sim.served import FIELDBUS_BITS, ServedLayout, ServedNodes
from agent.sim.sessions import install_sessions
from agent.sim.simulation import SimMethod, add_simulation
from agent.sim.tagnodes import TagNodes
from agent.sim.writes import OUTCOME_STATUS, PlantAttributeService

__all__ = ["NAMESPACE_URI", "SimServer", "free_loopback_port"]

NAMESPACE_URI = "urn:stepagent:sim"
_log = get_logger(__name__)
# Instantiating AnalogItemType copies attributes a VariableType lacks (AccessLevel, ...);
# asyncua warns for each although the instance then gets them set. Keep errors only.
logging.getLogger("asyncua.common.copy_node_util").setLevel(logging.ERROR)


def free_loopback_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now (for a test server)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


class SimServer:
    """The simulated plant behind a real OPC UA server.

    Parameters
    ----------
    plant
        The plant to serve.
    host, port
        Where to listen. Use a loopback address except inside a container.
    lockstep
        Time advances only through ``Simulation.Advance`` (tests, the demo).
    speed
        Free-running speed factor: plant seconds per wall second (ignored in lockstep).
    allow_insecure
        Add the None security policy and anonymous access (loopback ``host`` only).
    users
        ``{name: password}`` for the username/password user manager.
    pki_dir
        Where the server's certificate and key are kept (generated on first start).
    float32
        Tags (``TIC-101.OP``) served as Float instead of Double, as many DCSs keep
        analog values: a client must write a Float, and reads 24-bit values.
    int32
        Tags (``TIC-101.OP``) served as Int32, as some DCSs keep an output: a client must
        write an Int32, and reads the plant's value rounded to a whole number.
    layout
        ``isa``: nodes ``TAG.PV``, ``TAG.MODE`` (a number). ``fieldbus`` (DeltaV style):
        ``TAG/PV.CV``, ``TAG/OUT.CV``, ``TAG/MODE.ACTUAL`` and ``TAG/MODE.TARGET`` as
        Fieldbus bits (see :meth:`served_name`).
    omit
        Plant tags not served at all (``PIC-301.SP``): a DCS whose loop has no such node.
    history_page
        Values per HistoryRead response before a continuation point (servers differ).
    restamp_held
        Held values (set points, outputs, modes, tuning: whatever a person, a controller
        or a client sets) are stamped with the time they last changed, as OPC UA Part 4
        (7.7.3) asks of a source timestamp, and a node is not written again while its
        value and status stand; measurements are stamped every plant step, as a DCS
        scans them. ``True``: every node restamped every step (some servers do).
    clock_offset_s
        How far the DCS's clock runs ahead of the plant's (and so of the agent's), s
        (negative: behind): live source timestamps and the history's alike, as a DCS
        whose clock is off stamps both by it.
    """

    def __init__(
        self,
        plant: Plant,
        *,
        host: str = "127.0.0.1",
        port: int = 4840,
        lockstep: bool = False,
        speed: float = 1.0,
        allow_insecure: bool = False,
        users: dict[str, SecretStr] | None = None,
        pki_dir: Path | None = None,
        float32: frozenset[str] | set[str] = frozenset(),
        int32: frozenset[str] | set[str] = frozenset(),
        layout: Literal["isa", "fieldbus"] = "isa",
        omit: frozenset[str] | set[str] = frozenset(),
        history_page: int = 10_000,
        restamp_held: bool = False,
        clock_offset_s: float = 0.0,
    ) -> None:
        if not (math.isfinite(speed) and speed > 0.0):
            raise SimulationError(f"speed must be > 0, got {speed!r}")
        if allow_insecure:
            check_insecure_host(host)
        if not allow_insecure and pki_dir is None:
            raise SimulationError("a secure server needs pki_dir for its certificate")
        if not allow_insecure and not users:
            raise SimulationError("a secure server needs at least one user")
        self.plant = plant
        self.host = host
        self.port = port
        self.lockstep = lockstep
        self.speed = speed
        self.allow_insecure = allow_insecure
        self._users = users or {}
        self._pki_dir = pki_dir
        analog = {n for n, i in plant.tags.items() if i.kind is TagKind.ANALOG}
        for kind, names in (("Float", float32), ("Int32", int32)):
            if unknown := set(names) - analog:
                raise SimulationError(
                    f"only analog tags can be served as {kind}: {sorted(unknown)}"
                )
        if both := set(float32) & set(int32):
            raise SimulationError(f"served as Float and as Int32: {sorted(both)}")
        self._layout = ServedLayout(layout, frozenset(float32), frozenset(int32))
        self.layout = layout
        unknown = set(omit) - set(plant.tags)
        if unknown:
            raise SimulationError(f"cannot omit tags the plant does not have: {sorted(unknown)}")
        self._omit = frozenset(omit)
        self._history_page = history_page
        self.restamp_held = restamp_held
        self._server = Server(user_manager=PasswordUserManager(self._users, allow_insecure))
        self._ns = 0
        self._served = ServedNodes()
        self._publisher = Publisher(self._server, plant, self._layout, self._served, restamp_held)
        self._clock_offset = timedelta(seconds=clock_offset_s)
        self._publisher.clock_offset = self._clock_offset
        self._lock = asyncio.Lock()
        self._started = False

    # ---------------------------------------------------------------- lifecycle
    @property
    def endpoint(self) -> str:
        """The endpoint URL clients connect to."""
        return f"opc.tcp://{self.host}:{self.port}/stepagent/sim"

    def open_sessions(self) -> int:
        """Client sessions the server holds open now (closed or timed-out ones not)."""
        sessions = self._server.iserver._external_sessions.values()
        return sum(1 for session in sessions if session.state is not SessionState.Closed)

    def client_subscriptions(self) -> int:
        """Subscriptions the server keeps for its clients (not its own history's)."""
        subs = self._server.iserver.subscription_service.subscriptions.values()
        return sum(1 for sub in subs if sub.pub_request_callback is not None)

    @property
    def policies(self) -> list[str]:
        """Security offered, as ``Policy/Mode`` strings."""
        names = [str(p.name).replace("_", "/") for p in SECURE_POLICIES]
        if self.allow_insecure:
            names.insert(0, "None/None")
        return names

    async def start(self) -> None:
        """Build the address space and start listening."""
        srv = self._server
        use_shared_standard_nodes(srv.iserver)
        await srv.init()
        remember_subtypes(srv.iserver)
        srv.set_endpoint(self.endpoint)
        srv.set_server_name(f"stepagent simulated plant: {self.plant.spec.name}")
        await srv.set_application_uri(f"urn:stepagent:sim:{self.plant.spec.name}")
        policies = list(SECURE_POLICIES)
        tokens: list[type] = [ua.UserNameIdentityToken]
        if self.allow_insecure:
            policies = INSECURE_POLICIES + policies
            tokens.append(ua.AnonymousIdentityToken)
            _log.warning(
                "insecure endpoint enabled: no security and anonymous access; "
                "use on loopback for development only",
                endpoint=self.endpoint,
            )
        if self._pki_dir is not None:
            cert, key = await ensure_certificate(
                self._pki_dir, f"urn:stepagent:sim:{self.plant.spec.name}"
            )
            await srv.load_certificate(str(cert))
            await srv.load_private_key(str(key))
        srv.set_security_policy(policies)
        srv.set_identity_tokens(tokens)
        self._ns = await srv.register_namespace(NAMESPACE_URI)
        with paused_collection():  # the plant's nodes: many objects, no cycles
            await self._build()
        iserver = srv.iserver
        install_sessions(iserver)
        iserver.attribute_service = PlantAttributeService(
            iserver.aspace, self._served.by_node, self._write_from_client, self._layout
        )
        serve_history(iserver, self.plant, self._served, self._history_page, self._clock_offset)
        await self._publisher.publish()
        await srv.start()
        self._started = True
        _log.info(
            "simulated plant serving",
            plant=self.plant.spec.name,
            endpoint=self.endpoint,
            lockstep=self.lockstep,
            speed=None if self.lockstep else self.speed,
        )

    def _refuse_connections(self) -> None:
        """Close the listening socket now. asyncua's own stop closes the open connections
        first and the listening socket a loop turn later, so a client reconnecting at
        once could land on the half-stopped server (which a real restart never allows)."""
        bserver = self._server.bserver
        listening = getattr(bserver, "_server", None) if bserver is not None else None
        if listening is not None:
            listening.close()

    async def stop(self) -> None:
        """Stop listening and close every session."""
        if self._started:
            self._started = False
            self._refuse_connections()
            await self._stop_status_clock()
            await self._server.stop()
            release_nodes(self._server.iserver)

    async def _stop_status_clock(self) -> None:
        """End asyncua's ServerStatus clock (a loop writing CurrentTime every wall second)
        now: its own stop waits out the loop's sleep, up to a second per server stop."""
        iserver = self._server.iserver
        task = iserver.time_task
        if task is not None and not task.done():
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
        iserver.time_task = None

    async def network_down(self) -> None:
        """Stop listening and drop every connection, the plant still running (an outage
        as the agent sees it: the server process stopped). :meth:`network_up` restarts."""
        bserver = self._server.bserver
        if bserver is not None:
            self._refuse_connections()
            await bserver.stop()
            self._server.bserver = None
            _log.warning("simulated outage: server not listening", endpoint=self.endpoint)

    async def network_up(self) -> None:
        """Listen again after :meth:`network_down` (clients must reconnect)."""
        if self._server.bserver is None:
            host, port = self._server._get_bind_socket_info()
            bserver = BinaryServer(self._server.iserver, host, port, self._server.limits)
            bserver.set_policies(self._server._policies)
            await bserver.start()
            self._server.bserver = bserver
            _log.warning("simulated outage over: server listening", endpoint=self.endpoint)

    async def __aenter__(self) -> Self:
        await self.start()
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        await self.stop()

    async def run_free(
        self,
        period_s: float = 0.1,
        *,
        wall_clock: Callable[[], float] | None = None,
        sleep: Callable[[float], Awaitable[None]] = asyncio.sleep,
    ) -> None:
        """Advance the plant in real time times ``speed`` until cancelled.

        Parameters
        ----------
        period_s
            Wall-clock interval between advances, s.
        wall_clock
            Monotonic wall time in s (default: the event loop's clock); injected by tests.
        sleep
            Awaits the given wall time in s; injected by tests.
        """
        now = wall_clock or asyncio.get_running_loop().time
        t_wall0 = now()
        t_plant0 = self.plant.t_s
        while True:
            await sleep(period_s)
            target = t_plant0 + (now() - t_wall0) * self.speed
            due = math.floor((target - self.plant.t_s) / self.plant.dt_s + 1e-9) * self.plant.dt_s
            if due > 0:
                await self.advance(due)

    # ---------------------------------------------------------------- time
    async def advance(self, seconds: float) -> float:
        """Advance the plant and publish the new values.

        Parameters
        ----------
        seconds
            Plant time, s.

        Returns
        -------
        float
            New simulation time, s since the plant's start.
        """
        async with self._lock:
            t = self.plant.advance(seconds)
            await self._publisher.publish()
            return t

    # ---------------------------------------------------------------- address space
    async def _build(self) -> None:
        srv = self._server
        await TagNodes(srv, self._ns, self.plant, self._layout, self._omit, self._served).build()
        await add_simulation(
            srv.nodes.objects, self._ns, self.plant, self.lockstep, self._methods(), self._served
        )

    def _methods(self) -> list[SimMethod]:
        """The Simulation object's methods: name, body, input and output types."""
        V = ua.VariantType  # noqa: N806 - a short alias keeps the method table readable
        return [
            SimMethod("Advance", self._m_advance, [V.Double], [V.Double]),
            SimMethod("InjectDisturbance", self._m_disturb, [V.String, V.Double], [V.Double]),
            SimMethod("SetStatus", self._m_status, [V.String, V.Boolean], []),
            SimMethod("Freeze", self._m_freeze, [V.String, V.Boolean], []),
            SimMethod("SetMode", self._m_mode, [V.String, V.Int32], []),
            SimMethod("OperatorWrite", self._m_operator_write, [V.String, V.Double], []),
            SimMethod(
                "SetCompression",
                self._m_compression,
                [V.String, V.Boolean, V.Double, V.Double],
                [],
            ),
        ]

    def served_name(self, name: str) -> str:
        """The NodeId string a plant tag is served under: ``TAG.PARAM`` (ISA), or in the
        Fieldbus layout ``TAG/PV.CV``, ``TAG/SP.CV``, ``TAG/OUT.CV``, ``TAG/MODE.ACTUAL``
        (and ``TAG/MODE.TARGET``), ``TAG/KC.CV`` ... (the watchdog stays as it is)."""
        return self._layout.served_name(name)

    # ---------------------------------------------------------------- publishing
    async def shift_clock(self, seconds: float) -> None:
        """The DCS's clock steps by ``seconds`` (an NTP correction, a restart that lost
        its time): source timestamps move, the plant does not. Published at once."""
        self._publisher.clock_offset += timedelta(seconds=seconds)
        async with self._lock:
            await self._publisher.publish(restamp=True)

    async def _write_from_client(self, info: TagInfo, value: float) -> ua.StatusCode:
        if info.kind is TagKind.MODE and self.layout == "fieldbus":
            modes = {float(bit): float(mode) for mode, bit in FIELDBUS_BITS.items()}
            value = modes.get(value, -1.0)  # a bit this plant's blocks do not have: refused
        async with self._lock:
            outcome = self.plant.write(info.name, value)
            if outcome is WriteOutcome.OK:
                await self._publisher.publish()
        if outcome is not WriteOutcome.OK:
            _log.info(
                "write refused by the plant", tag=info.name, value=value, reason=outcome.value
            )
        return ua.StatusCode(OUTCOME_STATUS[outcome])

    # ---------------------------------------------------------------- methods
    async def _m_advance(self, seconds: float) -> Any:
        if not self.lockstep:
            return ua.StatusCode(ua.StatusCodes.BadInvalidState)
        return [ua.Variant(await self.advance(seconds), ua.VariantType.Double)]

    async def _m_disturb(self, name: str, step: float) -> Any:
        return [ua.Variant(self.plant.inject_disturbance(name, step), ua.VariantType.Double)]

    async def _m_status(self, name: str, good: bool) -> Any:
        self.plant.set_bad(name, not good)
        await self._publisher.publish()
        return []

    async def _m_freeze(self, name: str, frozen: bool) -> Any:
        self.plant.freeze(name, frozen)
        return []

    async def _m_mode(self, tag: str, mode: int) -> Any:
        return await self._m_operator_write(f"{tag}.MODE", float(mode))

    async def _m_operator_write(self, name: str, value: float) -> Any:
        outcome = await self.operator_write(name, value)
        return [] if outcome is WriteOutcome.OK else ua.StatusCode(OUTCOME_STATUS[outcome])

    async def operator_write(self, name: str, value: float) -> WriteOutcome:
        """Write a tag as the operator at the console would (DCS rules), and publish it."""
        async with self._lock:
            outcome = self.plant.write(name, value)
            if outcome is WriteOutcome.OK:
                await self._publisher.publish()
        return outcome

    async def set_mode_as_operator(self, tag: str, mode: Mode) -> WriteOutcome:
        """Change a loop's mode from the operator's console and publish it at once, at
        the plant's instant: a subscriber sees the change even when it goes back before
        the next advance (:meth:`Plant.set_mode_as_operator` alone is served only with
        the next advance's values)."""
        return await self.operator_write(f"{tag}.MODE", float(mode))

    def refuse_subscriptions(self) -> None:
        """From now on CreateSubscription is answered ``BadTooManySubscriptions``: a DCS
        that offers no subscriptions to this client."""
        self._server.iserver.max_subscriptions = 0

    async def _m_compression(self, name: str, on: bool, comp_dev: float, exc_dev: float) -> Any:
        if not (comp_dev >= 0.0 and exc_dev >= 0.0):
            raise SimulationError("CompDev and ExcDev must be >= 0")
        await self.set_compression(name, CompressionSpec(on, exc_dev, comp_dev))
        return []

    async def set_compression(self, name: str, spec: CompressionSpec) -> None:
        """Switch a tag's historian compression and publish its properties.

        Raises
        ------
        SimulationError
            For a tag that is not historised.
        """
        self.plant.set_compression(name, spec)
        await publish_compression(self._server, self.plant, self._served, name)
