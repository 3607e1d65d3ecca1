"""Signal design: schedules stay in their envelope; PRBS, GBN, steps and doublets as theory says."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.errors import SignalDesignError
from agent.identify import ProcessModel
from agent.signals import (
    MvEnvelope,
    Schedule,
    autocorrelation,
    correlation_bound,
    doublets,
    gbn,
    prbs,
    prbs_timing,
    report,
    steps,
)

ENV = MvEnvelope(
    low=30.0, high=70.0, max_move=10.0, min_hold_s=12.0, max_duration_s=8 * 3600.0, scan_s=6.0
)


def assert_inside(s: Schedule, env: MvEnvelope) -> None:
    x = s.sample(env.scan_s)
    assert x.min() >= env.low - 1e-9
    assert x.max() <= env.high + 1e-9
    moves = np.abs(np.diff(np.concatenate([[s.base], x, [s.base]])))
    assert moves.max() <= env.max_move + 1e-9
    gaps = np.diff(np.asarray((*s.times_s, s.duration_s)))
    assert gaps.min() >= env.min_hold_s - 1e-9
    assert s.duration_s <= env.max_duration_s + 1e-9


envelopes = st.builds(
    lambda low, span, move, hold, hours: MvEnvelope(
        low=low,
        high=low + span,
        max_move=move,
        min_hold_s=hold * 6.0,
        max_duration_s=hours * 3600.0,
        scan_s=6.0,
    ),
    low=st.floats(0.0, 50.0),
    span=st.floats(5.0, 50.0),
    move=st.floats(1.0, 20.0),
    hold=st.integers(1, 20),
    hours=st.floats(1.0, 12.0),
)


@settings(max_examples=150, deadline=None)
@given(
    env=envelopes,
    frac=st.floats(0.0, 1.0),
    amp=st.floats(0.1, 15.0),
    theta=st.floats(0.0, 600.0),
    tau=st.floats(10.0, 600.0),
    kind=st.sampled_from(["prbs", "gbn", "steps"]),
    seed=st.integers(0, 1000),
)
def test_no_design_ever_leaves_the_envelope(
    env: MvEnvelope, frac: float, amp: float, theta: float, tau: float, kind: str, seed: int
) -> None:
    """Any design either fits the limits, move, hold and duration, or is refused."""
    base = env.low + frac * (env.high - env.low)
    try:
        if kind == "prbs":
            s = prbs("MV", base, amp, env, theta, tau)
        elif kind == "gbn":
            s = gbn("MV", base, amp, env, theta, tau, env.max_duration_s, seed=seed)
        else:
            s = steps("MV", base, amp, env, theta, tau, env.max_duration_s, seed=seed)
    except SignalDesignError as exc:
        refusal = str(exc)
        assert refusal.startswith("MV: ")
        return
    assert_inside(s, env)


def test_prbs_period_and_autocorrelation_follow_theory() -> None:
    """An n-bit PRBS repeats every 2^n − 1 bits; its autocorrelation is −1/N off the peak."""
    env = MvEnvelope(30.0, 70.0, 10.0, 12.0, 24 * 3600.0, 6.0)
    s = prbs("TIC-101.OP", 50.0, 5.0, env, 267.0, 186.0)
    switch, nbits = prbs_timing(267.0, 186.0, env)
    length = 2**nbits - 1
    x = s.sample(switch)  # one sample per bit
    assert len(x) == 2 * length
    np.testing.assert_array_equal(x[:length], x[length:])
    bits = (x[:length] - 50.0) / 5.0
    circ = [float(np.dot(bits, np.roll(bits, k))) / length for k in range(1, length)]
    np.testing.assert_allclose(circ, -1.0 / length, atol=1e-12)
    assert switch - env.scan_s <= 2.78 * (0.5 * 186.0) / 2.0
    assert length >= 2 * np.pi * 3 * (1.5 * 186.0 + 267.0) / switch


def test_prbs_is_shortened_to_fit_the_duration() -> None:
    """When the rule's register is too long for the time allowed, fewer bits are used,
    and the design says it cut the rule (it printed "6 bits (2^n−1 ≥ …)" as if it held)."""
    short = MvEnvelope(30.0, 70.0, 10.0, 12.0, 3 * 3600.0, 6.0)
    s = prbs("MV", 50.0, 5.0, short, 267.0, 186.0)
    assert s.duration_s <= 3 * 3600.0
    assert_inside(s, short)
    # ... and the design says so plainly, with the rule's own length.
    day = MvEnvelope(30.0, 70.0, 10.0, 12.0, 24 * 3600.0, 6.0)
    full = prbs("MV", 50.0, 5.0, day, 267.0, 186.0)
    assert "CUT" not in full.rule
    assert "CUT from the" in s.rule
    assert "the 180 min allowed" in s.rule


def test_gbn_switches_with_the_chosen_probability() -> None:
    """The mean hold of a long GBN is slot / p."""
    env = MvEnvelope(30.0, 70.0, 10.0, 12.0, 200 * 3600.0, 6.0)
    s = gbn("MV", 50.0, 5.0, env, 30.0, 60.0, 200 * 3600.0, seed=3)
    p = float(s.rule.split("probability ")[1].split(" ")[0])
    holds = np.diff(np.asarray((*s.times_s, s.duration_s)))[1:-1]
    assert holds.mean() == pytest.approx(12.0 / p, rel=0.1)


def test_steps_alternate_and_one_reaches_steady_state() -> None:
    """Directions alternate, sizes vary, and the first hold is θ + 5τ."""
    s = steps("MV", 50.0, 5.0, ENV, 267.0, 186.0, 6 * 3600.0, seed=2)
    dev = np.asarray(s.values) - 50.0
    assert np.all(np.sign(dev[:-1]) == -np.sign(dev[1:]))
    assert len(set(np.round(np.abs(dev), 6))) > 2
    holds = np.diff(np.asarray((*s.times_s, s.duration_s)))
    assert holds[0] >= 267.0 + 5 * 186.0 - 1e-9


def test_doublets_return_the_level() -> None:
    """Each doublet's area is zero, so an integrating PV comes back; the margin holds."""
    s = doublets("LIC-201.OP", 50.0, 5.0, ENV, -0.008, 8.5, 20.0, pv_margin=10.0)
    x = s.sample(ENV.scan_s) - 50.0
    assert abs(x.sum()) < 1e-9
    level = ProcessModel("integrating", -0.008, 8.5, 20.0).simulate(x, ENV.scan_s)
    assert np.max(np.abs(level)) <= 10.0 + 1e-6
    assert abs(level[-1]) < 0.05


def test_several_mvs_are_uncorrelated() -> None:
    """Shifted PRBS copies and independent GBNs stay below 2/√N on the lags that matter."""
    a = prbs("A", 50.0, 5.0, ENV, 267.0, 186.0, shift_bits=0)
    b = prbs("B", 50.0, 5.0, ENV, 267.0, 186.0, shift_bits=31)
    n = len(a.sample(ENV.scan_s))
    lag = int((267.0 + 4 * 186.0) / ENV.scan_s)
    assert correlation_bound([a, b], ENV.scan_s, lag) < 2.0 / np.sqrt(n / 22)  # per bit
    g1 = gbn("A", 50.0, 5.0, ENV, 60.0, 60.0, 8 * 3600.0, seed=1)
    g2 = gbn("B", 50.0, 5.0, ENV, 60.0, 60.0, 8 * 3600.0, seed=2)
    n = len(g1.sample(ENV.scan_s))
    assert correlation_bound([g1, g2], ENV.scan_s, 10) < 4.0 / np.sqrt(n / 8)


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda: prbs("MV", 68.0, 5.0, ENV, 60.0, 60.0), "does not fit inside the limits"),
        (lambda: prbs("MV", 50.0, 6.0, ENV, 60.0, 60.0), "exceeds the maximum move"),
        (lambda: prbs("MV", 50.0, 5.0, ENV, 60.0, 60.0, periods=1), "at least two periods"),
        (
            lambda: steps("MV", 50.0, 5.0, ENV, 3600.0, 3600.0, 4 * 3600.0),
            "steady state needs",
        ),
        (
            lambda: doublets("MV", 50.0, 5.0, ENV, -0.5, 10.0, 20.0, pv_margin=1.0),
            "past the margin",
        ),
        (lambda: MvEnvelope(70.0, 30.0, 5.0, 12.0, 3600.0, 6.0), "inverted"),
        (lambda: MvEnvelope(30.0, 70.0, 5.0, 3.0, 3600.0, 6.0), "at least the scan"),
    ],
)
def test_impossible_designs_are_refused_with_the_reason(call: object, match: str) -> None:
    """Each refusal says what does not fit."""
    with pytest.raises(SignalDesignError, match=match):
        call()  # type: ignore[operator]  # the lambdas above


def test_report_predicts_excursion_and_gain_interval() -> None:
    """With a prior: the PV excursion is K × amplitude at most; longer tests pin K better."""
    prior = ProcessModel("fopdt", 2.0, 267.0, 186.0)
    short = steps("MV", 50.0, 5.0, ENV, 267.0, 186.0, 2 * 3600.0, seed=1)
    long = steps("MV", 50.0, 5.0, ENV, 267.0, 186.0, 8 * 3600.0, seed=1)
    r_short = report("TIC-101.OP", short, 6.0, prior, 0.25)
    r_long = report("TIC-101.OP", long, 6.0, prior, 0.25)
    assert r_long.pv_excursion is not None
    assert r_long.pv_excursion <= 2.0 * 5.0 + 1e-9
    assert r_short.gain_ci95_halfwidth is not None
    assert r_long.gain_ci95_halfwidth is not None
    assert r_long.gain_ci95_halfwidth < r_short.gain_ci95_halfwidth
    assert 0.9 < autocorrelation(long.sample(6.0), 1)[1] <= 1.0
