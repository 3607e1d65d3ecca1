"""Design for a precision: the bound as the test goes on, the amplitude and length for a
target, and the signal kind recommended with its reason."""

from __future__ import annotations

import itertools
import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from agent.cli import main
from agent.identify import ProcessModel
from agent.identify.crb import bounds_over_time, cramer_rao, sensitivity
from agent.plan import parse_plan
from agent.signals import DesignReport, MvEnvelope, Schedule, gbn, prbs, steps
from agent.signals.plan_design import design_plan
from agent.signals.precision import DEFAULT_TARGET, Precision, precision
from agent.signals.recommend import recommend

PLANS = Path(__file__).resolve().parents[2] / "config" / "plans"
PIPE = ProcessModel("fopdt", 0.8, 22.0, 45.0)  # the pure-deadtime plan's prior
SCAN_S = 3.0
ENV = MvEnvelope(
    low=20.0, high=80.0, max_move=30.0, min_hold_s=9.0, max_duration_s=8 * 3600.0, scan_s=SCAN_S
)


def pipe_prbs(amplitude: float = 3.0, periods: int = 2) -> Schedule:
    return prbs("TIC-601.OP", 50.0, amplitude, ENV, 22.0, 45.0, periods=periods)


def pipe_plan(**prior: Any) -> dict[str, Any]:
    data: dict[str, Any] = yaml.safe_load((PLANS / "pure_deadtime_open_loop.yaml").read_text())
    data["mvs"][0]["prior"].update(prior)
    return data


def test_sensitivity_has_the_three_parameters_first_and_the_nuisances_after() -> None:
    """Gain, deadtime, lag, bias, initial state; an integrating model adds its ramp."""
    u = pipe_prbs().sample(SCAN_S) - 50.0
    j_mat = sensitivity(PIPE, u, SCAN_S)
    assert j_mat.shape == (len(u), 5)
    np.testing.assert_allclose(j_mat[:, 0], PIPE.simulate(u, SCAN_S) / PIPE.gain, rtol=1e-6)
    assert np.all(j_mat[:, 3] == 1.0)
    ramp = sensitivity(ProcessModel("integrating", 0.01, 22.0, 45.0), u, SCAN_S)
    assert ramp.shape == (len(u), 6)


def test_the_bound_over_time_ends_at_the_bound_of_the_whole_record() -> None:
    """The running sum of JᵀJ blocks ends at cramer_rao's JᵀJ."""
    u = pipe_prbs().sample(SCAN_S) - 50.0
    times, bounds = bounds_over_time(PIPE, u, SCAN_S, 0.5)
    whole = cramer_rao(PIPE, u, SCAN_S, 0.5)
    assert len(times) == len(bounds) == 200
    assert times[-1] == pytest.approx(len(u) * SCAN_S)
    for name in ("gain", "deadtime_s", "lag_s"):
        assert getattr(bounds[-1], name) == pytest.approx(getattr(whole, name), rel=1e-9)


def test_the_bound_shrinks_as_one_over_root_time_for_a_prbs() -> None:
    """A quarter of a four-period PRBS (one period) knows the gain half as well as all of it."""
    u = pipe_prbs(periods=4).sample(SCAN_S) - 50.0
    times, bounds = bounds_over_time(PIPE, u, SCAN_S, 0.5)
    quarter = int(np.argmin(np.abs(times - times[-1] / 4.0)))
    assert times[quarter] == pytest.approx(times[-1] / 4.0, rel=0.01)
    assert bounds[quarter].gain / bounds[-1].gain == pytest.approx(2.0, rel=0.15)
    gains = [b.gain for b in bounds]
    assert all(a >= b for a, b in itertools.pairwise(gains))  # only ever narrows


def test_before_the_pv_answers_the_gain_is_unbounded() -> None:
    """Within the deadtime the record says nothing of the gain: inf, not the 0 of a pinv."""
    u = pipe_prbs().sample(SCAN_S) - 50.0
    times, bounds = bounds_over_time(PIPE, u, SCAN_S, 0.5)
    assert times[0] < PIPE.deadtime_s
    assert math.isinf(bounds[0].gain)
    assert math.isfinite(bounds[-1].gain)


@pytest.mark.parametrize("noise_sd", [0.05, 3.0], ids=["over-designed", "short"])
@pytest.mark.parametrize("kind", ["prbs", "gbn", "steps"])
def test_the_amplitude_for_target_meets_the_target(kind: str, noise_sd: float) -> None:
    """Redesigned at the amplitude it names, the schedule ends exactly at the target."""

    def design(amplitude: float) -> Schedule:
        if kind == "prbs":
            return pipe_prbs(amplitude)
        if kind == "gbn":
            return gbn("TIC-601.OP", 50.0, amplitude, ENV, 22.0, 45.0, 3780.0, seed=3)
        return steps("TIC-601.OP", 50.0, amplitude, ENV, 22.0, 45.0, 3780.0, seed=3)

    first = precision(design(3.0), 3.0, SCAN_S, PIPE, noise_sd)
    again = precision(
        design(first.amplitude_for_target), first.amplitude_for_target, SCAN_S, PIPE, noise_sd
    )
    assert again.worst_ratio == pytest.approx(1.0, rel=0.02)
    assert (first.amplitude_for_target < 3.0) == (first.time_to_target_s is not None)


def test_a_target_out_of_reach_has_no_time_and_a_length_that_reaches_it() -> None:
    """At 3.0 noise the PRBS misses ±10 %; played on to the length named, it reaches it."""
    sch = pipe_prbs()
    p = precision(sch, 3.0, SCAN_S, PIPE, 3.0)
    assert p.time_to_target_s is None
    assert p.moves_to_target is None
    assert p.worst_ratio > 1.0
    assert p.duration_for_target_s == pytest.approx(sch.duration_s * p.worst_ratio**2, rel=1e-6)
    longer = precision(sch.repeated(p.duration_for_target_s), 3.0, SCAN_S, PIPE, 3.0)
    assert longer.worst_ratio == pytest.approx(1.0, rel=0.05)


def test_the_target_waits_for_one_settling_time_and_counts_the_moves_made() -> None:
    """The bound is met before θ + 4τ; the target counts from then, and the moves before it."""
    sch = pipe_prbs()
    p = precision(sch, 3.0, SCAN_S, PIPE, 0.05)
    settle = PIPE.deadtime_s + 4.0 * PIPE.lag_s
    times, bounds = bounds_over_time(PIPE, sch.sample(SCAN_S) - 50.0, SCAN_S, 0.05)
    early = int(np.searchsorted(times, settle)) - 1
    assert 1.96 * bounds[early].gain / PIPE.gain < DEFAULT_TARGET[0]
    assert p.time_to_target_s == settle == p.settling_time_s
    levels = np.concatenate(([sch.base], sch.values))
    made = [
        t
        for t, a, b in zip(sch.times_s, levels[:-1], levels[1:], strict=True)
        if a != b and t < settle
    ]
    assert p.moves_to_target == len(made) > 0
    assert p.gain_ci95_rel_1h is not None
    assert p.gain_ci95_rel <= p.gain_ci95_rel_1h
    assert (p.gain_target, p.dynamics_target) == DEFAULT_TARGET


def _report(kind: str, duration_s: float, p: Precision | None) -> DesignReport:
    return DesignReport(
        mv="TIC-601.OP",
        kind=kind,
        rule="",
        duration_s=duration_s,
        moves=10,
        largest_move=6.0,
        autocorrelation_lag1=0.9,
        pv_excursion=2.0,
        gain_ci95_halfwidth=0.01,
        precision=p,
    )


BASE = Precision(
    amplitude=3.0,
    gain_target=0.10,
    dynamics_target=0.25,
    gain_ci95_rel=0.02,
    dynamics_ci95_rel=0.05,
    gain_ci95_rel_1h=0.03,
    time_to_target_s=1800.0,
    moves_to_target=12,
    amplitude_for_target=0.6,
    duration_for_target_s=1800.0,
    settling_time_s=202.0,
)


def test_the_recommendation_is_the_kind_first_at_the_target() -> None:
    """The soonest wins; its reason names every kind, with numbers."""
    reports: dict[str, DesignReport | str] = {
        "prbs": _report("prbs", 3780.0, replace(BASE, time_to_target_s=3480.0, moves_to_target=20)),
        "gbn": _report("gbn", 3780.0, replace(BASE, time_to_target_s=2520.0, moves_to_target=30)),
        "steps": _report(
            "steps",
            3780.0,
            replace(BASE, time_to_target_s=None, moves_to_target=None, gain_ci95_rel=0.2),
        ),
        "doublets": "TIC-601.OP: doublets need a prior and signal.pv_margin",
    }
    choice = recommend(reports, ENV, 50.0)
    assert choice.kind == "gbn"
    assert choice.reason.startswith(
        "gbn: reaches gain ±10 % and response ±25 % in 42.0 min after 30 moves"
    )
    assert "prbs 58.0 min after 20 moves" in choice.reason
    assert "steps not within the 63.0 min planned" in choice.reason
    assert "doublets refused" in choice.reason


def test_a_tie_goes_to_the_tighter_intervals_at_the_end() -> None:
    """Both at the target after one settling time: the kind whose intervals are tighter
    at the end wins, though it moves more."""
    reports: dict[str, DesignReport | str] = {
        "gbn": _report("gbn", 3780.0, replace(BASE, moves_to_target=6, gain_ci95_rel=0.01)),
        "steps": _report("steps", 3780.0, replace(BASE, moves_to_target=1, gain_ci95_rel=0.03)),
    }
    assert recommend(reports, ENV, 50.0).kind == "gbn"


def test_a_tie_goes_to_fewer_moves() -> None:
    reports: dict[str, DesignReport | str] = {
        "prbs": _report("prbs", 3780.0, replace(BASE, moves_to_target=9)),
        "gbn": _report("gbn", 3780.0, replace(BASE, moves_to_target=4)),
    }
    assert recommend(reports, ENV, 50.0).kind == "gbn"


def test_with_stop_when_a_prbs_is_ranked_by_when_its_period_lets_it_end() -> None:
    """A PRBS first at the target (20 min) but of 31.5 min periods ends after a period
    under stop_when; a GBN at the target after 25 min ends then and is recommended."""
    reports: dict[str, DesignReport | str] = {
        "prbs": _report("prbs", 3780.0, replace(BASE, time_to_target_s=1200.0)),
        "gbn": _report("gbn", 3780.0, replace(BASE, time_to_target_s=1500.0)),
    }
    assert recommend(reports, ENV, 50.0).kind == "prbs"  # without stop_when
    choice = recommend(reports, ENV, 50.0, {"prbs": 1890.0, "gbn": 0.0})
    assert choice.kind == "gbn"
    assert "prbs 20.0 min after 12 moves, ending after 31.5 min" in choice.reason
    # min_duration holds both: the earlier target no longer decides, the tie-breaks do
    held = recommend(reports, ENV, 50.0, {"prbs": 3000.0, "gbn": 3000.0})
    assert "its stop_when letting it end after 50.0 min" in held.reason


def test_out_of_reach_the_closest_is_named_with_what_each_would_need() -> None:
    """At 3.0 noise no kind reaches ±10 % in the plan's hour: the closest is recommended,
    with the amplitude (and whether the envelope allows it) and the length of each."""
    (design,) = design_plan(parse_plan(pipe_plan(noise_sd=3.0), "noisy.yaml"))
    reports = {design.schedule.kind: design.report, **design.alternatives}
    judged = {
        k: r.precision
        for k, r in reports.items()
        if isinstance(r, DesignReport) and r.precision is not None
    }
    assert set(judged) == {"prbs", "gbn", "steps"}
    assert all(p.time_to_target_s is None for p in judged.values())
    closest = min(judged, key=lambda k: judged[k].worst_ratio)
    assert design.recommended == closest
    text = design.recommendation
    assert text.startswith(f"{closest}, the closest: no kind reaches gain ±10 % and response ±25 %")
    for kind, p in judged.items():
        assert f"{kind} needs ±{p.amplitude_for_target:.3g} instead of ±3" in text
    assert (
        judged["prbs"].amplitude_for_target > 5.0
    )  # max_move 10: a PRBS swings twice its amplitude
    assert "above the ±5 max_move 10 allows" in text
    assert "or about" in text
    assert "beyond the 63.0 min planned" in text


def test_without_noise_there_is_no_precision_and_no_recommendation(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A prior without noise_sd predicts no interval: no recommendation, the table printed."""
    data = pipe_plan()
    del data["mvs"][0]["prior"]["noise_sd"]
    (design,) = design_plan(parse_plan(data, "quiet.yaml"))
    assert design.report.precision is None
    assert all(isinstance(r, str) or r.precision is None for r in design.alternatives.values())
    assert design.recommended is None
    path = tmp_path / "quiet.yaml"
    path.write_text(yaml.safe_dump(data))
    assert main(["design", str(path)]) == 0
    out = capsys.readouterr().out
    assert "prbs    *" in out
    assert "no recommendation" in out
    assert "gain ±% end" not in out


def test_the_target_is_the_plans_stop_when() -> None:
    data = pipe_plan()
    data["stop_when"] = {"gain_ci95_rel": 0.002, "dynamics_ci95_rel": 0.1}
    (design,) = design_plan(parse_plan(data, "strict.yaml"))
    p = design.report.precision
    assert p is not None
    assert (p.gain_target, p.dynamics_target) == (0.002, 0.1)
    assert "gain ±0.2 % and response ±10 %" in design.recommendation


def test_counting_the_return_the_target_comes_when_the_record_left_would_meet_it() -> None:
    """The rig's PRBS asked for gain ±2 %: on the schedule alone the bound meets it
    after some minutes; counting a return and the 202 s settle after it, it is met
    sooner, at the first length whose own bound is within twice the target and whose
    record, returned and settled, is within it — and not one length earlier."""
    sch = pipe_prbs()
    target = (0.02, 0.25)
    settle = PIPE.deadtime_s + 4.0 * PIPE.lag_s
    alone = precision(sch, 3.0, SCAN_S, PIPE, 0.05, target)
    counted = precision(sch, 3.0, SCAN_S, PIPE, 0.05, target, after_s=settle)
    assert alone.time_to_target_s is not None
    assert counted.time_to_target_s is not None
    assert counted.time_to_target_s < alone.time_to_target_s
    u = sch.sample(SCAN_S) - 50.0
    times, bounds = bounds_over_time(PIPE, u, SCAN_S, 0.05)

    def left(i: int) -> float:
        k = round(times[i] / SCAN_S)
        b = cramer_rao(
            PIPE, np.concatenate((u[:k], np.zeros(round(settle / SCAN_S)))), SCAN_S, 0.05
        )
        return 1.96 * b.gain / PIPE.gain

    at = int(np.searchsorted(times, counted.time_to_target_s))
    assert times[at] == counted.time_to_target_s
    assert left(at) <= 0.02
    assert 1.96 * bounds[at].gain / PIPE.gain <= 2 * 0.02
    before = at - 1
    assert left(before) > 0.02 or 1.96 * bounds[before].gain / PIPE.gain > 2 * 0.02
    # the figures at the schedule's end are the schedule's own
    assert counted.gain_ci95_rel == alone.gain_ci95_rel


def test_a_plan_counting_its_return_designs_for_the_record_it_leaves() -> None:
    """stop_when with count_return (the default) against false: the same schedule,
    the time to the target and the predicted end sooner."""
    data = pipe_plan()
    data["stop_when"] = {"gain_ci95_rel": 0.02}
    (counted,) = design_plan(parse_plan(data, "counted.yaml"))
    data["stop_when"] = {"gain_ci95_rel": 0.02, "count_return": False}
    (alone,) = design_plan(parse_plan(data, "alone.yaml"))
    assert counted.schedule == alone.schedule
    a, b = counted.report.precision, alone.report.precision
    assert a is not None
    assert b is not None
    assert a.time_to_target_s is not None
    assert b.time_to_target_s is not None
    assert a.time_to_target_s < b.time_to_target_s


def test_a_target_reached_before_one_settling_time_is_said_to_need_the_return() -> None:
    """Gain ±10 % on the rig: counting the return, reached in 1.6 min, less than one
    settling time (3.4 min); the recommendation says the return and its settle complete
    it, not that one settling time was played."""
    data = pipe_plan()
    data["stop_when"] = {"gain_ci95_rel": 0.10}
    (design,) = design_plan(parse_plan(data, "counted.yaml"))
    p = design.report.precision
    assert p is not None
    assert p.time_to_target_s is not None
    assert p.time_to_target_s < p.settling_time_s
    assert "then the return and its settle" in design.recommendation
    assert "one settling time," not in design.recommendation
