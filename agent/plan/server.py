"""Where the DCS is and how the agent talks to it: the endpoint, its security and the
login (:class:`ServerPlan`), and the OPC UA connection's own timing
(:class:`ConnectionPlan`)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field, ValidationInfo, field_validator, model_validator

from agent.plan.fields import Positive, Strict

__all__ = ["ConnectionPlan", "ServerPlan"]


class ServerPlan(Strict):
    """Where the DCS is and how to talk to it (the password comes from settings).

    A username needs a secure policy: with policy None the password would cross the
    network in clear. Anonymous access (``username: null``) is the None policy's only
    login, for the loopback simulation.
    """

    endpoint: str = "opc.tcp://127.0.0.1:4840/stepagent/sim"
    namespace_uri: str = "urn:stepagent:sim"
    policy: Literal["Basic256Sha256", "Aes256Sha256RsaPss", "None"] = "Basic256Sha256"
    mode: Literal["Sign", "SignAndEncrypt", "None"] = "SignAndEncrypt"
    username: str | None = Field(default="operator", validate_default=True)
    server_certificate: Path | None = None
    trust_on_first_use: bool = False

    @field_validator("username")
    @classmethod
    def _no_password_in_clear(cls, username: str | None, info: ValidationInfo) -> str | None:
        # Only for the None/None pair: a mismatched pair is reported by _consistent.
        if username is not None and info.data.get("policy") == info.data.get("mode") == "None":
            raise ValueError(
                "a user logs in with a password, which policy None would send in clear; "
                "choose Basic256Sha256 or Aes256Sha256RsaPss, or username: null (anonymous)"
            )
        return username

    @model_validator(mode="after")
    def _consistent(self) -> ServerPlan:
        if (self.policy == "None") != (self.mode == "None"):
            raise ValueError("policy None goes with mode None, and only with it")
        if not self.endpoint.startswith("opc.tcp://"):
            raise ValueError(f"endpoint must be opc.tcp://..., got {self.endpoint!r}")
        return self


class ConnectionPlan(Strict):
    """The OPC UA connection's own timing, fit for a plant network (asyncua's defaults —
    a health probe every second that gives up after one, a one-hour session — drop a
    slow but working link and let a write held in the network land an hour late)."""

    request_timeout_s: Positive = Field(
        default=10.0, description="how long one read or write waits for its answer, s"
    )
    probe_interval_s: Positive = Field(
        default=5.0,
        description="how often the connection's health probe reads the server, and how long "
        "it waits for the answer, s",
    )
    session_timeout_s: Annotated[float, Field(ge=1.0, le=3600.0)] = Field(
        default=60.0,
        description="the session timeout asked of the server, s: a write whose answer was "
        "lost counts as the agent's, and may still land, until its session has been idle "
        "this long",
    )
