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
which may be as short as :data:`MIN_SESSION_TIMEOUT_S`) refuses whatever still arrives on
it with ``BadSessionClosed`` — a write the network held back does not land after its
session has gone (asyncua's own server would still apply it).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import socket
from collections.abc import Awaitable, Callable
from dataclasses import replace
from datetime import datetime, timedelta
from pathlib import Path
from types import TracebackType
from typing import Any, Literal, Self

from asyncua import Server, ua
from asyncua.common.instantiate_util import instantiate
from asyncua.common.node import Node
from asyncua.crypto.permission_rules import User, UserRole
from asyncua.server.address_space import AddressSpace, AttributeService
from asyncua.server.binary_server_asyncio import BinaryServer
from asyncua.server.internal_session import InternalSession, SessionState
from pydantic import SecretStr

from agent.errors import SimulationError
from agent.logs import get_logger
from agent.sim.aspace import use_shared_standard_nodes
from agent.sim.compression import CompressionSpec
from agent.sim.history_storage import PlantHistoryStorage
from agent.sim.pid import Mode
from agent.sim.plant import Plant, TagInfo, TagKind, WriteOutcome
from agent.sim.security import (
    INSECURE_POLICIES,
    SECURE_POLICIES,
    PasswordUserManager,
    check_insecure_host,
    ensure_certificate,
)
from agent.sim.units import eu_information

__all__ = ["NAMESPACE_URI", "SimServer", "free_loopback_port"]

NAMESPACE_URI = "urn:stepagent:sim"
_log = get_logger(__name__)
# Instantiating AnalogItemType copies attributes a VariableType lacks (AccessLevel, ...);
# asyncua warns for each although the instance then gets them set. Keep errors only.
logging.getLogger("asyncua.common.copy_node_util").setLevel(logging.ERROR)

_OUTCOME_STATUS = {
    WriteOutcome.OK: ua.StatusCodes.Good,
    WriteOutcome.NOT_WRITABLE: ua.StatusCodes.BadNotWritable,
    WriteOutcome.OUT_OF_RANGE: ua.StatusCodes.BadOutOfRange,
    WriteOutcome.UNKNOWN: ua.StatusCodes.BadNodeIdUnknown,
}

#: The Fieldbus mode bits of the modes the plant's controllers have (the fieldbus layout).
FIELDBUS_BITS: dict[Mode, int] = {Mode.MAN: 16, Mode.AUTO: 8, Mode.CAS: 4}
_ADMIN = User(role=UserRole.Admin)  # the base class's default caller (server-side writes)
_ACCESS_RO = ua.AccessLevel.CurrentRead.mask
_ACCESS_HIST = ua.AccessLevel.HistoryRead.mask
_ACCESS_RW = ua.AccessLevel.CurrentRead.mask | ua.AccessLevel.CurrentWrite.mask


_ANONYMOUS = User(role=UserRole.Anonymous)
#: The shortest session timeout the simulated server grants, s (asyncua's: 5 s).
MIN_SESSION_TIMEOUT_S = 1.0


class _Session(InternalSession):  # type: ignore[misc]  # asyncua is Any to mypy
    """A session that refuses every service once it is closed."""

    def _open(self) -> None:
        if self.state is SessionState.Closed:
            raise ua.uaerrors.BadSessionClosed()

    async def read(self, params: Any) -> Any:
        self._open()
        return await super().read(params)

    async def write(self, params: Any) -> Any:
        self._open()
        return await super().write(params)

    async def history_read(self, params: Any) -> Any:
        self._open()
        return await super().history_read(params)

    async def call(self, params: Any) -> Any:
        self._open()
        return await super().call(params)

    async def browse(self, params: Any) -> Any:
        self._open()
        return await super().browse(params)

    async def translate_browsepaths_to_nodeids(self, params: Any) -> Any:
        self._open()
        return await super().translate_browsepaths_to_nodeids(params)


def _variant_type(
    info: TagInfo, float32: frozenset[str] = frozenset(), int32: frozenset[str] = frozenset()
) -> ua.VariantType:
    if info.kind in (TagKind.MODE, TagKind.COUNTER) or info.name in int32:
        return ua.VariantType.Int32
    return ua.VariantType.Float if info.name in float32 else ua.VariantType.Double


class _PlantAttributeService(AttributeService):  # type: ignore[misc]  # asyncua is Any to mypy
    """Attribute service that sends writes of plant values to the plant."""

    def __init__(
        self,
        aspace: AddressSpace,
        tags: dict[ua.NodeId, TagInfo],
        on_write: Callable[[TagInfo, float], Awaitable[ua.StatusCode]],
        float32: frozenset[str] = frozenset(),
        int32: frozenset[str] = frozenset(),
    ) -> None:
        super().__init__(aspace)
        self._tags = tags
        self._on_write = on_write
        self._float32 = float32
        self._int32 = int32

    async def write(self, params: ua.WriteParameters, user: User = _ADMIN) -> list[ua.StatusCode]:
        results: list[ua.StatusCode] = []
        for wv in params.NodesToWrite:
            info = self._tags.get(wv.NodeId)
            if info is None or wv.AttributeId != ua.AttributeIds.Value:
                results.extend(await super().write(ua.WriteParameters([wv]), user))
                continue
            results.append(await self._write_plant_value(info, wv))
        return results

    async def _write_plant_value(self, info: TagInfo, wv: ua.WriteValue) -> ua.StatusCode:
        if not info.writable:
            return ua.StatusCode(ua.StatusCodes.BadNotWritable)
        if wv.IndexRange:
            return ua.StatusCode(ua.StatusCodes.BadIndexRangeInvalid)
        variant = wv.Value.Value if wv.Value is not None else None
        vtype = _variant_type(info, self._float32, self._int32)
        if variant is None or variant.VariantType != vtype or variant.is_array:
            return ua.StatusCode(ua.StatusCodes.BadTypeMismatch)
        return await self._on_write(info, float(variant.Value))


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
        self._float32 = frozenset(float32)
        self._int32 = frozenset(int32)
        self.layout = layout
        unknown = set(omit) - set(plant.tags)
        if unknown:
            raise SimulationError(f"cannot omit tags the plant does not have: {sorted(unknown)}")
        self._omit = frozenset(omit)
        self._history_page = history_page
        self.restamp_held = restamp_held
        self._held: dict[ua.NodeId, tuple[object, int]] = {}  # node -> (value, status) served
        self._targets: dict[ua.NodeId, str] = {}  # fieldbus: target mode node -> its loop's MODE
        self._server = Server(user_manager=PasswordUserManager(self._users, allow_insecure))
        self._ns = 0
        self._nodes: dict[str, ua.NodeId] = {}
        self._by_node: dict[ua.NodeId, TagInfo] = {}
        self._props: dict[str, dict[str, ua.NodeId]] = {}
        self._simtime: ua.NodeId | None = None
        self._simseconds: ua.NodeId | None = None
        self._lock = asyncio.Lock()
        self._started = False
        self._clock_offset = timedelta(0)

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
        await self._build()
        iserver = srv.iserver
        iserver.min_session_timeout_ms = MIN_SESSION_TIMEOUT_S * 1000.0

        def create_session(name: str, user: Any = _ANONYMOUS, external: bool = False) -> Any:
            return _Session(
                iserver,
                iserver.aspace,
                iserver.subscription_service,
                name,
                user=user,
                external=external,
            )

        iserver.create_session = create_session
        iserver.attribute_service = _PlantAttributeService(
            iserver.aspace, self._by_node, self._write_from_client, self._float32, self._int32
        )
        iserver.history_manager.set_storage(
            PlantHistoryStorage(
                self.plant.historian,
                {
                    self._nodes[n]: n
                    for n, i in self.plant.tags.items()
                    if i.historised and n in self._nodes
                },
                self.plant.start,
                max_values=self._history_page,
            )
        )
        await self._publish()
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
            await self._publish()
            return t

    # ---------------------------------------------------------------- address space
    async def _build(self) -> None:
        srv = self._server
        objects = srv.nodes.objects
        analog_type = srv.get_node(ua.NodeId(ua.ObjectIds.AnalogItemType))
        ha_type = srv.get_node(ua.NodeId(ua.ObjectIds.HistoricalDataConfigurationType))
        tag_objects: dict[str, Node] = {}
        for name, info in self.plant.tags.items():
            if name in self._omit:
                continue
            tag, param = name.rsplit(".", 1)
            if tag not in tag_objects:
                tag_objects[tag] = await objects.add_object(
                    ua.NodeId(tag, self._ns), ua.QualifiedName(tag, self._ns)
                )
            parent = tag_objects[tag]
            served = self.served_name(name)
            nodeid = ua.NodeId(served, self._ns)
            param = served.rsplit("/", 1)[-1] if "/" in served else param
            if info.kind is TagKind.MODE and self.layout == "fieldbus":
                # Target (what the operator asks, writable) and actual (what the block
                # does, read only), each a Fieldbus bit; this plant's blocks never shed.
                target = await parent.add_variable(
                    ua.NodeId(f"{tag}/MODE.TARGET", self._ns),
                    ua.QualifiedName("MODE.TARGET", self._ns),
                    0,
                    ua.VariantType.Int32,
                )
                await target.set_writable(info.writable)
                self._targets[target.nodeid] = name
                self._by_node[target.nodeid] = info
                info = replace(info, writable=False)
            if info.kind is TagKind.ANALOG:
                assert info.eu_range is not None  # analog tags always have a range
                var = (
                    await instantiate(
                        parent,
                        analog_type,
                        nodeid=nodeid,
                        bname=ua.QualifiedName(param, self._ns),
                        dname=ua.LocalizedText(param),
                        instantiate_optional=False,
                    )
                )[0]
                dtype = (
                    ua.ObjectIds.Float
                    if name in self._float32
                    else ua.ObjectIds.Int32
                    if name in self._int32
                    else ua.ObjectIds.Double
                )
                await var.write_attribute(
                    ua.AttributeIds.DataType,
                    ua.DataValue(ua.Variant(ua.NodeId(dtype), ua.VariantType.NodeId)),
                )
                eurange = await var.get_child(["0:EURange"])
                await eurange.write_value(
                    ua.Range(Low=info.eu_range[0], High=info.eu_range[1]),
                    ua.VariantType.ExtensionObject,
                )
                await self._add_units(var, name, info.units)
            elif info.kind is TagKind.MODE:
                var = await parent.add_variable(
                    nodeid, ua.QualifiedName(param, self._ns), 0, ua.VariantType.Int32
                )
                if self.layout == "isa":  # a Fieldbus mode is a bitmask, not an enumeration
                    await var.add_property(
                        ua.NodeId(f"{name}.EnumStrings", self._ns),
                        ua.QualifiedName("EnumStrings", 0),
                        [ua.LocalizedText(m.name) for m in Mode],
                        ua.VariantType.LocalizedText,
                    )
            elif info.kind is TagKind.COUNTER:
                var = await parent.add_variable(
                    nodeid, ua.QualifiedName(param, self._ns), 0, ua.VariantType.Int32
                )
            else:
                var = await parent.add_variable(
                    nodeid, ua.QualifiedName(param, self._ns), 0.0, ua.VariantType.Double
                )
                if info.units:
                    await self._add_units(var, name, info.units)
            await var.write_attribute(
                ua.AttributeIds.Description,
                ua.DataValue(
                    ua.Variant(ua.LocalizedText(info.description), ua.VariantType.LocalizedText)
                ),
            )
            access = (_ACCESS_RW if info.writable else _ACCESS_RO) | (
                _ACCESS_HIST if info.historised else 0
            )
            for attr in (ua.AttributeIds.AccessLevel, ua.AttributeIds.UserAccessLevel):
                await var.write_attribute(
                    attr, ua.DataValue(ua.Variant(access, ua.VariantType.Byte))
                )
            if info.historised:
                await var.write_attribute(
                    ua.AttributeIds.Historizing,
                    ua.DataValue(ua.Variant(True, ua.VariantType.Boolean)),
                )
                await self._add_history_config(var, name, info, ha_type)
            self._nodes[name] = nodeid
            self._by_node[nodeid] = info
        await self._build_simulation(objects)

    def served_name(self, name: str) -> str:
        """The NodeId string a plant tag is served under: ``TAG.PARAM`` (ISA), or in the
        Fieldbus layout ``TAG/PV.CV``, ``TAG/SP.CV``, ``TAG/OUT.CV``, ``TAG/MODE.ACTUAL``
        (and ``TAG/MODE.TARGET``), ``TAG/KC.CV`` ... (the watchdog stays as it is)."""
        tag, param = name.rsplit(".", 1)
        if self.layout == "isa" or tag == "WATCHDOG":
            return name
        fieldbus = {"OP": "OUT.CV", "MODE": "MODE.ACTUAL"}
        return f"{tag}/{fieldbus.get(param, f'{param}.CV')}"

    async def _add_units(self, var: Node, name: str, units: str) -> None:
        await var.add_property(
            ua.NodeId(f"{name}.EngineeringUnits", self._ns),
            ua.QualifiedName("EngineeringUnits", 0),
            eu_information(units),
            ua.VariantType.ExtensionObject,
            ua.NodeId(ua.ObjectIds.EUInformation),
        )

    async def _add_history_config(self, var: Node, name: str, info: TagInfo, ha_type: Node) -> None:
        ha = (
            await instantiate(
                var,
                ha_type,
                nodeid=ua.NodeId(f"{name}.HAConfiguration", self._ns),
                bname=ua.QualifiedName("HA Configuration", 0),
                dname=ua.LocalizedText("HA Configuration"),
                instantiate_optional=True,
            )
        )[0]
        # Part 11 links the configuration with HasHistoricalConfiguration (a HasComponent subtype).
        await var.delete_reference(ha, ua.ObjectIds.HasComponent, forward=True, bidirectional=True)
        await var.add_reference(
            ha, ua.ObjectIds.HasHistoricalConfiguration, forward=True, bidirectional=True
        )
        scan_ms = self.plant.spec.scan_s * 1000.0
        await (await ha.get_child(["0:Stepped"])).write_value(
            info.kind is TagKind.MODE, ua.VariantType.Boolean
        )
        await (await ha.get_child(["0:MinTimeInterval"])).write_value(
            scan_ms, ua.VariantType.Double
        )
        await (await ha.get_child(["0:MaxTimeInterval"])).write_value(
            scan_ms, ua.VariantType.Double
        )
        await (await ha.get_child(["0:StartOfArchive"])).write_value(
            self.plant.start, ua.VariantType.DateTime
        )
        await (await ha.get_child(["0:StartOfOnlineArchive"])).write_value(
            self.plant.start, ua.VariantType.DateTime
        )
        fmt = await ha.get_child(["0:ExceptionDeviationFormat"])
        await fmt.write_value(ua.ExceptionDeviationFormat.AbsoluteValue, ua.VariantType.Int32)
        props = {
            "ExceptionDeviation": (await ha.get_child(["0:ExceptionDeviation"])).nodeid,
        }
        for pname, vtype, value in (
            ("Compressing", ua.VariantType.Boolean, False),
            ("CompDev", ua.VariantType.Double, 0.0),
            ("ExcDev", ua.VariantType.Double, 0.0),
        ):
            prop = await var.add_property(
                ua.NodeId(f"{name}.{pname}", self._ns),
                ua.QualifiedName(pname, self._ns),
                value,
                vtype,
            )
            props[pname] = prop.nodeid
        self._props[name] = props
        await self._publish_compression(name)

    async def _publish_compression(self, name: str) -> None:
        spec = self.plant.historian.archives[name].spec
        props = self._props[name]
        srv = self._server
        await srv.write_attribute_value(
            props["Compressing"], ua.DataValue(ua.Variant(spec.compressing, ua.VariantType.Boolean))
        )
        await srv.write_attribute_value(
            props["CompDev"], ua.DataValue(ua.Variant(spec.comp_dev, ua.VariantType.Double))
        )
        await srv.write_attribute_value(
            props["ExcDev"], ua.DataValue(ua.Variant(spec.exc_dev, ua.VariantType.Double))
        )
        await srv.write_attribute_value(
            props["ExceptionDeviation"],
            ua.DataValue(
                ua.Variant(spec.exc_dev if spec.compressing else 0.0, ua.VariantType.Double)
            ),
        )

    async def _build_simulation(self, objects: Node) -> None:
        ns = self._ns
        sim = await objects.add_object(
            ua.NodeId("Simulation", ns), ua.QualifiedName("Simulation", ns)
        )
        simtime = await sim.add_variable(
            ua.NodeId("Simulation.SimTime", ns),
            ua.QualifiedName("SimTime", ns),
            self.plant.now,
            ua.VariantType.DateTime,
        )
        simsec = await sim.add_variable(
            ua.NodeId("Simulation.SimSeconds", ns),
            ua.QualifiedName("SimSeconds", ns),
            self.plant.t_s,
            ua.VariantType.Double,
        )
        self._simtime, self._simseconds = simtime.nodeid, simsec.nodeid
        await sim.add_property(
            ua.NodeId("Simulation.Lockstep", ns),
            ua.QualifiedName("Lockstep", ns),
            self.lockstep,
            ua.VariantType.Boolean,
        )
        await sim.add_property(
            ua.NodeId("Simulation.Plant", ns),
            ua.QualifiedName("Plant", ns),
            self.plant.spec.name,
            ua.VariantType.String,
        )
        V = ua.VariantType  # noqa: N806 - a short alias keeps the method table readable
        methods: list[
            tuple[str, Callable[..., Awaitable[Any]], list[ua.VariantType], list[ua.VariantType]]
        ] = [
            ("Advance", self._m_advance, [V.Double], [V.Double]),
            ("InjectDisturbance", self._m_disturb, [V.String, V.Double], [V.Double]),
            ("SetStatus", self._m_status, [V.String, V.Boolean], []),
            ("Freeze", self._m_freeze, [V.String, V.Boolean], []),
            ("SetMode", self._m_mode, [V.String, V.Int32], []),
            ("OperatorWrite", self._m_operator_write, [V.String, V.Double], []),
            ("SetCompression", self._m_compression, [V.String, V.Boolean, V.Double, V.Double], []),
        ]
        for name, func, inputs, outputs in methods:
            await sim.add_method(
                ua.NodeId(f"Simulation.{name}", ns),
                ua.QualifiedName(name, ns),
                self._bind(inputs, func),
                inputs,
                outputs,
            )

    # ---------------------------------------------------------------- publishing
    def _datavalue(self, name: str, when: datetime) -> ua.DataValue:
        info = self.plant.tags[name]
        if not self.plant.is_good(name):
            return ua.DataValue(
                StatusCode=ua.StatusCode(ua.StatusCodes.BadSensorFailure),
                SourceTimestamp=when,
                ServerTimestamp=when,
            )
        value = self.plant.value(name)
        if info.kind is TagKind.MODE and self.layout == "fieldbus":
            value = float(FIELDBUS_BITS[Mode(round(value))])
        vtype = _variant_type(info, self._float32, self._int32)
        # An Int32 node holds whole numbers: an analog value is served rounded.
        variant = ua.Variant(round(value) if vtype is ua.VariantType.Int32 else value, vtype)
        return ua.DataValue(
            variant, ua.StatusCode(ua.StatusCodes.Good), SourceTimestamp=when, ServerTimestamp=when
        )

    async def shift_clock(self, seconds: float) -> None:
        """The DCS's clock steps by ``seconds`` (an NTP correction, a restart that lost
        its time): source timestamps move, the plant does not. Published at once."""
        self._clock_offset += timedelta(seconds=seconds)
        async with self._lock:
            await self._publish(restamp=True)

    def _is_held(self, info: TagInfo) -> bool:
        """A value someone sets (stamped when it changes), not a measurement."""
        return not self.restamp_held and (info.writable or info.kind is not TagKind.ANALOG)

    async def _publish(self, restamp: bool = False) -> None:
        """Serve the plant's values now: measurements stamped now, held values only
        where they changed (``restamp``: every node stamped now, a clock step)."""
        when = self.plant.now + self._clock_offset
        srv = self._server
        nodes = [*self._nodes.items(), *((name, node) for node, name in self._targets.items())]
        for name, nodeid in nodes:
            dv = self._datavalue(name, when)
            if self._is_held(self.plant.tags[name]) and not restamp:
                served = (dv.Value.Value if dv.Value is not None else None, dv.StatusCode.value)
                if self._held.get(nodeid) == served:
                    continue  # its value stands: its source timestamp is its last change's
                self._held[nodeid] = served
            await srv.write_attribute_value(nodeid, dv)
        if self._simtime is not None and self._simseconds is not None:
            await srv.write_attribute_value(
                self._simtime, ua.DataValue(ua.Variant(self.plant.now, ua.VariantType.DateTime))
            )
            await srv.write_attribute_value(
                self._simseconds, ua.DataValue(ua.Variant(self.plant.t_s, ua.VariantType.Double))
            )

    async def _write_from_client(self, info: TagInfo, value: float) -> ua.StatusCode:
        if info.kind is TagKind.MODE and self.layout == "fieldbus":
            modes = {float(bit): float(mode) for mode, bit in FIELDBUS_BITS.items()}
            value = modes.get(value, -1.0)  # a bit this plant's blocks do not have: refused
        async with self._lock:
            outcome = self.plant.write(info.name, value)
            if outcome is WriteOutcome.OK:
                await self._publish()
        if outcome is not WriteOutcome.OK:
            _log.info(
                "write refused by the plant", tag=info.name, value=value, reason=outcome.value
            )
        return ua.StatusCode(_OUTCOME_STATUS[outcome])

    # ---------------------------------------------------------------- methods
    def _bind(
        self, types: list[ua.VariantType], body: Callable[..., Awaitable[Any]]
    ) -> Callable[..., Awaitable[Any]]:
        """An asyncua method callback: check the argument types, run, map refusals."""

        async def callback(parent: ua.NodeId, *args: ua.Variant) -> Any:
            if len(args) != len(types) or any(
                not isinstance(a, ua.Variant) or a.VariantType != t
                for a, t in zip(args, types, strict=True)
            ):
                return ua.StatusCode(ua.StatusCodes.BadTypeMismatch)
            try:
                return await body(*(a.Value for a in args))
            except SimulationError as exc:
                _log.info("scenario method refused", reason=str(exc))
                return ua.StatusCode(ua.StatusCodes.BadInvalidArgument)

        return callback

    async def _m_advance(self, seconds: float) -> Any:
        if not self.lockstep:
            return ua.StatusCode(ua.StatusCodes.BadInvalidState)
        return [ua.Variant(await self.advance(seconds), ua.VariantType.Double)]

    async def _m_disturb(self, name: str, step: float) -> Any:
        return [ua.Variant(self.plant.inject_disturbance(name, step), ua.VariantType.Double)]

    async def _m_status(self, name: str, good: bool) -> Any:
        self.plant.set_bad(name, not good)
        await self._publish()
        return []

    async def _m_freeze(self, name: str, frozen: bool) -> Any:
        self.plant.freeze(name, frozen)
        return []

    async def _m_mode(self, tag: str, mode: int) -> Any:
        return await self._m_operator_write(f"{tag}.MODE", float(mode))

    async def _m_operator_write(self, name: str, value: float) -> Any:
        outcome = await self.operator_write(name, value)
        return [] if outcome is WriteOutcome.OK else ua.StatusCode(_OUTCOME_STATUS[outcome])

    async def operator_write(self, name: str, value: float) -> WriteOutcome:
        """Write a tag as the operator at the console would (DCS rules), and publish it."""
        async with self._lock:
            outcome = self.plant.write(name, value)
            if outcome is WriteOutcome.OK:
                await self._publish()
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
        await self._publish_compression(name)
