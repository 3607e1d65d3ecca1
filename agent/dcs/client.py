"""The read side of the DCS connection (asyncua), with security and a trust list.

Everything that talks OPC UA as a client lives in ``agent/dcs``. Reads return value,
status and source timestamp together (``Client.read_values`` drops the status: no
decision rests on it), in batches within the server's ``MaxNodesPerRead``. EURange and
units are read once per tag. History reads are raw, over a time window, following
continuation points. asyncua's status-code errors become
:class:`~agent.errors.PlantRejectedError`; refused, lost or timed-out connections become
:class:`~agent.errors.TransportError`.

Security: Basic256Sha256 or Aes256Sha256RsaPss in Sign or SignAndEncrypt, user and
password; the client key and certificate are generated once into ``DATA_DIR/pki``
(0700, the key 0600); the server's certificate must match one in
``DATA_DIR/pki/trusted`` (or the plan's file), unless the plan allows trust on first
use, which stores it there once the login succeeded. Either way it must be valid now
and name the endpoint's application URI (see :mod:`agent.dcs.pki`). The None policy
only when the plan says so.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import socket
import struct
from collections.abc import AsyncIterator, Awaitable, Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from pathlib import Path
from types import TracebackType
from typing import Any, Self

from asyncua import Client, ua
from asyncua.crypto import security_policies
from asyncua.ua import uaerrors
from pydantic import SecretStr

from agent.dcs.pki import (
    APP_URI,
    ServerTrust,
    ensure_client_certificate,
    store_trusted,
    trust_server_certificate,
)
from agent.errors import PlantRejectedError, TransportError
from agent.logs import get_logger

__all__ = [
    "EXPLICIT_NODE_ID",
    "NOT_A_NUMBER",
    "SESSION_GONE",
    "TRANSPORT_FAILURES",
    "CompressionInfo",
    "DcsClient",
    "Reading",
    "SessionInfo",
    "TagMeta",
    "node_identity",
]

#: The status of a reading whose status was Good but whose value is not a finite number.
NOT_A_NUMBER = "GoodButNotANumber"
#: What the network (and asyncio's timeouts) raise when a call is not answered.
TRANSPORT_FAILURES: tuple[type[BaseException], ...] = (OSError, TimeoutError, ConnectionError)
#: Bad statuses that say the session or its channel is gone, not that the server refused
#: the request: the connection is lost, and reconnecting (a new session) is the cure.
SESSION_GONE: tuple[type[uaerrors.UaStatusCodeError], ...] = (
    uaerrors.BadSessionIdInvalid,
    uaerrors.BadSessionClosed,
    uaerrors.BadSessionNotActivated,
    uaerrors.BadSecureChannelIdInvalid,
    uaerrors.BadSecureChannelClosed,
    uaerrors.BadSecureChannelTokenUnknown,
    uaerrors.BadTcpSecureChannelUnknown,
    uaerrors.BadConnectionClosed,
    uaerrors.BadNotConnected,
    uaerrors.BadServerNotConnected,
    uaerrors.BadCommunicationError,
    uaerrors.BadServerHalted,
    uaerrors.BadShutdown,
    uaerrors.BadDisconnect,
)

_log = get_logger(__name__)

#: How far back a history read looks for the value in force at its start, days.
HISTORY_LOOKBACK_DAYS = 31
_POLICIES = {
    "Basic256Sha256": security_policies.SecurityPolicyBasic256Sha256,
    "Aes256Sha256RsaPss": security_policies.SecurityPolicyAes256Sha256RsaPss,
}
_MODES = {
    "Sign": ua.MessageSecurityMode.Sign,
    "SignAndEncrypt": ua.MessageSecurityMode.SignAndEncrypt,
}


@dataclass(frozen=True)
class Reading:
    """One value as the server gave it.

    Attributes
    ----------
    value
        The value (NaN when the status is bad or the value is not a number).
    status
        Status code name (``Good``, ``BadSensorFailure``, ...).
    good
        The status is good.
    source_time
        Source timestamp (UTC), or ``None`` when the server sent none.
    """

    value: float
    status: str
    good: bool
    source_time: datetime | None


@dataclass(frozen=True)
class SessionInfo:
    """The OPC UA session requests go out on now, as far as a late write is concerned.

    Attributes
    ----------
    epoch
        Which connection of the client this is (1 for the first; each connect makes a
        new channel and session, so a new epoch).
    timeout_s
        The session timeout the server granted (its revised ``SessionTimeout``), s: once
        no request has reached it for this long, a server closes the session and refuses
        anything still arriving on it.
    """

    epoch: int
    timeout_s: float


@dataclass(frozen=True)
class TagMeta:
    """Static facts of an analog tag: instrument range and units."""

    eu_range: tuple[float, float] | None
    units: str


@dataclass(frozen=True)
class CompressionInfo:
    """What the server says about a tag's historian compression (``None``: not said)."""

    compressing: bool | None
    comp_dev: float | None
    exception_deviation: float | None


def _reset(client: Client) -> None:
    """Drop a client's TCP connection at once, RST and no retransmission of what the
    kernel still holds (see :meth:`DcsClient.close`); its tasks are left to end."""
    protocol = getattr(client.uaclient, "protocol", None)
    transport = getattr(protocol, "transport", None)
    if transport is None:
        return
    sock = transport.get_extra_info("socket")
    if sock is not None:
        with contextlib.suppress(OSError):
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
    transport.abort()
    for name in ("_supervisor_task", "_stale_watchdog_task", "_renew_channel_task"):
        task = getattr(client, name, None)
        if isinstance(task, asyncio.Task) and not task.done():
            task.cancel()


def _reading(dv: ua.DataValue) -> Reading:
    code = dv.StatusCode
    good = code is None or code.is_good()
    name = "Good" if code is None else code.name
    raw = dv.Value.Value if dv.Value is not None else None
    try:
        value = float(raw) if good and raw is not None else math.nan
    except (TypeError, ValueError):
        value = math.nan
    if good and not math.isfinite(value):
        # Good status, but no number (null, a string, NaN): unusable, so bad — never a
        # value to judge a limit, a mode or a takeover on.
        return Reading(math.nan, NOT_A_NUMBER, False, dv.SourceTimestamp)
    return Reading(value, name, good, dv.SourceTimestamp)


#: How a tag map writes a NodeId in full (its namespace index, or ns=0): taken as it is.
#: Any other mapping, and a tag not in the map, is a string identifier in the server's
#: namespace (``namespace_uri``).
EXPLICIT_NODE_ID = ("ns=", "i=", "s=")


def node_identity(tag: str, node_ids: Mapping[str, str], namespace_uri: str) -> str:
    """Which node a logical tag names, as :meth:`DcsClient.node` resolves it, written as
    an (expanded) NodeId string: the tag map's NodeId when it is written in full, else
    ``nsu=NAMESPACE;s=ID``. Two plans that call one node by different logical tags get
    the same string (the same lease, the same "did not finish its return")."""
    given = node_ids.get(tag)
    if given is not None and given.startswith(EXPLICIT_NODE_ID):
        return given
    return f"nsu={namespace_uri};s={given or tag}"


class DcsClient:
    """An OPC UA client for the agent's reads (writes come with the guard).

    Parameters
    ----------
    endpoint
        ``opc.tcp://host:port/path``.
    namespace_uri
        Namespace of the tags' string NodeIds.
    policy, mode
        Security policy and mode names (``None``/``None`` for the unsecured endpoint).
    username, password
        Credentials; ``None`` for anonymous (refused by a well-configured server).
    pki_dir
        Client certificate and the ``trusted`` folder of server certificates.
    server_certificate
        A server certificate file to trust besides the folder.
    trust_on_first_use
        Use an unknown (but valid) server certificate instead of refusing it, and store
        it in the trusted folder once the login succeeded.
    node_ids
        Logical tag -> NodeId string overrides (default: the tag itself).
    timeout_s
        Per-request timeout, s.
    probe_interval_s
        How often asyncua's health probe reads the server's state, s; the probe waits as
        long for its answer (asyncua's default, 1 s each, drops a slow but working link).
    session_timeout_s
        The session timeout asked of the server, s (it may grant another,
        :attr:`SessionInfo.timeout_s`): how long a write held in the network can still
        land after the client gave its session up (asyncua asks for an hour).
    """

    def __init__(
        self,
        endpoint: str,
        namespace_uri: str,
        *,
        policy: str = "Basic256Sha256",
        mode: str = "SignAndEncrypt",
        username: str | None = None,
        password: SecretStr | None = None,
        pki_dir: Path | None = None,
        server_certificate: Path | None = None,
        trust_on_first_use: bool = False,
        node_ids: dict[str, str] | None = None,
        timeout_s: float = 10.0,
        probe_interval_s: float = 5.0,
        session_timeout_s: float = 60.0,
    ) -> None:
        self.endpoint = endpoint
        self.namespace_uri = namespace_uri
        self.policy, self.mode = policy, mode
        self._username, self._password = username, password
        self._pki = pki_dir
        self._server_cert_file = server_certificate
        self._tofu = trust_on_first_use
        self._node_ids = dict(node_ids or {})
        self._timeout = timeout_s
        self._probe_s = probe_interval_s
        self._session_timeout_s = session_timeout_s
        self._client: Client | None = None
        self._ns = 0
        self._max_read = 0
        self._meta: dict[str, TagMeta] = {}
        self.lost = asyncio.Event()
        self.server_started: datetime | None = None
        self.restarts = 0
        self._session = SessionInfo(0, session_timeout_s)

    # ------------------------------------------------------------------ connection
    async def connect(self) -> None:
        """Connect, check the server's certificate, log in, and learn the limits.

        Raises
        ------
        TransportError
            Server unreachable, certificate not trusted, or the session refused.
        """
        client = Client(self.endpoint, timeout=self._timeout, watchdog_intervall=self._probe_s)
        client.application_uri = APP_URI
        client.name = "stepagent"
        client.session_timeout = round(self._session_timeout_s * 1000.0)  # ms
        trust: ServerTrust | None = None
        if self.policy != "None":
            cert, key = await self._client_certificate()
            trust = await self._server_trust()
            await client.set_security(
                _POLICIES[self.policy],
                str(cert),
                str(key),
                server_certificate=trust.der,
                mode=_MODES[self.mode],
            )
        if self._username is not None:
            client.set_user(self._username)
        if self._password is not None:
            client.set_password(self._password.get_secret_value())

        async def on_lost(exc: Exception) -> None:
            if self._client is not client:
                return  # a connection given up before: its end says nothing of this one
            _log.warning("connection to the DCS lost", endpoint=self.endpoint, reason=str(exc))
            self.lost.set()

        client.connection_lost_callback = on_lost
        try:
            async with asyncio.timeout(self._timeout * 2):
                await client.connect()
        except uaerrors.BadUserAccessDenied:
            raise TransportError(
                f"{self.endpoint}: the server refused user {self._username!r} "
                "(wrong user or password)"
            ) from None
        except uaerrors.UaStatusCodeError as exc:
            raise TransportError(f"{self.endpoint}: session refused ({exc})") from None
        except uaerrors.UaError as exc:  # e.g. another certificate in CreateSession
            raise TransportError(f"{self.endpoint}: session refused ({exc})") from None
        except TRANSPORT_FAILURES as exc:
            raise TransportError(
                f"{self.endpoint}: cannot connect ({exc or 'timed out'})"
            ) from None
        if trust is not None:
            await self._store_trust(client, trust)
        self._client = client
        self.lost.clear()
        granted = float(client.session_timeout) / 1000.0
        self._session = SessionInfo(self._session.epoch + 1, granted)
        try:
            self._ns = await client.get_namespace_index(self.namespace_uri)
        except ValueError:
            await client.disconnect()
            self._client = None
            raise TransportError(
                f"{self.endpoint}: the server has no namespace {self.namespace_uri!r}"
            ) from None
        limit = await self._read_raw(
            [ua.NodeId(ua.ObjectIds.Server_ServerCapabilities_OperationLimits_MaxNodesPerRead)]
        )
        self._max_read = int(limit[0].Value.Value or 0) if limit[0].StatusCode.is_good() else 0
        await self._note_server_start()

    async def _note_server_start(self) -> None:
        """Read ``ServerStatus.StartTime``; a new one after a reconnect is a restart."""
        dv = (await self._read_raw([ua.NodeId(ua.ObjectIds.Server_ServerStatus_StartTime)]))[0]
        started = dv.Value.Value if dv.StatusCode.is_good() and dv.Value is not None else None
        if not isinstance(started, datetime):
            return  # a server that does not say: restarts are seen in the data only
        if self.server_started is not None and started != self.server_started:
            self.restarts += 1
            _log.warning(
                "the OPC UA server restarted",
                endpoint=self.endpoint,
                was=self.server_started.isoformat(),
                now=started.isoformat(),
            )
        self.server_started = started

    async def close(self) -> None:
        """Disconnect (quietly when the connection is already gone).

        A connection known to be lost is reset, not closed: its socket goes with
        ``SO_LINGER`` 0, so the kernel drops what it still holds unacknowledged (a
        write's bytes it would retransmit once the route comes back, landing the write
        after the agent gave it up) and sends RST; nothing more is sent on it.
        """
        client, self._client = self._client, None
        if client is not None and self.lost.is_set():
            _reset(client)
            return
        if client is not None:
            try:
                async with asyncio.timeout(self._timeout):
                    await client.disconnect()
            except (*TRANSPORT_FAILURES, uaerrors.UaError) as exc:
                _log.info("disconnect did not complete", reason=str(exc))

    async def reconnect(
        self,
        attempts: int = 5,
        first_delay_s: float = 1.0,
        sleep: Callable[[float], Awaitable[None]] = asyncio.sleep,
    ) -> None:
        """Reconnect with exponential backoff.

        Raises
        ------
        TransportError
            When every attempt failed.
        """
        await self.close()
        delay = first_delay_s
        last: TransportError | None = None
        for attempt in range(1, attempts + 1):
            try:
                await self.connect()
                _log.info("reconnected to the DCS", endpoint=self.endpoint, attempt=attempt)
                return
            except TransportError as exc:
                last = exc
                _log.warning("reconnect failed", attempt=attempt, reason=str(exc))
                if attempt < attempts:  # no wait after the last: the caller decides
                    await sleep(delay)
                    delay *= 2.0
        raise TransportError(f"{self.endpoint}: {attempts} reconnect attempts failed ({last})")

    async def __aenter__(self) -> Self:
        await self.connect()
        return self

    async def __aexit__(
        self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        await self.close()

    async def _client_certificate(self) -> tuple[Path, Path]:
        if self._pki is None:
            raise TransportError("a secure connection needs a PKI directory for its certificate")
        return await ensure_client_certificate(self._pki, APP_URI)

    async def _offered_endpoint(self) -> ua.EndpointDescription:
        """The server's endpoint for this policy and mode, from GetEndpoints."""
        probe = Client(self.endpoint, timeout=self._timeout)
        try:
            async with asyncio.timeout(self._timeout * 2):
                endpoints = await probe.connect_and_get_server_endpoints()
        except (*TRANSPORT_FAILURES, uaerrors.UaError) as exc:
            raise TransportError(
                f"{self.endpoint}: cannot connect ({exc or 'timed out'})"
            ) from None
        uri = _POLICIES[self.policy].URI
        match = [
            e
            for e in endpoints
            if e.SecurityPolicyUri == uri and e.SecurityMode == _MODES[self.mode]
        ]
        if not match:
            offered = sorted(
                {
                    f"{e.SecurityPolicyUri.rsplit('#', 1)[-1]}/{e.SecurityMode.name}"
                    for e in endpoints
                }
            )
            raise TransportError(
                f"{self.endpoint}: no endpoint with {self.policy}/{self.mode} (offered: {offered})"
            )
        return match[0]

    async def _server_trust(self) -> ServerTrust:
        """The server's certificate, if trusted (or new and trusted on first use) and valid."""
        endpoint = await self._offered_endpoint()
        assert self._pki is not None  # _client_certificate ran first
        try:
            return await asyncio.to_thread(
                trust_server_certificate,
                endpoint.ServerCertificate,
                endpoint.Server.ApplicationUri,
                self._pki / "trusted",
                extra=self._server_cert_file,
                tofu=self._tofu,
                now=datetime.now(UTC),  # certificates carry real dates: the wall clock
            )
        except TransportError as exc:
            raise type(exc)(f"{self.endpoint}: {exc}") from None

    async def _store_trust(self, client: Client, trust: ServerTrust) -> None:
        """Store a certificate trusted on first use, now that the login succeeded."""
        try:
            await asyncio.to_thread(store_trusted, trust)
        except OSError as exc:
            async with asyncio.timeout(self._timeout):
                await client.disconnect()
            raise TransportError(
                f"{self.endpoint}: cannot store the server certificate in {trust.store} "
                f"({exc.strerror or exc})"
            ) from None

    # ------------------------------------------------------------------ reads
    @property
    def node_ids(self) -> dict[str, str]:
        """The tag map this client reads and writes through (logical tag -> NodeId)."""
        return dict(self._node_ids)

    def node(self, tag: str) -> ua.NodeId:
        """The NodeId of a logical tag (``TAG.PARAM`` by default)."""
        given = self._node_ids.get(tag)
        if given is not None and given.startswith(EXPLICIT_NODE_ID):
            return ua.NodeId.from_string(given)
        return ua.NodeId(given or tag, self._ns)

    @contextlib.contextmanager
    def translated(self, what: str, node: str = "", *, marks_lost: bool = True) -> Iterator[None]:
        """asyncua's and the network's failures of one service call, as the project's
        (one table, as httpx's ``map_httpcore_exceptions``):

        ========================================== ==========================================
        lower layer                                project
        ========================================== ==========================================
        a Bad status saying the session or its     :class:`TransportError`, and the
        channel is gone (:data:`SESSION_GONE`)     connection is marked lost (a new session
                                                   is the cure, not giving up)
        ``UaStatusCodeError`` (a typed Bad status) :class:`PlantRejectedError` (node, status,
                                                   what): the server answered, and refused
        ``OSError``, ``TimeoutError``,             :class:`TransportError` ("endpoint: what
        ``ConnectionError``                        failed (reason)"), and the connection is
                                                   marked lost
        ========================================== ==========================================

        Parameters
        ----------
        what
            The call, in words (``read``, ``history read``).
        node
            What it was about, for a refusal (default the endpoint).
        marks_lost
            Whether a transport failure marks the connection lost (a bystander's read,
            as the data recorded beside a return, leaves that to the return's own calls).
        """
        try:
            yield
        except SESSION_GONE as exc:
            if marks_lost:
                self.lost.set()
            raise TransportError(
                f"{self.endpoint}: {what} failed (the server says {type(exc).__name__}: the "
                "session is gone)"
            ) from None
        except uaerrors.UaStatusCodeError as exc:
            raise PlantRejectedError(node or self.endpoint, type(exc).__name__, what) from None
        except TRANSPORT_FAILURES as exc:
            if marks_lost:
                self.lost.set()
            raise TransportError(f"{self.endpoint}: {what} failed ({exc or 'timed out'})") from None

    def session(self) -> SessionInfo:
        """The session requests go out on now (epoch 0: never connected)."""
        return self._session

    def _require(self) -> Client:
        if self._client is None:
            raise TransportError(f"{self.endpoint}: not connected")
        return self._client

    async def _read_raw(
        self,
        nodes: Sequence[ua.NodeId],
        attr: int = ua.AttributeIds.Value,
        *,
        marks_lost: bool = True,
    ) -> list[ua.DataValue]:
        client = self._require()
        out: list[ua.DataValue] = []
        size = self._max_read or len(nodes) or 1
        for start in range(0, len(nodes), size):
            params = ua.ReadParameters()
            for nid in nodes[start : start + size]:
                rv = ua.ReadValueId()
                rv.NodeId = nid
                rv.AttributeId = attr
                params.NodesToRead.append(rv)
            with self.translated("read", nodes[start].to_string(), marks_lost=marks_lost):
                async with asyncio.timeout(self._timeout):
                    out.extend(await client.uaclient.read(params))
        return out

    async def read(self, tags: Sequence[str], *, marks_lost: bool = True) -> dict[str, Reading]:
        """Current value, status and source timestamp of each tag, in batches.

        ``marks_lost=False``: a failure raises but does not mark the connection lost (a
        bystander's read must not send the return into a reconnect).

        Raises
        ------
        TransportError
            When the read cannot be sent or answered.
        """
        values = await self._read_raw([self.node(t) for t in tags], marks_lost=marks_lost)
        return {t: _reading(dv) for t, dv in zip(tags, values, strict=True)}

    async def _property(self, tag: str, path: list[str]) -> Any:
        """A property of a tag's node (``None`` when the server has no such property).

        Raises
        ------
        TransportError
            When the connection failed or timed out (nothing is remembered then).
        """
        client = self._require()
        node = client.get_node(self.node(tag))
        try:
            with self.translated(f"{tag} {'/'.join(path)} read", tag):
                async with asyncio.timeout(self._timeout):
                    return await (await node.get_child(path)).read_value()
        except PlantRejectedError:
            return None  # BadNoMatch and kin: the server does not have it
        except uaerrors.UaError:
            return None  # an untyped asyncua error of the same kind

    async def meta(self, tag: str) -> TagMeta:
        """EURange and engineering units of an analog tag, read once and remembered.

        Raises
        ------
        TransportError
            When they could not be read for want of a connection (not remembered).
        """
        if tag not in self._meta:
            r = await self._property(tag, ["0:EURange"])
            eu = await self._property(tag, ["0:EngineeringUnits"])
            try:
                rng = (float(r.Low), float(r.High)) if r is not None else None
            except (AttributeError, TypeError, ValueError):
                rng = None  # not a Range: no instrument range to go by
            units = str(getattr(getattr(eu, "DisplayName", None), "Text", "") or "")
            self._meta[tag] = TagMeta(rng, units)
        return self._meta[tag]

    async def history(self, tag: str, start: datetime, end: datetime) -> list[Reading]:
        """Raw history of a tag between two UTC times, continuation points followed.

        Raises
        ------
        PlantRejectedError
            When the server refuses the history read (not historised, ...).
        """
        client = self._require()
        node = client.get_node(self.node(tag))
        with self.translated("history read", tag):
            async with asyncio.timeout(self._timeout * 6):
                values = await node.read_raw_history(start, end)
        return [_reading(dv) for dv in values]

    async def history_chunks(
        self, tag: str, start: datetime, end: datetime, chunk_s: float
    ) -> AsyncIterator[list[Reading]]:
        """Raw history of a tag in windows of ``chunk_s`` seconds, one read each, every
        read with both time bounds (some servers refuse an open-ended read): days of a
        fast tag arrive a window at a time instead of all at once. The first window
        begins with the value stored last before ``start`` (within
        :data:`HISTORY_LOOKBACK_DAYS`), the one in force there.

        Parameters
        ----------
        tag
            ``TAG.PARAM``.
        start, end
            The window (UTC).
        chunk_s
            Length of each read, s.

        Raises
        ------
        PlantRejectedError
            When the server refuses the history read.
        """
        if not chunk_s > 0:
            raise ValueError(f"chunk_s must be > 0, got {chunk_s!r}")
        # The value in force at the start: the last one stored before it (a value stored
        # on change — a mode — may be days old), read backwards, one value, both bounds.
        client = self._require()
        node = client.get_node(self.node(tag))
        with self.translated("history read", tag):
            async with asyncio.timeout(self._timeout * 6):
                last = await node.read_raw_history(
                    start, start - timedelta(days=HISTORY_LOOKBACK_DAYS), numvalues=1
                )
        before = [_reading(dv) for dv in last[:1]]
        before = [r for r in before if r.source_time is not None and r.source_time < start]
        t = start
        first = True
        while t < end:
            t1 = min(t + timedelta(seconds=chunk_s), end)
            chunk = await self.history(tag, t, t1)
            yield before + chunk if first else chunk
            t, first = t1, False

    async def compression(self, tag: str) -> CompressionInfo:
        """Compression settings from the HA Configuration and vendor properties, if any.

        Raises
        ------
        TransportError
            When the connection failed or timed out.
        """
        ns = self._ns
        compressing = await self._property(tag, [f"{ns}:Compressing"])
        comp_dev = await self._property(tag, [f"{ns}:CompDev"])
        exc_dev = await self._property(tag, ["0:HA Configuration", "0:ExceptionDeviation"])
        return CompressionInfo(
            bool(compressing) if compressing is not None else None,
            float(comp_dev) if comp_dev is not None else None,
            float(exc_dev) if exc_dev is not None else None,
        )
