"""The image and compose.yaml as a site runs them, checked without a Docker daemon: the
compose file's services, ports, volumes and environment against the settings the
service reads and the CLI it starts; the Dockerfile's health check against the API's
route, and its probe against a served service."""

from __future__ import annotations

import asyncio
import json
import re
import shlex
from pathlib import Path
from types import SimpleNamespace
from typing import Any, cast
from urllib.parse import urlsplit

import pytest
import yaml
from sqlalchemy.engine import make_url

from agent.cli import _build_parser
from agent.plan import load_plan
from agent.service import probe
from agent.service.api import create_app
from agent.service.db import default_url
from agent.settings import Settings, load_settings

from ..run.harness import open_loop_plant
from .harness import PLAN, service

ROOT = Path(__file__).resolve().parents[2]
COMPOSE = yaml.safe_load((ROOT / "compose.yaml").read_text(encoding="utf-8"))
DOCKERFILE = (ROOT / "Dockerfile").read_text(encoding="utf-8")
EXAMPLE = {"POSTGRES_PASSWORD": "pg-secret", "OPCUA_PASSWORD": "opcua-secret"}


def _interpolated(value: str) -> str:
    """``value`` with compose's ``${NAME}``, ``${NAME:-default}``, ``${NAME:?why}``
    filled from the example .env (defaults where it has none)."""

    def one(m: re.Match[str]) -> str:
        name, op, rest = m.group(1), m.group(2), m.group(3) or ""
        if name in EXAMPLE:
            return EXAMPLE[name]
        assert op == ":-", f"${{{name}}} has no default and the README's .env no value"
        return rest

    return re.sub(r"\$\{(\w+)(?:(:[-?])([^}]*))?\}", one, value)


def _env(name: str) -> dict[str, str]:
    env = COMPOSE["services"][name].get("environment", {})
    return {k: _interpolated(str(v)) for k, v in env.items()}


def _dockerfile(instruction: str) -> list[str]:
    """Every argument line of an instruction (continuations joined)."""
    text = DOCKERFILE.replace("\\\n", " ")
    return [m.strip() for m in re.findall(rf"^{instruction}\s+(.+)$", text, re.MULTILINE)]


def _image_env() -> dict[str, str]:
    (line,) = _dockerfile("ENV")
    return dict(shlex.split(part)[0].split("=", 1) for part in line.split() if "=" in part)


def test_compose_brings_up_postgres_the_plant_and_the_service() -> None:
    """Three services; the service's command is `stepagent serve --host 0.0.0.0` over
    TLS, after PostgreSQL is healthy and the plant is up."""
    services = COMPOSE["services"]
    assert set(services) == {"postgres", "sim", "service"}
    svc = services["service"]
    args = _build_parser().parse_args(svc["command"][1:])
    assert (svc["command"][0], args.command, args.host) == ("stepagent", "serve", "0.0.0.0")
    assert not args.insecure_http
    assert svc["depends_on"] == {
        "postgres": {"condition": "service_healthy"},
        "sim": {"condition": "service_healthy"},
    }
    sim_args = _build_parser().parse_args(services["sim"]["command"][1:])
    assert (sim_args.command, sim_args.host) == ("sim", "0.0.0.0")


def test_compose_environment_is_what_the_service_reads(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Every STEPAGENT_* variable given is a setting, and validates as one; the database
    URL names the postgres service's user and database, the DCS endpoint the sim's port,
    the published port the service's, the TLS files a mounted folder, the data directory
    the image's volume, and the plant's user the plan's."""
    fields = {f"STEPAGENT_{name.upper()}" for name in Settings.model_fields}
    for name in COMPOSE["services"]:
        given = {k for k in _env(name) if k.startswith("STEPAGENT_")}
        assert given <= fields, f"{name}: {sorted(given - fields)} are not settings"
    env = _env("service")
    for key, value in env.items():
        monkeypatch.setenv(key, value)
    settings = load_settings()
    pg = _env("postgres")
    url = make_url(settings.database_url.get_secret_value() if settings.database_url else "")
    assert (url.host, url.port, url.database) == ("postgres", 5432, pg["POSTGRES_DB"])
    assert (url.username, url.password) == (pg["POSTGRES_USER"], pg["POSTGRES_PASSWORD"])
    sim_cmd = COMPOSE["services"]["sim"]["command"]
    dcs = urlsplit(settings.dcs_endpoint or "")
    assert (dcs.hostname, str(dcs.port)) == ("sim", sim_cmd[sim_cmd.index("--port") + 1])
    published = [str(p).split(":") for p in COMPOSE["services"]["service"]["ports"]]
    assert [p[-1] for p in published] == [str(settings.service_port)]
    mounts = [str(v).split(":") for v in COMPOSE["services"]["service"]["volumes"]]
    assert settings.tls_cert is not None
    assert settings.tls_key is not None
    assert any(str(settings.tls_cert.parent) == m[1] for m in mounts)
    assert settings.tls_cert.parent == settings.tls_key.parent
    data_dir = _image_env()["STEPAGENT_DATA_DIR"]
    volumes = {m[1]: m[0] for m in mounts}
    assert volumes[data_dir] == "service-data"
    sim_mounts = {
        str(v).split(":")[1]: str(v).split(":")[0] for v in COMPOSE["services"]["sim"]["volumes"]
    }
    assert volumes[f"{data_dir}/pki/trusted"] == sim_mounts[f"{data_dir}/sim/pki"]
    users = json.loads(_env("sim")["STEPAGENT_SIM_USERS"])
    plan = load_plan(ROOT / "config" / "plans" / f"{PLAN}.yaml")
    assert users == {plan.server.username: settings.opcua_password.get_secret_value()}  # type: ignore[union-attr]  # set above


def test_the_image_serves_the_service_with_a_health_check_on_its_route() -> None:
    """The Dockerfile's HEALTHCHECK probes a route the API has, the default command is
    the service beyond loopback, as a non-root user, with the data directory a volume
    and the service's port exposed."""
    (check,) = _dockerfile("HEALTHCHECK")
    command = json.loads(check.split("CMD", 1)[1])
    assert command[:3] == ["python", "-m", "agent.service.probe"]
    stub = cast(Any, SimpleNamespace(db=None, instance="x"))
    app = create_app(stub, token_ttl_s=60.0, health=None)  # type: ignore[arg-type]  # routes only
    assert command[3] in app.openapi()["paths"]  # a route the API has, GET
    assert "get" in app.openapi()["paths"][command[3]]
    assert command[3] == "/api/v1/health"
    (cmd,) = _dockerfile("CMD")
    assert json.loads(cmd) == ["stepagent", "serve", "--host", "0.0.0.0"]
    (user,) = _dockerfile("USER")
    assert user not in {"root", "0"}
    env = _image_env()
    assert _dockerfile("VOLUME") == [env["STEPAGENT_DATA_DIR"]]
    assert env["STEPAGENT_SERVICE_PORT"] in _dockerfile("EXPOSE")[0].split()


@pytest.mark.asyncio
@pytest.mark.integration
async def test_the_probe_exits_0_only_when_the_service_answers(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The health check's probe exits 0 against a served service on its port, and 1
    (saying why) once nothing listens there."""
    async with service(tmp_path, default_url(tmp_path), open_loop_plant()) as api:
        port = urlsplit(api.served.url).port
        monkeypatch.setenv("STEPAGENT_SERVICE_PORT", str(port))
        assert await asyncio.to_thread(probe.main, ["/api/v1/health"]) == 0
    assert await asyncio.to_thread(probe.main, ["/api/v1/health"]) == 1
