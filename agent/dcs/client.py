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

:class:`DcsClient` is the connection (connect, reconnect, restarts, the session) and its
reads; its parts are modules of their own, and their names are importable from here:
:mod:`~agent.dcs.security` (the secure channel), :mod:`~agent.dcs.failures` (the
lower layers' failures as the project's), :mod:`~agent.dcs.session` (the session, the
reset of a lost connection), :mod:`~agent.dcs.reading` (:class:`Reading`),
:mod:`~agent.dcs.nodes` (the tag map), :mod:`~agent.dcs.history` (chunked history
reads) and :mod:`~agent.dcs.meta` (:class:`TagMeta`, :class:`CompressionInfo`).
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator, Awaitable, Callable, Iterator, Sequence
from datetime import datetime
from pathlib import Path
from types import TracebackType
from typing import Any, Self

from asyncua import Client, ua
from asyncua.ua import uaerrors
from pydantic import SecretStr

from agent.dcs import failures
from agent.dcs.failures import SESSION_GONE, TRANSPORT_FAILURES
from agent.dcs.history import HISTORY_LOOKBACK_DAYS as HISTORY_LOOKBACK_DAYS
from agent.dcs.history import in_force_at, raw_samples, windows
from agent.dcs.meta import CompressionInfo, TagMeta, compression_info, tag_meta
from agent.dcs.nodes import EXPLICIT_NODE_ID, node_id, node_identity
from agent.dcs.pki import APP_URI, ServerTrust
from agent.dcs.reading import NOT_A_NUMBER, Reading, reading_of
from agent.dcs.security import ClientSecurity
from agent.dcs.session import SessionInfo, no_stale_recreate, reset
from agent.errors import PlantRejectedError, TransportError
from agent.logs import get_logger
from agent.records.samples import Samples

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

_log = get_logger(__name__)
#: How many times a chunked history read reconnects and reads a window again after its
#: connection was lost during it (each reconnect itself tries five times, backing off).
HISTORY_READ_AGAIN = 3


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
        self._security = ClientSecurity(
            endpoint,
            policy,
            mode,
            pki_dir,
            server_certificate,
            trust_on_first_use,
            timeout_s,
        )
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

        A connect that does not complete (refused, over its bound, cancelled by a STOP)
        drops its TCP connection at once (:func:`~agent.dcs.session.reset`): asyncua
        lets go of the socket only on an ``Exception`` (not on the cancellation of a
        bound or a STOP), and a graceful close would wait on a server not answering.

        Raises
        ------
        TransportError
            Server unreachable, certificate not trusted, or the session refused.
        """
        client = Client(self.endpoint, timeout=self._timeout, watchdog_intervall=self._probe_s)
        try:
            await self._connect(client)
        except BaseException:  # nothing of a connect that did not complete is kept
            if self._client is client:
                self._client = None
            reset(client)
            raise

    async def _connect(self, client: Client) -> None:
        """:meth:`connect` with its asyncua client made."""
        client.application_uri = APP_URI
        client.name = "stepagent"
        client.session_timeout = round(self._session_timeout_s * 1000.0)  # ms
        trust: ServerTrust | None = None
        if self.policy != "None":
            trust = await self._security.secure(client)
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
                f"{self.endpoint}: cannot connect ({str(exc) or 'timed out'})"
            ) from None
        no_stale_recreate(client)
        if trust is not None:
            await self._security.store(client, trust)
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
            reset(client)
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

    # ------------------------------------------------------------------ reads
    @property
    def node_ids(self) -> dict[str, str]:
        """The tag map this client reads and writes through (logical tag -> NodeId)."""
        return dict(self._node_ids)

    def node(self, tag: str) -> ua.NodeId:
        """The NodeId of a logical tag (``TAG.PARAM`` by default)."""
        return node_id(tag, self._node_ids, self._ns)

    @contextlib.contextmanager
    def translated(self, what: str, node: str = "", *, marks_lost: bool = True) -> Iterator[None]:
        """asyncua's and the network's failures of one service call, as the project's
        (one table, :func:`agent.dcs.failures.translated`'s): a Bad status saying the
        session is gone, and a network failure, are a :class:`TransportError` (the
        connection marked lost, unless ``marks_lost`` is false); any other Bad status a
        :class:`PlantRejectedError` naming ``node`` (default the endpoint) and ``what``.
        """
        with failures.translated(self.endpoint, self.lost, what, node, marks_lost=marks_lost):
            yield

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
            # Both: a server that stamps no source time still says when it had the value.
            params.TimestampsToReturn = ua.TimestampsToReturn.Both
            for nid in nodes[start : start + size]:
                rv = ua.ReadValueId()
                rv.NodeId = nid
                rv.AttributeId = attr
                params.NodesToRead.append(rv)
            with self.translated("read", nodes[start].to_string(), marks_lost=marks_lost):
                async with asyncio.timeout(self._timeout):
                    got = await client.uaclient.read(params)
            if len(got) != len(params.NodesToRead):  # a reply no value can be taken from
                raise PlantRejectedError(
                    nodes[start].to_string(),
                    f"{len(got)} values for the {len(params.NodesToRead)} nodes read",
                    "a malformed reply",
                )
            out.extend(got)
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
        return {t: reading_of(dv) for t, dv in zip(tags, values, strict=True)}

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
            self._meta[tag] = tag_meta(r, eu)
        return self._meta[tag]

    async def history(self, tag: str, start: datetime, end: datetime) -> list[Reading]:
        """Raw history of a tag between two UTC times, continuation points followed.

        Raises
        ------
        PlantRejectedError
            When the server refuses the history read (not historised, ...).
        """
        return [reading_of(dv) for dv in await self._raw_history(tag, start, end)]

    async def history_samples(self, tag: str, start: datetime, end: datetime) -> Samples:
        """:meth:`history` as arrays (:class:`~agent.records.samples.Samples`) for the
        records pipeline: each reply decoded off the wire into them
        (:func:`~agent.dcs.history.raw_samples`), no DataValue object made per value.

        Raises
        ------
        PlantRejectedError
            When the server refuses the history read (not historised, ...).
        """
        client = self._require()
        with self.translated("history read", tag):
            async with asyncio.timeout(self._timeout * 6):
                return await raw_samples(
                    client.uaclient, client.get_node(self.node(tag)).nodeid, start, end
                )

    async def _raw_history(self, tag: str, start: datetime, end: datetime) -> list[ua.DataValue]:
        client = self._require()
        node = client.get_node(self.node(tag))
        with self.translated("history read", tag):
            async with asyncio.timeout(self._timeout * 6):
                try:
                    values: list[ua.DataValue] = await node.read_raw_history(start, end)
                except uaerrors.BadNoData:  # several stacks' "nothing stored then"
                    return []
        return values

    async def history_chunks(
        self, tag: str, start: datetime, end: datetime, chunk_s: float
    ) -> AsyncIterator[Samples]:
        """Raw history of a tag in windows of ``chunk_s`` seconds, one read each, every
        read with both time bounds (some servers refuse an open-ended read): days of a
        fast tag arrive a window at a time instead of all at once, each as arrays
        (:meth:`history_samples`). The first window begins with the value stored last
        before ``start`` (within :data:`HISTORY_LOOKBACK_DAYS`), the one in force there.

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
        TransportError
            When a window's connection was lost and not restored (a window is read again
            after a reconnect, :data:`HISTORY_READ_AGAIN` times).
        """
        if not chunk_s > 0:
            raise ValueError(f"chunk_s must be > 0, got {chunk_s!r}")
        # The value in force at the start: the last one stored before it (a value stored
        # on change — a mode — may be days old), read backwards, one value, both bounds.
        client = self._require()
        node = client.get_node(self.node(tag))
        with self.translated("history read", tag):
            before = await in_force_at(node, start, self._timeout * 6)
        for i, (t0, t1) in enumerate(windows(start, end, chunk_s)):
            chunk = await self._window_read_again(tag, t0, t1)
            yield Samples.joined([before, chunk]) if i == 0 else chunk

    async def _window_read_again(self, tag: str, start: datetime, end: datetime) -> Samples:
        """One window of a chunked read; a connection lost during it is reconnected and
        the window read again, up to :data:`HISTORY_READ_AGAIN` times: a month's read
        lasts long enough for a link to drop, and reading a window twice costs nothing
        (this client is the reader's own: a run never shares it)."""
        for again in range(HISTORY_READ_AGAIN + 1):
            try:
                return await self.history_samples(tag, start, end)
            except TransportError as exc:
                if again == HISTORY_READ_AGAIN:
                    raise
                _log.warning(
                    "history read lost its connection: reconnecting", tag=tag, why=str(exc)
                )
                await self.reconnect()
        raise AssertionError("unreachable: the last try returns or raises")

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
        return compression_info(compressing, comp_dev, exc_dev)
