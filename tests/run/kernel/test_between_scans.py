"""The monitor's judgement of what the watched modes and MVs did between two scans."""

from __future__ import annotations

from datetime import timedelta

import pytest

from agent.dcs.client import Reading
from agent.dcs.watch import Change
from agent.plan import Plan
from agent.run import AbortCause, Monitor

from ..fakes import T0, steps_plan


def _at(s: float, v: float, good: bool = True) -> Reading:
    return Reading(
        v if good else float("nan"),
        "Good" if good else "BadSensorFailure",
        good,
        T0 + timedelta(seconds=s),
    )


def _scan(s: float, mode: float = 0.0, op: float = 50.0) -> dict[str, Reading]:
    return {
        "TIC-101.PV": _at(s, 350.0),
        "TIC-101.OP": _at(s, op),
        "TIC-101.MODE": _at(s, mode),
        "FIC-101.MODE": _at(s, 2.0),
    }


def _owns(node: str, value: float) -> bool:
    """The guard's answer: only an MV has a value the agent set (any other node raises)."""
    return {"TIC-101.OP": 50.0}[node] == value


def _monitor(plan: Plan | None = None) -> Monitor:
    m = Monitor(plan or steps_plan(), _owns)
    assert m.scan(T0, _scan(0.0)) is None
    return m


def test_a_mode_gone_and_back_between_scans_is_a_takeover() -> None:
    """TIC-101 in AUTO at 2.5 s and back in MAN at 3 s, both scans MAN: mode_changed,
    saying when (source time, ms) and that it came back."""
    m = _monitor()
    now = _scan(6.0)
    assert m.scan(T0 + timedelta(seconds=6), now) is None
    changes = [Change("TIC-101.MODE", _at(2.5, 1.0)), Change("TIC-101.MODE", _at(3.0, 0.0))]
    verdict = m.between(changes, now)
    assert verdict is not None
    assert verdict.cause is AbortCause.MODE_CHANGED
    assert verdict.tag == "TIC-101.MODE"
    assert f"TIC-101 went to AUTO at {T0 + timedelta(seconds=2.5):%H:%M:%S}.500 and back" in (
        verdict.message
    )


@pytest.mark.parametrize(
    "changes",
    [
        [],
        [Change("TIC-101.MODE", _at(3.0, 0.0)), Change("TIC-101.OP", _at(3.0, 50.0))],
        [Change("FIC-101.MODE", _at(3.0, 2.0))],
        [Change("TIC-101.MODE", _at(3.0, 0.0, good=False))],  # Bad: no takeover
        [Change("TIC-101.OP", _at(3.0, 0.0, good=False))],
        [Change("TIC-101.PV", _at(3.0, 500.0))],  # not a watched node: the scan judges it
    ],
)
def test_changes_the_plan_allows_carry_on(changes: list[Change]) -> None:
    """New timestamps of the modes wanted, the agent's MV value, Bad readings: no verdict."""
    m = _monitor()
    assert m.between(changes, _scan(6.0)) is None


def test_a_required_mode_of_another_loop_counts_too() -> None:
    """FIC-101 out of CAS for a moment (the plan requires CAS): mode_changed."""
    verdict = _monitor().between([Change("FIC-101.MODE", _at(4.0, 1.0))], _scan(6.0))
    assert verdict is not None
    assert verdict.cause is AbortCause.MODE_CHANGED
    assert "FIC-101 went to AUTO" in verdict.message


def test_an_mv_value_the_agent_did_not_set_between_scans_is_a_takeover() -> None:
    """TIC-101.OP at 57 for a moment, back at the agent's 50 by the scan: mv_changed."""
    changes = [Change("TIC-101.OP", _at(2.0, 57.0)), Change("TIC-101.OP", _at(2.2, 50.0))]
    verdict = _monitor().between(changes, _scan(6.0))
    assert verdict is not None
    assert verdict.cause is AbortCause.MV_CHANGED
    assert "TIC-101.OP went to 57 at" in verdict.message
    assert "and back" in verdict.message


def test_a_change_still_in_force_at_the_scan_is_not_said_to_be_back() -> None:
    """A change the scan read still shows (a notification judged first): no "and back"."""
    verdict = _monitor().between([Change("TIC-101.MODE", _at(5.0, 1.0))], _scan(6.0, mode=1.0))
    assert verdict is not None
    assert "and back" not in verdict.message


def test_a_target_mode_alone_gone_between_scans_is_a_takeover() -> None:
    """A Fieldbus loop whose target went to AUTO (bits) while the actual stayed MAN: the
    loop map judges the pair, and the target's request is a takeover."""
    plan = steps_plan(
        mode_coding="bitmask",
        loops={"TIC-101": {"mode_target": True}},
    )
    m = Monitor(plan, _owns)
    first = _scan(0.0, mode=16.0) | {
        "TIC-101.MODE_TARGET": _at(0.0, 16.0),
        "FIC-101.MODE": _at(0.0, 4.0),
    }
    assert m.scan(T0, first) is None
    verdict = m.between([Change("TIC-101.MODE_TARGET", _at(3.0, 8.0))], first)
    assert verdict is not None
    assert verdict.cause is AbortCause.MODE_CHANGED
    assert "target AUTO" in verdict.message
