"""The service's progress events carry the latest refit (a plan with stop_when) as JSON."""

from __future__ import annotations

import json
import math
from datetime import UTC, datetime

from agent.identify.models import ProcessModel
from agent.run.fits.sufficiency import PairStatus, Sufficiency
from agent.run.parts.moves import Move
from agent.run.tasks import Progress
from agent.service.live import progress_dict


def test_a_progress_line_with_a_refit_is_json_with_each_pairs_figures() -> None:
    """The verdict's pairs, their figures (an infinite one as null) and the model."""
    pair = PairStatus(
        "TIC-601.PV",
        "TIC-601.OP",
        0.8,
        0.004,
        math.inf,
        0.003,
        "A",
        False,
        "dynamics ±inf % > ±25 %",
        ProcessModel("fopdt", 0.8, 22.7, 45.0),
        True,
    )
    verdict = Sufficiency(datetime(2026, 1, 5, 6, 40, tzinfo=UTC), 1800.0, (pair,), False, "x")
    p = Progress(1800.0, 1980.0, 30, 64, None, (), (), verdict)
    d = json.loads(json.dumps(progress_dict(p), allow_nan=False))
    (shown,) = d["model"]["pairs"]
    assert shown["gain"] == 0.8
    assert shown["gain_ci95_rel"] == 0.004
    assert shown["dynamics_ci95_rel"] is None
    assert shown["model"]["deadtime_s"] == 22.7
    assert d["model"]["sufficient"] is False
    assert "model not yet: TIC-601.PV/TIC-601.OP K 0.8 ±0.4 %" in p.line()
    assert progress_dict(Progress(0.0, 1.0, 0, 1, None, (), ()))["model"] is None


def test_a_cvs_soft_limits_are_in_its_progress_entry_and_line() -> None:
    """A CV with soft limits carries them (a side without one as null); one without has
    both null; the progress line shows them beside the hard limits."""
    p = Progress(
        60.0,
        600.0,
        1,
        10,
        None,
        (),
        (("TIC-101.PV", 350.0, 320.0, 380.0), ("AIC-103.PV", 3.0, 1.5, 6.0)),
        None,
        {"TIC-101.PV": (335.0, None)},
    )
    d = json.loads(json.dumps(progress_dict(p), allow_nan=False))
    heater, o2 = d["cvs"]
    assert (heater["soft_low"], heater["soft_high"]) == (335.0, None)
    assert (o2["soft_low"], o2["soft_high"]) == (None, None)
    assert "soft" not in d
    assert "TIC-101.PV 350 [320..380 soft 335..-]" in p.line()
    assert "AIC-103.PV 3 [1.5..6]" in p.line()


def test_a_progress_entry_says_what_happens_next_in_plant_time() -> None:
    """The last move and the next designed one each with its plant time beside its
    seconds from the start; this scan's plant time and the start's, the zone said; the
    line names the next move."""
    t0 = datetime(2026, 1, 5, 7, 0, tzinfo=UTC)
    p = Progress(
        1500.0,
        1254.0,
        3,
        8,
        Move(1494.0, "TIC-101.OP", 54.0),
        (),
        (),
        now=datetime(2026, 1, 5, 7, 25, tzinfo=UTC),
        started_at=t0,
        next_move=Move(1872.0, "TIC-101.OP", 46.0),
    )
    d = json.loads(json.dumps(progress_dict(p), allow_nan=False))
    assert d["last_move"] == {
        "t_s": 1494.0,
        "node": "TIC-101.OP",
        "value": 54.0,
        "time": "2026-01-05T07:24:54+00:00",
    }
    assert d["next_move"]["time"] == "2026-01-05T07:31:12+00:00"
    assert d["next_move"]["value"] == 46.0
    assert (d["now"], d["started_at"], d["zone"]) == (
        "2026-01-05T07:25:00+00:00",
        "2026-01-05T07:00:00+00:00",
        "UTC",
    )
    assert "next TIC-101.OP -> 46 at 31.2 min" in p.line()
    assert progress_dict(Progress(0.0, 1.0, 0, 1, None, (), ()))["next_move"] is None
