"""What the service shows the network: a body limit enforced before any parsing (also
chunked), half-sent and idle connections closed, a limit of requests with room for STOP,
a connection cap that closes the idlest, the Host allow-list,
security headers on every response, the API docs from the package, /health from memory
and terse to the unsigned, run files opened without following symlinks, the SQLite files
private, and TLS required beyond loopback."""

from __future__ import annotations

import asyncio
import contextlib
import datetime as dt
import ipaddress
import json
import os
import re
import ssl
import stat
from pathlib import Path
from urllib.parse import urlsplit

import httpx
import pytest
from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import NameOID
from sqlalchemy.orm import Session

from agent.cli import main
from agent.errors import SettingsError
from agent.service.admission import STOP_RESERVE
from agent.service.catalog import new_run, update_run
from agent.service.db import Database, default_url
from agent.service.surface import host_name, listening
from agent.service.users import Role
from agent.settings import Settings

from ..run.harness import open_loop_plant
from .harness import Api, service

pytestmark = [pytest.mark.integration]
MiB = 1024 * 1024
HEADERS = {
    "content-security-policy": "frame-ancestors 'none'",
    "x-content-type-options": "nosniff",
    "referrer-policy": "no-referrer",
}


def _port(api: Api) -> int:
    port = urlsplit(api.served.url).port
    assert port is not None
    return port


class Raw:
    """Raw connections to the service (closed at the end of the ``with`` block)."""

    def __init__(self, api: Api) -> None:
        self._port = _port(api)
        self._writers: list[asyncio.StreamWriter] = []

    async def send(self, data: bytes) -> asyncio.StreamReader:
        """A new connection that has sent ``data``; its reader."""
        reader, writer = await asyncio.open_connection("127.0.0.1", self._port)
        self._writers.append(writer)
        writer.write(data)
        await writer.drain()
        return reader

    async def __aenter__(self) -> Raw:
        return self

    async def __aexit__(self, *exc: object) -> None:
        for writer in self._writers:
            writer.close()
            with contextlib.suppress(OSError):
                await asyncio.wait_for(writer.wait_closed(), 5)


def _chunked(total: int, size: int = 64 * 1024) -> bytes:
    """``total`` bytes of a chunked body, in chunks of ``size`` (not its last chunk)."""
    return (f"{size:x}\r\n".encode() + b"x" * size + b"\r\n") * (total // size)


def _answer(raw: bytes) -> tuple[int, bytes]:
    """The status and body of a raw HTTP/1.1 answer."""
    head, _, body = raw.partition(b"\r\n\r\n")
    return int(head.split(b" ", 2)[1]), body


@pytest.mark.asyncio
async def test_a_body_over_the_limit_is_refused_before_it_is_read(tmp_path: Path) -> None:
    """A 40 MiB Content-Length is answered 413 naming the limit with no byte of it
    sent; a chunked body without one is cut off once past 1 MiB; a body within the limit
    is read as before."""
    async with service(tmp_path, default_url(tmp_path), open_loop_plant()) as api, Raw(api) as raw:
        declared = await raw.send(
            b"POST /api/v1/token HTTP/1.1\r\nHost: 127.0.0.1\r\n"
            b"Content-Type: application/x-www-form-urlencoded\r\n"
            + f"Content-Length: {40 * MiB}\r\n\r\n".encode(),
        )
        status, body = _answer(await asyncio.wait_for(declared.read(), 10))
        assert status == 413
        assert json.loads(body) == {
            "detail": f"a body of {40 * MiB} bytes: this service reads at most {MiB} bytes"
        }
        chunked = await raw.send(
            b"POST /api/v1/runs HTTP/1.1\r\nHost: 127.0.0.1\r\n"
            b"Content-Type: application/json\r\nTransfer-Encoding: chunked\r\n\r\n"
            + _chunked(MiB + 128 * 1024),
        )
        status, body = _answer(await asyncio.wait_for(chunked.read(), 10))
        assert status == 413
        assert json.loads(body) == {
            "detail": f"a longer body: this service reads at most {MiB} bytes"
        }
        small = await api.http.post("/api/v1/token", data={"username": "x", "password": "y"})
        assert small.status_code == 401  # read, parsed, refused by the sign-in itself


@pytest.mark.asyncio
async def test_a_half_sent_request_is_closed_or_answered_408(tmp_path: Path) -> None:
    """A request head that stops half-way, and a connection that sends nothing, are
    closed once the request timeout has passed; a body that stops half-way is 408."""
    async with (
        service(
            tmp_path, default_url(tmp_path), open_loop_plant(), service_request_timeout_s=0.3
        ) as api,
        Raw(api) as raw,
    ):
        head = await raw.send(b"GET /api/v1/health HTTP/1.1\r\nHost: 127.0.0.1\r\n")
        idle = await raw.send(b"")
        assert await asyncio.wait_for(head.read(), 5) == b""  # closed, no answer
        assert await asyncio.wait_for(idle.read(), 5) == b""
        body = await raw.send(
            b"POST /api/v1/token HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Length: 100\r\n"
            b"Content-Type: application/x-www-form-urlencoded\r\n\r\nusername=a",
        )
        answer = await asyncio.wait_for(body.read(), 5)
        assert answer.startswith(b"HTTP/1.1 408 "), answer
        assert b"did not arrive within 0.3 s" in answer


async def _live_run(api: Api) -> tuple[str, dict[str, str]]:
    """An operator signed in, and a run of theirs started (live: STOP is answered 202
    while it runs, 409 once it has ended)."""
    op = await api.user("op", Role.OPERATOR)
    assert (await api.approve(op)).status_code == 201
    started = await api.start(op)
    assert started.status_code == 202, started.text
    return started.json()["id"], op


def _stopped(r: httpx.Response) -> None:
    """A STOP answered by its route (not refused before it, 503)."""
    assert r.status_code in (202, 409), r.text  # 409: the lockstep run had ended already
    if r.status_code == 202:
        assert r.json()["stopping"] is True


@pytest.mark.asyncio
async def test_idle_and_half_sent_connections_do_not_keep_stop_out(tmp_path: Path) -> None:
    """With the limit's worth of connections held open idle and as many with their
    request head half-sent, an operator's STOP (and any other request) is answered: a
    connection is not a request (uvicorn's limit_concurrency answered them all 503)."""
    async with (
        service(
            tmp_path, default_url(tmp_path), open_loop_plant(), service_max_connections=3
        ) as api,
        Raw(api) as raw,
    ):
        run_id, op = await _live_run(api)
        for _ in range(3):
            await raw.send(b"")
            await raw.send(b"POST /api/v1/token HTTP/1.1\r\nHost: 127.0.0.1\r\n")
        await asyncio.sleep(0.1)  # accepted by the server (a poll, not a timing)
        _stopped(await api.http.post(f"/api/v1/runs/{run_id}/stop", headers=op))
        assert (await api.http.get("/api/v1/health")).status_code == 200


@pytest.mark.asyncio
async def test_requests_beyond_the_limit_are_503_but_stop_has_room(tmp_path: Path) -> None:
    """With the limit's worth of requests in progress (bodies half-sent), another
    request is answered 503 at once with Retry-After, and an operator's STOP is still
    answered by its route; a STOP-looking request with a body, or without a bearer token,
    takes no STOP's place."""
    async with (
        service(
            tmp_path, default_url(tmp_path), open_loop_plant(), service_max_connections=2
        ) as api,
        Raw(api) as raw,
    ):
        run_id, op = await _live_run(api)
        for _ in range(2):
            await raw.send(
                b"POST /api/v1/token HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Length: 100\r\n"
                b"Content-Type: application/x-www-form-urlencoded\r\n\r\nusername=a",
            )
        await asyncio.sleep(0.1)  # their heads handled, their bodies awaited
        busy = await api.http.get("/api/v1/health")
        assert busy.status_code == 503, busy.text
        assert busy.headers["retry-after"] == "1"
        assert busy.headers["x-content-type-options"] == "nosniff"
        assert "handling 2 requests already" in busy.json()["detail"]
        with_body = await api.http.post(f"/api/v1/runs/{run_id}/stop", headers=op, content=b"{}")
        assert with_body.status_code == 503  # counted with the others
        tokenless = await api.http.post(f"/api/v1/runs/{run_id}/stop")
        assert tokenless.status_code == 503  # it could stop nothing: no STOP's place
        _stopped(await api.http.post(f"/api/v1/runs/{run_id}/stop", headers=op))


@pytest.mark.asyncio
async def test_a_new_connection_closes_the_longest_idle_one_at_the_cap(tmp_path: Path) -> None:
    """Past the connection cap (4 per request taken at once, and the STOP reserve), a
    new connection is served and the connection idle longest is closed for it."""
    async with (
        service(
            tmp_path, default_url(tmp_path), open_loop_plant(), service_max_connections=1
        ) as api,
        Raw(api) as raw,
    ):
        cap = 4 * 1 + STOP_RESERVE
        first = await raw.send(b"")
        for _ in range(cap - 1):
            await raw.send(b"")
        await asyncio.sleep(0.1)  # all of them accepted (a poll, not a timing)
        r = await api.http.get("/api/v1/health")  # one more connection: past the cap
        assert r.status_code == 200, r.text
        assert await asyncio.wait_for(first.read(), 5) == b""  # closed, unanswered


@pytest.mark.asyncio
async def test_only_the_service_s_own_host_names_are_answered(tmp_path: Path) -> None:
    """Host 127.0.0.1, localhost and a configured name are answered; another name (a
    DNS-rebinding page's) or none is 400 in one sentence."""
    async with (
        service(
            tmp_path,
            default_url(tmp_path),
            open_loop_plant(),
            service_hosts=("stepagent.unit-a.example",),
        ) as api,
        Raw(api) as raw,
    ):
        port = _port(api)
        for host in ("127.0.0.1", "localhost", "LOCALHOST.", "stepagent.unit-a.example"):
            r = await api.http.get("/api/v1/health", headers={"host": f"{host}:{port}"})
            assert r.status_code == 200, (host, r.text)
        r = await api.http.get("/", headers={"host": f"rebind.attacker.example:{port}"})
        assert r.status_code == 400
        assert r.json()["detail"] == (
            "Host 'rebind.attacker.example:"
            f"{port}' is not a name this service answers to (STEPAGENT_SERVICE_HOSTS lists more)"
        )
        assert r.headers["x-content-type-options"] == "nosniff"
        reader = await raw.send(b"GET /api/v1/health HTTP/1.0\r\n\r\n")
        assert (await asyncio.wait_for(reader.read(), 5)).startswith(b"HTTP/1.1 400 ")


@pytest.mark.parametrize(
    ("host", "name"),
    [("127.0.0.1:8080", "127.0.0.1"), ("[::1]:8080", "::1"), ("Example.ORG.", "example.org")],
)
def test_host_names_are_compared_without_port_or_case(host: str, name: str) -> None:
    """The Host header's name is taken without its port, brackets or trailing dot."""
    assert host_name(host) == name


@pytest.mark.asyncio
async def test_every_response_carries_the_security_headers(tmp_path: Path) -> None:
    """The page, its static files, the docs and their assets, the API's answers and its
    refusals (401, 404, 413) all carry the CSP, nosniff and no-referrer headers."""
    async with service(tmp_path, default_url(tmp_path), open_loop_plant()) as api:
        answers = [
            await api.http.get("/"),
            await api.http.get("/web/app.js"),
            await api.http.get("/api/v1/docs"),
            await api.http.get("/api/v1/docs/assets/swagger-ui.css"),
            await api.http.get("/api/v1/openapi.json"),
            await api.http.get("/api/v1/health"),
            await api.http.get("/api/v1/runs"),
            await api.http.get("/api/v1/nothing-here"),
            await api.http.post("/api/v1/token", content=b"x" * (MiB + 1)),
        ]
        assert [r.status_code for r in answers] == [200] * 6 + [401, 404, 413]
        for r in answers:
            for name, part in HEADERS.items():
                assert part in r.headers.get(name, ""), (r.url, name, r.headers)
            assert "default-src 'self'" in r.headers["content-security-policy"]
            assert "strict-transport-security" not in r.headers  # plain HTTP on loopback


@pytest.mark.asyncio
async def test_the_api_docs_load_nothing_from_elsewhere(tmp_path: Path) -> None:
    """The docs page names only this service's own paths, and each one it names is
    served from the package (Swagger UI's bundle and stylesheet included)."""
    async with service(tmp_path, default_url(tmp_path), open_loop_plant()) as api:
        page = await api.http.get("/api/v1/docs")
        assert page.status_code == 200
        assert "//" not in page.text.replace("<!doctype html>", "")  # no other origin
        names = re.findall(r'(?:src|href)="([^"]+)"', page.text)
        assert "/api/v1/docs/assets/swagger-ui-bundle.js" in names
        for name in names:
            r = await api.http.get(name)
            assert r.status_code == 200, name
            assert len(r.content) > 100, name
        init = (await api.http.get("/web/docs.js")).text
        assert '"/api/v1/openapi.json"' in init


async def _health_says(api: Api, status: str) -> None:
    """Poll the unsigned /health until it says ``status``."""
    while True:
        if (await api.http.get("/api/v1/health")).json() == {"status": status}:
            return
        await asyncio.sleep(0.05)  # a poll, not a timing


@pytest.mark.asyncio
async def test_health_is_terse_to_the_unsigned_and_answered_from_memory(
    tmp_path: Path, db_url: str
) -> None:
    """Unsigned, /health says only "ok"; signed in, the instance, database, DCS and
    runs; 60 calls at once open no OPC UA session: the plant's server keeps the one the
    service holds."""
    async with service(tmp_path, db_url, open_loop_plant()) as api:
        watch = api.served.health
        await asyncio.wait_for(_health_says(api, "ok"), 30)  # the watch's first session
        r = await api.http.get("/api/v1/health")
        assert r.json() == {"status": "ok"}
        viewer = await api.user("view", Role.VIEWER)
        full = (await api.http.get("/api/v1/health", headers=viewer)).json()
        assert full["status"] == "ok"
        assert full["instance"] == "unit-a"
        assert full["database"]["ok"] is True
        assert full["dcs"]["connected"] is True
        assert full["dcs"]["endpoint"].startswith("opc.tcp://127.0.0.1:")
        assert full["runs"] == []
        forged = await api.http.get("/api/v1/health", headers={"Authorization": "Bearer x"})
        assert forged.json() == {"status": "ok"}
        sim = api.served.sim
        assert sim is not None
        bserver = sim._server.bserver  # the asyncua server's open connections
        assert bserver is not None
        most = 0
        calls = asyncio.gather(*(api.http.get("/api/v1/health") for _ in range(60)))
        while not calls.done():
            most = max(most, len(bserver.clients))
            await asyncio.sleep(0)
        assert {r.json()["status"] for r in await calls} == {"ok"}
        assert most == 1, f"{most} OPC UA connections during 60 health calls"
        assert watch.sessions_opened == 1


@pytest.mark.asyncio
async def test_health_says_degraded_while_the_dcs_is_away(tmp_path: Path) -> None:
    """When the plant's server stops listening, /health turns "degraded" (the held
    session lost) and back to "ok" once the watch has reconnected."""
    async with service(tmp_path, default_url(tmp_path), open_loop_plant()) as api:
        sim = api.served.sim
        assert sim is not None
        await asyncio.wait_for(_health_says(api, "ok"), 30)
        await sim.network_down()
        await asyncio.wait_for(_health_says(api, "degraded"), 30)
        await sim.network_up()
        await asyncio.wait_for(_health_says(api, "ok"), 30)
        assert api.served.health.sessions_opened >= 2


@pytest.mark.asyncio
async def test_run_files_are_not_read_through_symlinks(tmp_path: Path, db_url: str) -> None:
    """A run file replaced by a symlink (to the approval signing key), and a run
    directory that is itself a symlink, are 404; the real file beside them is served."""
    async with service(tmp_path, db_url, open_loop_plant()) as api:
        runs = api.served.service.parts.runs_dir
        secret = tmp_path / "unit-a" / "keys" / "secret"
        secret.parent.mkdir(parents=True, exist_ok=True)
        secret.write_text("the signing key")
        real = runs / "20260101T000000Z-planted"
        real.mkdir(parents=True)
        (real / "summary.txt").write_text("a real summary")
        (real / "models.json").symlink_to(secret)
        linked = runs / "20260101T000001Z-linked"
        linked.symlink_to(secret.parent, target_is_directory=True)
        (secret.parent / "summary.txt").symlink_to(secret)
        elsewhere = tmp_path / "elsewhere"
        elsewhere.mkdir()
        (elsewhere / "summary.txt").write_text("not under the runs folder")

        def rows(session: Session) -> None:
            for run_id, path in (("a1", real), ("b2", linked), ("c3", elsewhere)):
                new_run(session, run_id, instance="unit-a", plan="p", trigger="manual", by="x")
                update_run(session, run_id, run_dir=str(path), state="DONE")

        await api.served.service.db.run(rows)
        viewer = await api.user("view", Role.VIEWER)
        ok = await api.http.get("/api/v1/runs/a1/files/summary.txt", headers=viewer)
        assert (ok.status_code, ok.text) == (200, "a real summary")
        assert ok.headers["content-type"].startswith("text/plain")
        for run_id, name in (("a1", "models.json"), ("b2", "summary.txt"), ("c3", "summary.txt")):
            r = await api.http.get(f"/api/v1/runs/{run_id}/files/{name}", headers=viewer)
            assert r.status_code == 404, (run_id, name, r.text)
            assert "the signing key" not in r.text
            assert r.json()["detail"] == f"run {run_id} has no {name}"


def _mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def test_the_sqlite_files_are_private(tmp_path: Path) -> None:
    """The database, its -wal and -shm are 0600 in a 0700 folder, also where an older
    start left them 0644 in 0755."""
    folder = tmp_path / "service"
    folder.mkdir(mode=0o755)
    os.chmod(folder, 0o755)
    old = folder / "stepagent.db"
    old.touch()
    os.chmod(old, 0o644)
    db = Database(default_url(tmp_path))
    try:
        db.migrate()
        with db.session() as session:
            new_run(session, "r1", instance="i", plan="p", trigger="manual", by="x")
        assert _mode(folder) == 0o700
        files = sorted(folder.glob("stepagent.db*"))
        assert [f.name for f in files] == ["stepagent.db", "stepagent.db-shm", "stepagent.db-wal"]
        assert {f.name: _mode(f) for f in files} == dict.fromkeys((f.name for f in files), 0o600)
    finally:
        db.close()


def _settings(tmp_path: Path, **values: object) -> Settings:
    return Settings(data_dir=tmp_path, **values)  # type: ignore[arg-type]  # test values


def _certificate(tmp_path: Path) -> tuple[Path, Path]:
    """A self-signed certificate for 127.0.0.1 and its key (PEM files)."""
    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "127.0.0.1")])
    now = dt.datetime.now(dt.UTC)
    cert = (
        x509.CertificateBuilder()
        .subject_name(name)
        .issuer_name(name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(now + dt.timedelta(days=1))
        .add_extension(
            x509.SubjectAlternativeName([x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]),
            critical=False,
        )
        .sign(key, hashes.SHA256())
    )
    cert_file, key_file = tmp_path / "cert.pem", tmp_path / "key.pem"
    cert_file.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    key_file.write_bytes(
        key.private_bytes(
            serialization.Encoding.PEM,
            serialization.PrivateFormat.PKCS8,
            serialization.NoEncryption(),
        )
    )
    return cert_file, key_file


def test_a_host_beyond_loopback_needs_tls_or_insecure_http(tmp_path: Path) -> None:
    """--host 0.0.0.0 is refused without TLS, naming the settings to set; with
    --insecure-http it is allowed and the notice says plain HTTP; with a certificate and
    key it is HTTPS; loopback is plain HTTP said as loopback only."""
    with pytest.raises(SettingsError) as refused:
        listening(_settings(tmp_path), "0.0.0.0")
    assert str(refused.value) == (
        "option: --host = '0.0.0.0': beyond loopback the API is served over TLS only: set "
        "STEPAGENT_TLS_CERT and STEPAGENT_TLS_KEY, or give --insecure-http to serve plain "
        "HTTP anyway"
    )
    insecure = listening(_settings(tmp_path), "0.0.0.0", insecure_http=True)
    assert insecure.notice.startswith("PLAIN HTTP on 0.0.0.0 (--insecure-http)")
    cert, key = _certificate(tmp_path)
    tls = listening(_settings(tmp_path, tls_cert=cert, tls_key=key), "0.0.0.0")
    assert (tls.scheme, tls.notice) == ("https", f"HTTPS (certificate {cert})")
    assert tls.hosts == ("0.0.0.0", "localhost")
    local = listening(_settings(tmp_path, service_hosts=["a.example"]), "127.0.0.1")
    assert (local.scheme, local.notice) == ("http", "plain HTTP on loopback only")
    assert local.hosts == ("127.0.0.1", "localhost", "a.example")


def test_a_tls_setting_that_cannot_be_used_is_one_sentence(tmp_path: Path) -> None:
    """A certificate without its key, and a key that is not the certificate's, are each
    refused before anything is opened, naming the setting."""
    cert, _key = _certificate(tmp_path)
    with pytest.raises(SettingsError, match="STEPAGENT_TLS_KEY = None: STEPAGENT_TLS_CERT is"):
        listening(_settings(tmp_path, tls_cert=cert), "127.0.0.1")
    other = tmp_path / "other"
    other.mkdir()
    _, wrong_key = _certificate(other)
    with pytest.raises(SettingsError, match=r"STEPAGENT_TLS_CERT = .*do not load"):
        listening(_settings(tmp_path, tls_cert=cert, tls_key=wrong_key), "127.0.0.1")


@pytest.mark.asyncio
async def test_the_api_is_served_over_tls_with_its_certificate(tmp_path: Path) -> None:
    """With STEPAGENT_TLS_CERT and _KEY the service answers HTTPS on 127.0.0.1 (a client
    trusting that certificate signs in), with Strict-Transport-Security."""
    cert, key = _certificate(tmp_path)
    trust = ssl.create_default_context(cafile=str(cert))
    async with service(
        tmp_path,
        default_url(tmp_path),
        open_loop_plant(),
        verify=trust,
        tls_cert=cert,
        tls_key=key,
    ) as api:
        assert api.served.url.startswith("https://127.0.0.1:")
        r = await api.http.get("/api/v1/health")
        assert r.status_code == 200
        assert r.headers["strict-transport-security"] == "max-age=31536000"
        op = await api.user("op", Role.OPERATOR)
        assert (await api.http.get("/api/v1/runs", headers=op)).status_code == 200
        with pytest.raises(httpx.TransportError):  # plain HTTP to the TLS port: no answer
            async with httpx.AsyncClient() as plain:
                await plain.get(api.served.url.replace("https", "http") + "/api/v1/health")


def test_serve_beyond_loopback_without_tls_exits_before_writing_anything(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """`stepagent serve --host 0.0.0.0` without TLS exits 2 with the one sentence, and
    has made no data directory, database or lock (nothing listened either)."""
    data = tmp_path / "data"
    monkeypatch.setenv("STEPAGENT_DATA_DIR", str(data))
    monkeypatch.delenv("STEPAGENT_TLS_CERT", raising=False)
    monkeypatch.delenv("STEPAGENT_TLS_KEY", raising=False)
    assert main(["serve", "--host", "0.0.0.0", "--port", "0"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("stepagent: option: --host = '0.0.0.0': beyond loopback the API")
    assert "--insecure-http" in err
    assert not data.exists()
