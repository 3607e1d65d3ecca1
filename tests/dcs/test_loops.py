"""The loop map: mode numbers or Fieldbus bits, target and actual, loops without some nodes."""

from __future__ import annotations

from datetime import UTC, datetime

import pytest

from agent.dcs.client import Reading
from agent.dcs.loops import FF_MODE_BITS, Loop, LoopMap, ModeCoding
from agent.errors import PlanError
from agent.plan import parse_plan

from ..plan.test_plan import base

T0 = datetime(2026, 1, 5, 6, 0, tzinfo=UTC)


def good(v: float) -> Reading:
    return Reading(v, "Good", True, T0)


BITS = ModeCoding("bitmask", dict(FF_MODE_BITS))
FIELDBUS = LoopMap({"TIC-101": Loop("TIC-101", mode_target=True)}, BITS)


@pytest.mark.parametrize(
    ("actual", "target", "want", "ok", "shown"),
    [
        (16, 16, "MAN", True, "MAN"),
        (8, 8, "MAN", False, "AUTO"),
        (16, 8, "MAN", False, "MAN (target AUTO)"),  # the operator asked for AUTO
        (64, 16, "MAN", False, "IMAN"),  # initialising: not the MAN the operator set
        (16 | 128, 16, "MAN", False, "OOS"),  # out of service outranks every other bit
        (0, 16, "MAN", False, "0 (not a mode of this plan)"),
    ],
)
def test_fieldbus_modes_are_judged_on_the_actual_and_the_target(
    actual: int, target: int, want: str, ok: bool, shown: str
) -> None:
    """The actual mode is the highest-priority bit set; the target must agree."""
    check = FIELDBUS.judge_values("TIC-101", want, good(actual), good(target))
    assert (check.ok, check.shown) == (ok, shown)


def test_a_mode_read_bad_is_unknown_not_another_mode() -> None:
    """Bad quality on either mode node: ``ok`` None (the guard waits, the monitor counts)."""
    bad = Reading(float("nan"), "BadCommunicationError", False, T0)
    assert FIELDBUS.judge_values("TIC-101", "MAN", bad, good(16)).ok is None
    assert FIELDBUS.judge_values("TIC-101", "MAN", good(16), bad).ok is None
    assert FIELDBUS.judge_values("TIC-101", "MAN", good(16), None).ok is None


def test_numbered_modes_and_loops_without_a_mode() -> None:
    """The default coding is MAN 0, AUTO 1, CAS 2 on one node; a loop without a mode node
    (a hand valve) has nothing to judge; a loop the map does not name has all four."""
    loops = LoopMap({"HV-7": Loop("HV-7", frozenset({"OP"}))})
    assert loops.judge("TIC-101", "AUTO", {"TIC-101.MODE": good(1)}).ok is True
    assert loops.judge("TIC-101", "MAN", {"TIC-101.MODE": good(2)}).shown == "CAS"
    assert loops.judge("HV-7", "MAN", {}).ok is True
    assert loops.loop("HV-7").recorded() == ["HV-7.OP"]
    assert loops.loop("TIC-101").recorded() == [
        "TIC-101.PV",
        "TIC-101.SP",
        "TIC-101.OP",
        "TIC-101.MODE",
    ]


def test_the_plan_builds_the_map_and_refuses_an_mv_without_its_node() -> None:
    """``loops``, ``mode_coding`` and ``modes`` in a plan: recorded tags follow the map;
    an MV writing a node its loop lacks is one clear message."""
    data = base()
    data["mode_coding"] = "bitmask"
    data["loops"] = {"TIC-101": {"mode_target": True}, "FIC-101": {"absent": ["SP", "PV"]}}
    plan = parse_plan(data, "p.yaml")
    tags = plan.recorded_tags()
    assert "TIC-101.MODE_TARGET" in tags
    assert "FIC-101.MODE" in tags
    assert "FIC-101.SP" not in tags
    assert plan.loop_map().coding.values["MAN"] == 16
    data["loops"] = {"TIC-101": {"absent": ["SP"]}}
    data["mvs"][0].update(write="SP", mode="AUTO")
    with pytest.raises(PlanError) as err:
        parse_plan(data, "p.yaml")
    assert "TIC-101 has no SP node" in str(err.value)


def test_a_cascade_primary_records_its_secondary_and_cannot_cascade_to_itself() -> None:
    """``cascade_to``: the secondary's PV and SP are recorded with the primary; a loop
    named as its own secondary is one clear message."""
    data = base()
    data["loops"] = {"TIC-101": {"cascade_to": "FIC-101"}}
    tags = parse_plan(data, "p.yaml").recorded_tags()
    assert {"FIC-101.PV", "FIC-101.SP"} <= set(tags)
    data["loops"] = {"TIC-101": {"cascade_to": "TIC-101"}}
    with pytest.raises(PlanError) as err:
        parse_plan(data, "p.yaml")
    assert "cascade_to names the loop itself" in str(err.value)


@pytest.mark.parametrize(
    ("change", "why"),
    [
        (
            {"loops": {"AIC-103": {"absent": ["MODE"]}}},
            "required_modes names AIC-103, which has no MODE node",
        ),
        ({"mode_coding": "bitmask", "modes": {"AUTO": 24}}, "a bitmask mode is one bit"),
        ({"mode_coding": "bitmask", "modes": {"AUTO": 4}}, "two modes share a value"),
        ({"dvs": ["TIC-101.PV"]}, "listed as both CV and DV"),
    ],
)
def test_a_mode_table_or_loop_that_would_let_a_wrong_mode_pass_is_refused(
    change: dict[str, object], why: str
) -> None:
    """A required mode nothing can check, a bitmask whose AUTO is also MAN's or CAS's bit,
    a CV that a DV's leniency would cover: each refused in one message."""
    data = {**base(), **change}
    with pytest.raises(PlanError) as err:
        parse_plan(data, "p.yaml")
    assert why in str(err.value)


def test_a_good_status_without_a_number_is_a_bad_reading() -> None:
    """A node read Good whose value is null or a string is unusable: bad, never a value
    to judge a limit, a mode or a takeover on."""
    from asyncua import ua

    from agent.dcs.reading import NOT_A_NUMBER, reading_of  # the one place readings are made

    for raw in (ua.Variant("AUTO"), ua.Variant(float("nan")), ua.Variant(None)):
        r = reading_of(ua.DataValue(raw))
        assert (r.good, r.status) == (False, NOT_A_NUMBER)
    assert reading_of(ua.DataValue(ua.Variant(16, ua.VariantType.Int32))).value == 16.0
