"""The exception tree of stepagent.

Every error the agent raises on purpose derives from :class:`StepAgentError`, so a
caller (the CLI, the service) can catch one type and print one clear message::

    StepAgentError
    ├── ConfigError                 bad input: names the field, the value and why
    │   ├── PlantFileError          a simulated plant definition (config/plants/*.yaml)
    │   ├── DataFileError           a data file to fit (CSV or parquet)
    │   ├── PlanError               a test plan (config/plans/*.yaml)
    │   └── SettingsError           STEPAGENT_* environment or .env
    ├── DcsError                    talking to the DCS / OPC UA server
    │   ├── TransportError          the connection failed, timed out or was lost
    │   │   ├── WriteUnconfirmedError  a write was sent but its outcome is unknown
    │   │   └── ServerCertificateError  the server's certificate is not trusted, not valid
    │   │                               now, or names another application
    │   └── PlantRejectedError      the server answered with a bad status code
    │       └── WriteRejectedError  a write's own result was bad: not applied
    ├── GuardRefusedError           the guard refused a write before it was sent
    │   ├── OperatorTookOverError   the MV or the mode is no longer what the agent set
    │   ├── UnaccountedError        after a DCS restart the MV shows a value the agent
    │   │                           cannot account for: neither its write nor the operator's
    │   ├── BadQualityError         the MV or its mode has no good value now: not written,
    │   │                           try again (never a takeover)
    │   ├── WriteDeferredError      a write the network may still deliver late is pending
    │   │                           on the MV: no other move until its session is gone
    │   ├── RestoredError           the MV was put back to its value before the test while
    │   │                           the connection was lost (the DCS watchdog): not written
    │   ├── LeaseError              another run or recovery holds the MV or the watchdog
    │   └── ApprovalError           no valid, signed approval covers this plan
    ├── RecordError                 the run's journal or data file could not be written
    ├── SignalDesignError           a test signal cannot be designed inside the limits
    ├── IdentificationError         the records cannot be fitted as asked (also a ValueError)
    ├── SimulationError             the simulated plant was asked something impossible
    ├── ServiceStoppingError        the service is stopping: no run starts now
    └── SignInRefusedError          a sign-in not even checked: try again after a while
        ├── SignInLockedError       too many failed sign-ins of this name or address
        └── SignInBusyError         the password checks' pool is full

"Refused by the guard", "rejected by the plant" and "transport failed" are kept apart
on purpose: they lead to different actions (do not retry, report the plant's reason,
reconnect and re-check).
"""

from __future__ import annotations

from typing import Any

__all__ = [
    "ApprovalError",
    "ConfigError",
    "DataFileError",
    "DcsError",
    "GateRefusedError",
    "GuardRefusedError",
    "IdentificationError",
    "LeaseError",
    "OperatorTookOverError",
    "PlanError",
    "PlantFileError",
    "PlantRejectedError",
    "RecordError",
    "RestoredError",
    "ServerCertificateError",
    "ServiceStoppingError",
    "SettingsError",
    "SignInBusyError",
    "SignInLockedError",
    "SignInRefusedError",
    "SignalDesignError",
    "SimulationError",
    "StepAgentError",
    "TransportError",
    "UnaccountedError",
    "UnknownNodeError",
    "WriteDeferredError",
    "WriteRejectedError",
    "WriteUnconfirmedError",
]


class StepAgentError(Exception):
    """Root of every error stepagent raises on purpose."""


class ConfigError(StepAgentError):
    """Bad input: a file or setting that cannot be used as given.

    Parameters
    ----------
    source
        The file or setting group the input came from (e.g. ``config/plants/x.yaml``).
    field
        Dotted path of the offending field (``loops.0.kc``), or ``""`` for the whole input.
    value
        The offending value, as given.
    reason
        Why it cannot be used, in words an engineer understands.
    """

    def __init__(self, source: str, field: str, value: Any, reason: str) -> None:
        self.source = source
        self.field = field
        self.value = value
        self.reason = reason
        where = f"{source}: {field}" if field else source
        shown = repr(value)
        if len(shown) > 80:
            shown = shown[:77] + "..."
        super().__init__(f"{where} = {shown}: {reason}")


class PlantFileError(ConfigError):
    """A simulated plant definition is invalid."""


class PlanError(ConfigError):
    """A test plan is invalid or asks for what its limits cannot allow."""


class DataFileError(ConfigError):
    """A data file cannot be read or does not hold what was asked of it."""


class SettingsError(ConfigError):
    """A STEPAGENT_* setting is invalid."""


class DcsError(StepAgentError):
    """Talking to the DCS failed."""


class TransportError(DcsError):
    """The connection to the OPC UA server failed, timed out or was lost."""


class WriteUnconfirmedError(TransportError):
    """A write was sent (or may have been) but its outcome is unknown: the reply was lost,
    or the value read back differs from the one written by more than the node's precision.

    Such a write is *in flight*: the MV may hold the value it replaced or the value asked
    (or, when read back, the value shown). It is never evidence of an operator takeover.

    Parameters
    ----------
    node
        The node written.
    value
        The value asked.
    read_back
        The value read back (NaN when none could be read).
    reason
        What went wrong, in words.
    timed_out
        The server answered that it timed the request out (``BadTimeout``): it stopped
        waiting, and the DCS may still make the write after a read on the same session
        shows it not made.
    """

    def __init__(
        self, node: str, value: float, read_back: float, reason: str, *, timed_out: bool = False
    ) -> None:
        self.node = node
        self.value = value
        self.read_back = read_back
        self.reason = reason
        self.timed_out = timed_out
        super().__init__(f"{node}: write of {value:g} not confirmed ({reason})")


class ServerCertificateError(TransportError):
    """The server's certificate cannot be used: not trusted, expired or not yet valid, or
    issued for another application URI than the server announces.

    A :class:`TransportError`, so every caller of ``connect`` handles it as a connection
    that could not be made.
    """


class PlantRejectedError(DcsError):
    """The OPC UA server answered a request with a bad status code.

    Parameters
    ----------
    node
        The NodeId (as a string) the request was for.
    status
        The OPC UA status code name, e.g. ``BadTypeMismatch``.
    detail
        What was asked.
    """

    def __init__(self, node: str, status: str, detail: str = "") -> None:
        self.node = node
        self.status = status
        self.detail = detail
        text = f"{node}: the server answered {status}"
        super().__init__(f"{text} ({detail})" if detail else text)


class WriteRejectedError(PlantRejectedError):
    """The server refused a write: the write's own result was a bad status code (the mode
    forbids it, out of range, not writable), so it was not applied.

    The plant's refusal of the write itself, kept apart from a request the server refused
    as a whole (a service fault, a refused Read: a plain :class:`PlantRejectedError`),
    which says nothing of the node and may be answered a moment later.
    """


class UnknownNodeError(PlantRejectedError):
    """The server has no node of these tags (``BadNodeIdUnknown``, ``BadNodeIdInvalid``):
    the plan is of another plant, or its tag map is wrong.

    Parameters
    ----------
    nodes
        The tags as the plan names them, in its order.
    status
        The status code name the server answered for the first of them.
    """

    def __init__(self, nodes: tuple[str, ...], status: str = "BadNodeIdUnknown") -> None:
        listed = ", ".join(nodes)
        said = f"node {listed} does not" if len(nodes) == 1 else f"nodes {listed} do not"
        DcsError.__init__(self, f"{said} exist on this server ({status})")
        self.node = nodes[0]
        self.nodes = nodes
        self.status = status
        self.detail = "live read"


class GuardRefusedError(StepAgentError):
    """The guard refused a write before it was sent to the plant."""


class OperatorTookOverError(GuardRefusedError):
    """The operator changed the MV or the loop's mode: the agent must not write again."""


class BadQualityError(GuardRefusedError):
    """The MV or its loop's mode cannot be read good just now: the write is not sent, and
    may be tried again. Bad quality is never evidence of an operator takeover; the run's
    monitor decides when it has lasted too long."""


class WriteDeferredError(GuardRefusedError):
    """A write of the MV whose session was given up may still land (the network holds
    its bytes): no other move is sent until that session is provably gone — try again."""


class RestoredError(GuardRefusedError):
    """The MV was found at its value before the test after the connection was lost:
    the DCS watchdog put it back (the agent's own fault explains it, not the operator's
    hand); the test ends ``connection_lost`` and nothing is written to it."""


class UnaccountedError(GuardRefusedError):
    """After a DCS restart the MV or its mode is not what the agent set, and nothing says
    the operator changed it: the agent does not write, and says the state is unknown."""


class LeaseError(GuardRefusedError):
    """Another run or recovery holds a lease this one needs (an MV or a watchdog)."""


class GateRefusedError(GuardRefusedError):
    """The plan's last pre-test gate said NO-GO: no run of it starts (no approval spent)
    until a check of the plant says otherwise."""


class ApprovalError(GuardRefusedError):
    """No valid, signed approval covers this plan: missing, expired, tampered with, or
    made for another version of the plan."""


class RecordError(StepAgentError):
    """The run's journal or data file could not be written (disk full, I/O error).

    During a test this ends the test (nothing is written to the plant unjournalled); during
    the return it is reported, and the return goes on.
    """


class SignalDesignError(StepAgentError):
    """A test signal cannot be designed within the approved envelope; says why."""


class IdentificationError(StepAgentError, ValueError):
    """The records cannot be fitted as asked (too short, no movement, bad shapes or values).

    Also a :class:`ValueError`, as it was before it joined the tree, so callers that
    catch ``ValueError`` around the pure numerics keep working.
    """


class SimulationError(StepAgentError):
    """The simulated plant was asked for something it cannot do."""


class ServiceStoppingError(StepAgentError):
    """The service is stopping (SIGTERM): no run starts now, and nothing was spent; start
    it again once the service is back."""


class SignInRefusedError(StepAgentError):
    """A sign-in (or an approval's password) refused before its password was checked.

    Attributes
    ----------
    retry_after_s
        When it may be tried again, s from now (the HTTP ``Retry-After``).
    """

    def __init__(self, message: str, retry_after_s: float) -> None:
        super().__init__(message)
        self.retry_after_s = retry_after_s


class SignInLockedError(SignInRefusedError):
    """Too many failed sign-ins of this user name or from this address: locked out for a
    while, whatever the password (an admin can lift it)."""


class SignInBusyError(SignInRefusedError):
    """Every worker of the password checks is busy and their queue is full: answered at
    once rather than queued."""
