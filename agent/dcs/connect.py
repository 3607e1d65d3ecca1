"""A DCS client for a plan, from the process's settings: what the CLI and the service
both connect with (the password from ``STEPAGENT_OPCUA_PASSWORD``, certificates in
``DATA_DIR/pki``)."""

from __future__ import annotations

from typing import TypedDict

from pydantic import SecretStr

from agent.dcs.client import DcsClient
from agent.errors import SettingsError
from agent.plan import Plan
from agent.settings import Settings

__all__ = ["ConnectionTiming", "connection_timing", "dcs_client", "opcua_password"]


def opcua_password(plan: Plan, settings: Settings) -> SecretStr | None:
    """The password of the plan's OPC UA user, from settings.

    Returns
    -------
    SecretStr or None
        The password, or ``None`` when the plan logs in anonymously.

    Raises
    ------
    SettingsError
        When the plan names a user and ``STEPAGENT_OPCUA_PASSWORD`` is not set, so the
        server is never asked to check an empty password.
    """
    user = plan.server.username
    if user is not None and settings.opcua_password is None:
        raise SettingsError(
            "environment",
            "STEPAGENT_OPCUA_PASSWORD",
            None,
            f"not set, and plan {plan.name!r} logs in as user {user!r}: "
            "set it in the environment or .env",
        )
    return settings.opcua_password if user is not None else None


def dcs_client(plan: Plan, settings: Settings) -> DcsClient:
    """A DCS client for a plan's server, credentials from settings (not connected).

    Raises
    ------
    SettingsError
        When the plan names a user and its password is not set.
    """
    srv = plan.server
    return DcsClient(
        srv.endpoint,
        srv.namespace_uri,
        policy=srv.policy,
        mode=srv.mode,
        username=srv.username,
        password=opcua_password(plan, settings),
        pki_dir=settings.data_dir / "pki",
        server_certificate=srv.server_certificate,
        trust_on_first_use=srv.trust_on_first_use,
        node_ids=plan.tags,
        **connection_timing(plan),
    )


class ConnectionTiming(TypedDict, total=False):
    """:class:`DcsClient`'s timing arguments."""

    timeout_s: float
    probe_interval_s: float
    session_timeout_s: float


def connection_timing(plan: Plan) -> ConnectionTiming:
    """The plan's connection timing (``run.connection``) as :class:`DcsClient` takes it."""
    c = plan.run.connection
    return ConnectionTiming(
        timeout_s=c.request_timeout_s,
        probe_interval_s=c.probe_interval_s,
        session_timeout_s=c.session_timeout_s,
    )
