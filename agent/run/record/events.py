"""The journal's events: what a run writes down, as typed records.

One class per kind of record, each a frozen dataclass whose ``to_record`` is the JSON
object written, and one :func:`parse_event` that turns a record back into its event —
the journal's only writer and only reader. A record that cannot be understood (an
unknown kind, a state the state machine does not know, a field missing or of the wrong
type) is not guessed at: :func:`parse_event` raises :class:`UnreadableRecordError` and the
reader skips it with a warning.

Kinds::

    state        the run entered a state (RunState), with the reason and extra facts
    initial      an MV's value before the test (what the return goes back to)
    intent       a write about to be sent: node, value, the value it replaces
    written      the write confirmed: the value read back
    unconfirmed  the write's outcome unknown (lost reply, read-back off): in flight
    resolved     an in-flight write found: the value the MV was seen to hold
    heartbeat    a watchdog count about to be sent (0 disarms)
    recovery     another agent process took the run over after its agent died
    torn_tail    the journal's last line was cut (power loss); the bytes are kept
    model        a refit of the data so far (a plan's stop_when): each pair's figures
    relief       a designed move held or reversed for a CV's soft limit
    shift        the designed schedule shifted: a move landed late (the writer paused)
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from datetime import datetime
from typing import Any, ClassVar

from agent.run.record.runstate import RunState

__all__ = [
    "Event",
    "HeartbeatEvent",
    "InitialEvent",
    "IntentEvent",
    "LateEvent",
    "ModelEvent",
    "RecoveryEvent",
    "ReliefEvent",
    "ResolvedEvent",
    "ShiftEvent",
    "StateEvent",
    "TornTailEvent",
    "UnconfirmedEvent",
    "UnreadableRecordError",
    "WrittenEvent",
    "parse_event",
]


class UnreadableRecordError(ValueError):
    """A journal record that is not one of the events (the reader skips it and warns)."""


def _encode(value: Any) -> Any:
    """A field as JSON: times ISO 8601, states by name, a missing number as ``"nan"``."""
    if isinstance(value, datetime):
        return value.isoformat()
    if isinstance(value, RunState):
        return value.value
    if isinstance(value, float) and not math.isfinite(value):
        return "nan"  # JSON has no NaN
    return value


class _Record:
    """What every event shares: it is written as one JSON object, its kind under
    ``event``, its fields beside it (a state's ``extra`` facts merged in)."""

    kind: ClassVar[str]

    def to_record(self) -> dict[str, Any]:
        """The JSON object written."""
        out: dict[str, Any] = {}
        for f in fields(self):  # type: ignore[arg-type]  # every subclass is a dataclass
            value = getattr(self, f.name)
            out.update(value if f.name == "extra" else {f.name: _encode(value)})
        return {**out, "event": self.kind}


@dataclass(frozen=True)
class StateEvent(_Record):
    """The run entered ``state`` (every transition of :class:`StateMachine`)."""

    state: RunState
    reason: str
    t: datetime
    extra: dict[str, Any] = field(default_factory=dict)
    kind = "state"


@dataclass(frozen=True)
class InitialEvent(_Record):
    """An MV's value before the test, in engineering units."""

    node: str
    value: float
    t: datetime
    kind = "initial"


@dataclass(frozen=True)
class IntentEvent(_Record):
    """A write about to be sent (journalled and fsynced first)."""

    node: str
    value: float
    replaces: float
    t: datetime
    returning: bool = False
    kind = "intent"


@dataclass(frozen=True)
class WrittenEvent(_Record):
    """A write confirmed by its read-back."""

    node: str
    value: float
    read_back: float
    t: datetime
    kind = "written"


@dataclass(frozen=True)
class UnconfirmedEvent(_Record):
    """A write whose outcome is unknown: the MV may hold ``replaces``, ``value`` or the
    ``read_back`` shown (NaN when none)."""

    node: str
    value: float
    replaces: float
    read_back: float
    reason: str
    t: datetime
    kind = "unconfirmed"


@dataclass(frozen=True)
class ResolvedEvent(_Record):
    """An in-flight write found: the MV was read holding ``value`` (one of its values,
    or — with ``ours`` false — none of them)."""

    node: str
    value: float
    ours: bool
    t: datetime
    kind = "resolved"


@dataclass(frozen=True)
class LateEvent(_Record):
    """A write read back as not landed, on a session other than its own, that may still
    land (of ``value``, over ``replaced``) until ``gone_by`` — UTC wall time, for a
    recovery in another process: a session's life is the network's time, not the
    plant's."""

    node: str
    value: float
    replaced: float
    gone_by: datetime
    t: datetime
    kind = "late"


@dataclass(frozen=True)
class HeartbeatEvent(_Record):
    """A watchdog count about to be sent; 0 disarms the watchdog."""

    node: str
    value: int
    t: datetime
    kind = "heartbeat"


@dataclass(frozen=True)
class RecoveryEvent(_Record):
    """An agent process took over the run of an agent that died."""

    died_in: RunState | None
    pid: int
    t: datetime
    kind = "recovery"


@dataclass(frozen=True)
class TornTailEvent(_Record):
    """The journal's last line was cut (the agent died mid-write); its bytes kept as text."""

    torn: str
    t: datetime
    kind = "torn_tail"


@dataclass(frozen=True)
class ModelEvent(_Record):
    """A refit of the data so far while the test runs: is the model good enough yet?

    ``pairs`` holds each CV/MV pair's figures as
    :meth:`agent.run.fits.sufficiency.PairStatus.to_dict` gives them.
    """

    sufficient: bool
    reason: str
    tested_s: float
    pairs: list[dict[str, Any]]
    t: datetime
    kind = "model"


@dataclass(frozen=True)
class ReliefEvent(_Record):
    """A designed move held (``made`` NaN) or reversed (``made`` the value written
    instead) because a CV was beyond a soft limit (:mod:`agent.run.kernel.relief`)."""

    node: str
    asked: float
    made: float
    cv: str
    side: str
    limit: float
    value: float
    predicted: float
    why: str
    t: datetime
    kind = "relief"


@dataclass(frozen=True)
class ShiftEvent(_Record):
    """The rest of the designed schedule shifted later by ``by_s`` (``shift_s`` in all
    so far): the move of ``node`` designed for ``planned_s`` (s from the run's first
    scan) landed at ``made_s`` — the writer paused (a write retried each scan while the
    connection was lost, a long read) — and every later move keeps its designed hold
    from it, none sent back to back."""

    node: str
    planned_s: float
    made_s: float
    by_s: float
    shift_s: float
    why: str
    t: datetime
    kind = "shift"


Event = (
    StateEvent
    | InitialEvent
    | IntentEvent
    | WrittenEvent
    | UnconfirmedEvent
    | ResolvedEvent
    | LateEvent
    | HeartbeatEvent
    | RecoveryEvent
    | TornTailEvent
    | ModelEvent
    | ReliefEvent
    | ShiftEvent
)


def _get(record: dict[str, Any], key: str, kind: type) -> Any:
    if key not in record:
        raise UnreadableRecordError(f"no {key!r}")
    value = record[key]
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, int | float | str):
            raise UnreadableRecordError(f"{key!r} is not a number: {value!r}")
        try:
            return float(value)
        except ValueError:
            raise UnreadableRecordError(f"{key!r} is not a number: {value!r}") from None
    if kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise UnreadableRecordError(f"{key!r} is not an integer: {value!r}")
        return value
    if not isinstance(value, kind):
        raise UnreadableRecordError(f"{key!r} is not a {kind.__name__}: {value!r}")
    return value


def _time(record: dict[str, Any], key: str = "t") -> datetime:
    text = _get(record, key, str)
    try:
        t = datetime.fromisoformat(text)
    except ValueError:
        raise UnreadableRecordError(f"{key!r} is not a time: {text!r}") from None
    if t.tzinfo is None:
        raise UnreadableRecordError(f"{key!r} has no time zone: {text!r}")
    return t


def _state(value: Any) -> RunState:
    try:
        return RunState(value)
    except ValueError:
        raise UnreadableRecordError(f"unknown state {value!r}") from None


def _finite(record: dict[str, Any], key: str) -> float:
    x: float = _get(record, key, float)
    if not math.isfinite(x):
        raise UnreadableRecordError(f"{key!r} is not a finite number: {x!r}")
    return x


def _state_event(r: dict[str, Any]) -> Event:
    known = {"event", "state", "reason", "t"}
    extra = {k: v for k, v in r.items() if k not in known}
    return StateEvent(_state(r.get("state")), _get(r, "reason", str), _time(r), extra)


def _recovery_event(r: dict[str, Any]) -> Event:
    died, pid = r.get("died_in"), r.get("pid", 0)
    return RecoveryEvent(
        None if died in (None, "None") else _state(died),
        pid if isinstance(pid, int) else 0,
        _time(r),
    )


#: How each kind of record is read back: every field checked for its type (a number that
#: must be finite, finite), none guessed.
_READERS: dict[str, Callable[[dict[str, Any]], Event]] = {
    "state": _state_event,
    "initial": lambda r: InitialEvent(_get(r, "node", str), _finite(r, "value"), _time(r)),
    "intent": lambda r: IntentEvent(
        _get(r, "node", str),
        _finite(r, "value"),
        _finite(r, "replaces"),
        _time(r),
        bool(r.get("returning", False)),
    ),
    "written": lambda r: WrittenEvent(
        _get(r, "node", str), _finite(r, "value"), _finite(r, "read_back"), _time(r)
    ),
    "unconfirmed": lambda r: UnconfirmedEvent(
        _get(r, "node", str),
        _finite(r, "value"),
        _finite(r, "replaces"),
        _get(r, "read_back", float),
        _get(r, "reason", str),
        _time(r),
    ),
    "resolved": lambda r: ResolvedEvent(
        _get(r, "node", str), _finite(r, "value"), bool(r.get("ours", False)), _time(r)
    ),
    "late": lambda r: LateEvent(
        _get(r, "node", str),
        _finite(r, "value"),
        _finite(r, "replaced"),
        _time(r, "gone_by"),
        _time(r),
    ),
    "heartbeat": lambda r: HeartbeatEvent(_get(r, "node", str), _get(r, "value", int), _time(r)),
    "recovery": _recovery_event,
    "torn_tail": lambda r: TornTailEvent(_get(r, "torn", str), _time(r)),
    "relief": lambda r: ReliefEvent(
        _get(r, "node", str),
        _finite(r, "asked"),
        _get(r, "made", float),
        _get(r, "cv", str),
        _get(r, "side", str),
        _finite(r, "limit"),
        _get(r, "value", float),
        _get(r, "predicted", float),
        _get(r, "why", str),
        _time(r),
    ),
    "shift": lambda r: ShiftEvent(
        _get(r, "node", str),
        _finite(r, "planned_s"),
        _finite(r, "made_s"),
        _finite(r, "by_s"),
        _finite(r, "shift_s"),
        _get(r, "why", str),
        _time(r),
    ),
    "model": lambda r: ModelEvent(
        bool(r.get("sufficient", False)),
        _get(r, "reason", str),
        _get(r, "tested_s", float),
        _get(r, "pairs", list),
        _time(r),
    ),
}


def parse_event(record: Any) -> Event:
    """The event a journal record holds.

    Raises
    ------
    UnreadableRecordError
        When the record is not an event this agent knows (the reader skips it).
    """
    if not isinstance(record, dict):
        raise UnreadableRecordError(f"not a JSON object: {record!r:.60}")
    kind = record.get("event")
    reader = _READERS.get(kind) if isinstance(kind, str) else None
    if reader is None:
        raise UnreadableRecordError(f"unknown event {kind!r}")
    return reader(record)
