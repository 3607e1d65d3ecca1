"""The guard's monitor: what, in one scan, ends the test.

Pure: it is given each scan's readings (or the news that the scan could not be read) and
says whether to abort and why. It watches every CV against its limits, the mode of every
loop the plan names, each MV against the value the agent set (the operator's word wins),
Bad quality held for more than the plan's number of scans, a CV frozen for longer than
the plan allows, a connection lost (or every scan read refused) for longer than the plan
allows — and source timestamps that go back in time, which only a DCS restart (or its
clock jumping) makes: after one, a changed mode or MV is the restart's doing, not the
operator's. Between scans it is given the values the watched modes and MVs took since
the last scan (:meth:`Monitor.between`): a mode the plan does not allow, or an MV value
the agent did not set, ends the test even when the scan read shows it back.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from datetime import datetime

from agent.dcs.client import Reading
from agent.dcs.watch import Change
from agent.plan import Plan

__all__ = ["Abort", "AbortCause", "Monitor"]


class AbortCause(enum.StrEnum):
    """Why a test ended early."""

    CV_LIMIT = "cv_limit"
    MODE_CHANGED = "mode_changed"
    MV_CHANGED = "mv_changed"
    BAD_QUALITY = "bad_quality"
    FROZEN = "frozen"
    CONNECTION_LOST = "connection_lost"
    SERVER_RESTARTED = "server_restarted"
    OPERATOR_ABORT = "operator_abort"
    SERVICE_STOPPED = "service_stopped"  # the service stopping (SIGTERM), not an operator
    PLANT_REFUSED = "plant_refused"
    MOVE_OUTSIDE_LIMITS = "move_outside_limits"
    APPROVAL_EXPIRED = "approval_expired"
    RECORD_FAILED = "record_failed"
    INTERNAL_ERROR = "internal_error"


@dataclass(frozen=True)
class Abort:
    """The monitor's verdict to end the test.

    Attributes
    ----------
    cause
        The kind of trouble.
    message
        What happened, for the operator (tag, value, limit).
    tag
        The tag concerned, when one is.
    """

    cause: AbortCause
    message: str
    tag: str | None = None


class Monitor:
    """Judges each scan of a running test.

    Parameters
    ----------
    plan
        The approved plan.
    owns
        ``owns(node, value)``: the MV value is one the agent set (the guard's
        :meth:`~agent.run.kernel.guard.Guard.owns`).
    restored
        ``restored(node, value)``: the MV was put back to its value before the test while
        the connection was lost (the guard's :meth:`~agent.run.kernel.guard.Guard.restored`):
        the DCS watchdog's doing, ``connection_lost``, not the operator's.
    """

    def __init__(
        self,
        plan: Plan,
        owns: Callable[[str, float], bool],
        restored: Callable[[str, float], bool] = lambda _node, _value: False,
    ) -> None:
        self.plan = plan
        self._owns = owns
        self._restored = restored
        self._loops = plan.loop_map()
        self._modes = plan.wanted_modes()
        self._watched = [mv.node for mv in plan.mvs] + [cv.tag for cv in plan.cvs]
        self._watched += [n for t in self._modes for n in self._loops.loop(t).mode_nodes]
        #: What :meth:`between` is given the changes of: the mode nodes and the MVs.
        self.between_tags = [n for t in self._modes for n in self._loops.loop(t).mode_nodes]
        self.between_tags += [mv.node for mv in plan.mvs]
        self._last: dict[str, Reading] = {}  # the watched nodes' readings at the last scan
        self._bad_scans = 0
        self._lost_since: datetime | None = None
        self._frozen: dict[str, tuple[float, datetime]] = {}
        self._stamps: dict[str, datetime] = {}

    def _went_back(self, readings: Mapping[str, Reading]) -> Abort | None:
        """A tag whose source timestamp is earlier than the one it had before."""
        for tag, r in readings.items():
            if r.source_time is None:
                continue
            before = self._stamps.get(tag)
            self._stamps[tag] = r.source_time
            if before is not None and r.source_time < before:
                back = (before - r.source_time).total_seconds()
                return Abort(
                    AbortCause.SERVER_RESTARTED,
                    f"{tag}'s source timestamp went back {back:.3g} s: the DCS restarted or "
                    "its clock jumped",
                    tag,
                )
        return None

    def scan(self, when: datetime, readings: Mapping[str, Reading]) -> Abort | None:
        """Judge one scan read at ``when``."""
        self._lost_since = None
        if not self._last:  # what the first changes start from
            self._last = {t: r for t, r in readings.items() if t in self.between_tags}
        restarted = self._went_back(readings)
        if restarted is not None:
            return restarted
        for cv in self.plan.cvs:
            r = readings.get(cv.tag)
            # An Uncertain value past the limit counts too: the plant's best word on it.
            value = math.nan if r is None else r.value if r.good else r.uncertain
            if math.isfinite(value) and not cv.low <= value <= cv.high:
                assert r is not None  # a finite value came with a reading
                flag = "" if r.good else f" (status {r.status})"
                return Abort(
                    AbortCause.CV_LIMIT,
                    f"CV {cv.tag} is {value:g}{flag}, outside its limits {cv.low:g} .. {cv.high:g}",
                    cv.tag,
                )
        unjudged: list[str] = []
        for tag, want in self._modes.items():
            verdict = self._loops.judge(tag, want, readings)
            if verdict.ok is None:  # not read good: counted with the bad scans below
                unjudged.append(verdict.node)
            elif not verdict.ok:
                return Abort(
                    AbortCause.MODE_CHANGED,
                    f"{tag} went to {verdict.shown}; the plan needs {want}: the operator has "
                    "taken over",
                    verdict.node,
                )
        for mv in self.plan.mvs:
            r = readings.get(mv.node)
            if r is not None and r.good and not self._owns(mv.node, r.value):
                if self._restored(mv.node, r.value):
                    return Abort(
                        AbortCause.CONNECTION_LOST,
                        f"{mv.node} is back at its initial value {r.value:g} after the "
                        "connection to the DCS was lost: put back by the DCS watchdog",
                        mv.node,
                    )
                return Abort(
                    AbortCause.MV_CHANGED,
                    f"{mv.node} is {r.value:g}, not a value the agent wrote: the operator has "
                    "taken over",
                    mv.node,
                )
        bad = [t for t in self._watched if (r := readings.get(t)) is None or not r.good]
        bad += [n for n in unjudged if n not in bad]
        self._bad_scans = self._bad_scans + 1 if bad else 0
        if self._bad_scans > self.plan.run.bad_scans:
            statuses = ", ".join(
                f"{t} {readings[t].status if t in readings else 'missing'}" for t in bad
            )
            return Abort(
                AbortCause.BAD_QUALITY,
                f"bad quality for {self._bad_scans} scans: {statuses}",
                bad[0],
            )
        for cv in self.plan.cvs:
            r = readings.get(cv.tag)
            if r is None or not r.good or not math.isfinite(r.value):
                continue
            held = self._frozen.get(cv.tag)
            if held is None or held[0] != r.value:
                self._frozen[cv.tag] = (r.value, when)
            elif (when - held[1]).total_seconds() >= self.plan.run.frozen_s:
                return Abort(
                    AbortCause.FROZEN,
                    f"CV {cv.tag} has stood at exactly {r.value:g} for "
                    f"{(when - held[1]).total_seconds():.0f} s: the instrument looks frozen",
                    cv.tag,
                )
        return None

    def between(self, changes: Sequence[Change], readings: Mapping[str, Reading]) -> Abort | None:
        """Judge the values the watched nodes took between the last scan and this one
        (``changes``, in the order they came; ``readings``: this scan's, already judged
        by :meth:`scan`). A mode the plan does not allow — even one gone back by the scan
        — ends the test ``mode_changed``; an MV value the agent did not set (good, not
        one :meth:`~agent.run.kernel.guard.Guard.owns`) ends it ``mv_changed``. The message says
        what the loop went to, when (source time), and whether it was back at the scan.
        Modes are judged by the plan's loop map, a target and actual pair together.
        """
        state = dict(self._last)  # the mode nodes as they stood, change by change
        self._last = {t: r for t, r in readings.items() if t in self.between_tags}
        for change in changes:
            tag, r = change.tag, change.reading
            at = _clock(r.source_time)
            for mv in self.plan.mvs:
                if tag != mv.node or not r.good or self._owns(tag, r.value):
                    continue
                # A value the DCS watchdog put back during an outage is the scan's to
                # judge (connection_lost), not a takeover.
                if not self._restored(tag, r.value):
                    now = readings.get(tag)
                    back = now is not None and now.good and self._owns(tag, now.value)
                    return Abort(
                        AbortCause.MV_CHANGED,
                        f"{tag} went to {r.value:g} at {at}{' and back' if back else ''}, "
                        "not a value the agent wrote: the operator has taken over",
                        tag,
                    )
            state[tag] = r
            for loop, want in self._modes.items():
                if tag not in self._loops.loop(loop).mode_nodes:
                    continue
                verdict = self._loops.judge(loop, want, state)
                if verdict.ok is False:
                    back = self._loops.judge(loop, want, readings).ok is True
                    return Abort(
                        AbortCause.MODE_CHANGED,
                        f"{loop} went to {verdict.shown} at {at}{' and back' if back else ''}; "
                        f"the plan needs {want}: the operator has taken over",
                        verdict.node,
                    )
        return None

    def lost(self, when: datetime, reason: str, *, refused: bool = False) -> Abort | None:
        """A scan at ``when`` that could not be read: the connection failed, or
        (``refused``) the DCS answered and refused the Read (a service fault, busy). Either
        leaves the test without data to judge it on; past ``connection_lost_s`` it ends
        (``connection_lost``, the message saying which it was at the last scan)."""
        if self._lost_since is None:
            self._lost_since = when
        gone = (when - self._lost_since).total_seconds()
        if gone > self.plan.run.connection_lost_s:
            what = (
                f"the DCS has refused the scan reads for {gone:.0f} s ({reason}): no data to "
                "judge the test on"
                if refused
                else f"the connection to the DCS has been lost for {gone:.0f} s ({reason})"
            )
            return Abort(AbortCause.CONNECTION_LOST, what)
        return None


def _clock(t: datetime | None) -> str:
    """A source time as the operator's trend shows it: ``HH:MM:SS.sss`` (UTC)."""
    if t is None:
        return "an unknown time (no source timestamp)"
    return t.strftime("%H:%M:%S.") + f"{t.microsecond // 1000:03d}"
