"""Output-error identification: exact recovery, MISO, closed loop, figures and warnings."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from agent import errors
from agent.identify import FitOptions, FitWarning, IdentificationError, ProcessModel, fit

from .signals import closed_loop_pi, prbs, steps

TS = 6.0
N = 800
EXACT = 1e-6


def assert_recovered(got: ProcessModel, true: ProcessModel, tol: float = EXACT) -> None:
    assert got.type == true.type
    for name in ("gain", "deadtime_s", "lag_s", "lag2_s", "lead_s"):
        want = getattr(true, name)
        have = getattr(got, name)
        assert abs(have - want) <= tol * max(abs(want), 1.0), f"{name}: {have} vs {want}"


@pytest.mark.parametrize(
    "true",
    [
        ProcessModel("fopdt", 2.0, 267.0, 186.0),
        ProcessModel("fopdt", -0.7, 15.5, 40.0),
        ProcessModel("fopdt", 3.0, 0.0, 25.0),
        ProcessModel("integrating", -0.008, 8.5, 20.0),
        ProcessModel("integrating", 0.004, 125.0, 60.0),
        ProcessModel("sopdt", 1.5, 40.0, 90.0, 20.0, -30.0),
        ProcessModel("sopdt", 0.8, 33.0, 60.0, 15.0, 120.0),
    ],
    ids=lambda m: f"{m.type}-{m.gain}-{m.deadtime_s}",
)
def test_noise_free_recovery_of_each_structure(true: ProcessModel) -> None:
    """Every structure, fractional deadtimes included, is recovered to 1e-6."""
    u = 50.0 + prbs(N, 6, 5.0)
    y = 350.0 + true.simulate(u - 50.0, TS)
    result = fit(y, {"TIC-101.OP": u}, TS, model=true.type)
    assert_recovered(result.paths[0].model, true)
    assert result.bias == pytest.approx(350.0, abs=1e-6)
    assert result.metrics.fit_percent > 99.999


def test_record_that_does_not_start_at_steady_state() -> None:
    """A record starting while the PV still settles from an earlier move fits exactly."""
    true = ProcessModel("fopdt", 1.2, 40.3, 75.0)
    # An earlier move at sample 100; the record starts at 130 (after one deadtime,
    # so no earlier move is still in flight) with the PV still far from steady.
    u_full = np.concatenate([np.zeros(100), np.full(30, 4.0), 4.0 + prbs(N, 8, 3.0)])
    y_full = true.simulate(u_full, TS)
    u, y = u_full[130:], 20.0 + y_full[130:]
    assert abs(y[1] - y[0]) > 0.01  # not at steady state
    result = fit(y, {"mv": u}, TS, model="fopdt")
    assert_recovered(result.paths[0].model, true)


def test_integrating_with_an_unbalanced_start_estimates_the_ramp() -> None:
    """A level already ramping when the test starts (MV off the balance point) still fits."""
    true = ProcessModel("integrating", 0.01, 12.0, 15.0)
    u = 40.0 + prbs(600, 10, 2.0)
    # Balance point 41 %: at 40 % the level has been falling steadily since long before.
    t = TS * np.arange(600)
    y = 50.0 + 0.01 * (40.0 - 41.0) * t + true.simulate(u - 40.0, TS)
    result = fit(y, {"LIC-201.OP": u}, TS, model="integrating")
    assert_recovered(result.paths[0].model, true)


def test_closed_loop_data_recover_pv_against_op() -> None:
    """A PI loop with SP steps: PV against OP gives the process, not the closed loop."""
    true = ProcessModel("fopdt", 2.0, 30.0, 90.0)
    sp = np.zeros(900)
    for k, v in ((50, 5.0), (300, -3.0), (550, 4.0), (750, 0.0)):
        sp[k:] = v
    pv, op = closed_loop_pi(true, sp, TS, kc=0.6, ti_s=90.0)
    result = fit(350.0 + pv, {"TIC-101.OP": 50.0 + op}, TS, model="fopdt")
    assert_recovered(result.paths[0].model, true)
    vs_sp = fit(350.0 + pv, {"TIC-101.SP": 350.0 + sp}, TS, model="fopdt")
    assert abs(vs_sp.paths[0].model.gain - 2.0) > 0.5  # the closed loop's gain is ~1
    assert any(w.code == "mv-is-sp" for w in vs_sp.paths[0].warnings)


def test_miso_two_mvs_moved_by_independent_signals() -> None:
    """Two paths fitted jointly, each its own structure, recovered exactly."""
    a = ProcessModel("fopdt", 2.0, 60.0, 120.0)
    b = ProcessModel("fopdt", -0.5, 130.5, 200.0)
    u1 = prbs(1500, 7, 4.0, nbits=7)
    rng = np.random.default_rng(3)
    u2 = np.repeat(np.sign(rng.standard_normal(1500 // 9 + 1)), 9)[:1500] * 10.0
    y = 100.0 + a.simulate(u1, TS) + b.simulate(u2 - u2[0], TS)
    result = fit(y, {"FIC-101.SP": 50.0 + u1, "FI-102.PV": 120.0 + u2}, TS, model="fopdt")
    assert_recovered(result.paths[0].model, a, tol=1e-5)
    assert_recovered(result.paths[1].model, b, tol=1e-5)
    assert not any(w.code == "correlated-mvs" for w in result.warnings)


def test_miso_mixed_structures() -> None:
    """One FOPDT and one integrating path into the same PV."""
    a = ProcessModel("fopdt", 1.0, 20.0, 50.0)
    b = ProcessModel("integrating", 0.002, 30.0, 25.0)
    u1 = prbs(1200, 6, 4.0)
    rng = np.random.default_rng(5)
    u2 = np.repeat(np.sign(rng.standard_normal(1200 // 15 + 1)), 15)[:1200] * 3.0
    y = 10.0 + a.simulate(u1, TS) + b.simulate(u2 - u2[0], TS)
    result = fit(y, {"a": u1, "b": u2}, TS, model=["fopdt", "integrating"])
    assert_recovered(result.paths[0].model, a, tol=1e-5)
    assert_recovered(result.paths[1].model, b, tol=1e-5)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    gain=st.floats(0.1, 5.0) | st.floats(-5.0, -0.1),
    theta=st.floats(0.0, 200.0),
    tau=st.floats(10.0, 300.0),
    ts=st.sampled_from([1.0, 2.0, 5.0]),
)
def test_property_random_fopdt_recovered(gain: float, theta: float, tau: float, ts: float) -> None:
    """Any FOPDT in a plausible range is recovered from noise-free PRBS data."""
    true = ProcessModel("fopdt", gain, theta, tau)
    hold = max(2, math.ceil(tau / ts / 3))
    n = min(4000, max(600, math.ceil(6 * (theta + 5 * tau) / ts)))
    u = prbs(n, hold, 2.0, nbits=6)
    y = true.simulate(u, ts)
    result = fit(y, {"mv": u}, ts, model="fopdt")
    assert_recovered(result.paths[0].model, true, tol=1e-5)


def test_auto_chooses_each_structure_and_says_why() -> None:
    """AIC picks FOPDT, integrating and inverse response where each is the truth."""
    u = 50.0 + prbs(N, 8, 5.0)
    cases = {
        "fopdt": (ProcessModel("fopdt", 2.0, 60.0, 90.0), "self-regulating"),
        "integrating": (ProcessModel("integrating", 0.004, 30.0, 20.0), "ramping"),
        "sopdt": (ProcessModel("sopdt", 1.5, 40.0, 90.0, 20.0, -40.0), "inverse response"),
    }
    rng = np.random.default_rng(11)
    for kind, (true, word) in cases.items():
        y = 100.0 + true.simulate(u - 50.0, TS) + rng.normal(0.0, 0.05, N)
        result = fit(y, {"mv": u}, TS, model="auto")
        assert result.choice is not None
        assert result.choice.chosen == kind, result.choice.reason
        assert word in result.choice.reason
        assert set(result.choice.aic) == {"fopdt", "integrating", "sopdt"}


def test_king_deadtime_ambiguity_is_flagged() -> None:
    """Regular 30 min steps: +1 at 3 min and -1 at 33 min fit almost equally (King Fig. 2.12).

    The record is cut from a test already stepping (an hour of burn-in left out), so
    its start cannot tell the two apart, as on King's trend.
    """
    ts = 60.0
    u_full = np.where((np.arange(900) // 30) % 2 == 0, 1.0, -1.0)
    true = ProcessModel("fopdt", 1.0, 180.0, 300.0)
    rng = np.random.default_rng(7)
    y_full = true.simulate(u_full - u_full[0], ts) + rng.normal(0.0, 0.1, 900)
    u, y = u_full[300:], y_full[300:]
    opts = FitOptions(theta_max_s=3000.0, burn_in_s=3600.0)
    result = fit(y, {"mv": u}, ts, model="fopdt", options=opts)
    path = result.paths[0]
    best, alt = path.model, path.alternative
    assert any(w.code == "deadtime-ambiguity" for w in path.warnings)
    assert alt is not None
    pair = sorted([(best.gain, best.deadtime_s), (alt.gain, alt.deadtime_s)], key=lambda p: p[1])
    assert pair[0][0] == pytest.approx(1.0, rel=0.05)
    assert pair[0][1] == pytest.approx(180.0, abs=30.0)
    assert pair[1][0] == pytest.approx(-1.0, rel=0.05)
    assert pair[1][1] == pytest.approx(33 * 60.0, abs=60.0)
    assert path.grade in "CD"


def test_a_record_with_its_first_move_resolves_the_ambiguity() -> None:
    """The same regular steps recorded from the first move: the start picks the truth."""
    ts = 60.0
    u = np.where((np.arange(600) // 30) % 2 == 0, 1.0, -1.0)
    true = ProcessModel("fopdt", 1.0, 180.0, 300.0)
    y = true.simulate(u - u[0], ts) + np.random.default_rng(7).normal(0.0, 0.1, 600)
    result = fit(y, {"mv": u}, ts, model="fopdt", options=FitOptions(theta_max_s=3000.0))
    path = result.paths[0]
    assert path.model.gain == pytest.approx(1.0, rel=0.05)
    assert path.model.deadtime_s == pytest.approx(180.0, abs=30.0)
    assert not any(w.code == "deadtime-ambiguity" for w in path.warnings)


def test_irregular_steps_have_no_ambiguity() -> None:
    """A PRBS on the same process gives no competing deadtime."""
    true = ProcessModel("fopdt", 1.0, 180.0, 300.0)
    u = prbs(600, 4, 1.0)
    rng = np.random.default_rng(7)
    y = true.simulate(u, 60.0) + rng.normal(0.0, 0.1, 600)
    result = fit(y, {"mv": u}, 60.0, model="fopdt", options=FitOptions(theta_max_s=3000.0))
    assert not any(w.code == "deadtime-ambiguity" for w in result.paths[0].warnings)


def test_intervals_cover_the_truth_at_the_stated_rate() -> None:
    """Over 40 noisy PRBS tests the 95 % gain and deadtime intervals hold the truth ≥ 85 %."""
    true = ProcessModel("fopdt", 2.0, 60.0, 90.0)
    u = prbs(500, 5, 1.0)
    clean = true.simulate(u, TS)
    sd = float(np.std(clean)) / 10.0  # SNR 10
    hits = {"gain": 0, "deadtime_s": 0, "lag_s": 0}
    runs = 40
    for seed in range(runs):
        y = clean + np.random.default_rng(seed).normal(0.0, sd, len(u))
        path = fit(y, {"mv": u}, TS, model="fopdt").paths[0]
        for name in hits:
            lo, hi = path.ci95[name]
            hits[name] += lo <= getattr(true, name) <= hi
    for name, count in hits.items():
        assert count / runs >= 0.85, f"{name}: {count}/{runs}"


def test_noisy_fit_reports_figures_and_a_grade() -> None:
    """Standard errors, intervals, correlation, metrics, validation and an A/B grade."""
    true = ProcessModel("fopdt", 2.0, 60.0, 90.0)
    u = prbs(1200, 5, 2.0)
    y = true.simulate(u, TS) + np.random.default_rng(1).normal(0.0, 0.1, 1200)
    result = fit(y, {"mv": u}, TS, model="fopdt", ranges={"mv": (0, 100), "pv": (0, 200)})
    path = result.paths[0]
    assert set(path.ci95) == {"gain", "deadtime_s", "lag_s"}
    assert path.ci95["gain"][0] < 2.0 < path.ci95["gain"][1]
    assert path.deadtime_profile_ci95 is not None
    lo, hi = path.deadtime_profile_ci95
    assert lo < path.model.deadtime_s < hi
    assert path.grade in "AB"
    assert path.gain_fraction == pytest.approx(path.model.gain * 100 / 200)
    m = result.metrics
    assert m.r2 > 0.99
    assert m.validation_fit_percent is not None
    assert m.validation_fit_percent > 90.0
    assert m.noise_sd == pytest.approx(0.1, rel=0.1)
    assert m.residual_white_p > 0.001
    corr = np.array(result.correlation)
    assert corr.shape == (len(result.parameter_names),) * 2
    np.testing.assert_allclose(np.diag(corr), 1.0, atol=1e-9)
    out = json.loads(json.dumps(result.to_dict()))
    entry = out["models"][0]
    for key in ("pv", "mv", "type", "gain", "deadtime_s", "lag_s", "ci95", "grade", "warnings"):
        assert key in entry


def test_warnings_name_their_causes() -> None:
    """Too short a record, moves lost in the noise and MVs moved together are each named."""
    true = ProcessModel("fopdt", 1.0, 60.0, 300.0)
    u = steps(120, 20, 1.0)
    rng = np.random.default_rng(2)
    short = fit(true.simulate(u, TS) + rng.normal(0, 0.01, 120), {"mv": u}, TS, model="fopdt")
    assert any(w.code == "short-data" for w in short.paths[0].warnings)
    u = prbs(800, 10, 0.2)
    small = fit(true.simulate(u, TS) + rng.normal(0, 0.2, 800), {"mv": u}, TS, model="fopdt")
    assert any(w.code == "small-moves" for w in small.paths[0].warnings)
    assert small.paths[0].grade in "CD"
    u1 = prbs(800, 10, 1.0)
    u2 = 0.9 * u1 + 0.1 * prbs(800, 7, 1.0)
    y = true.simulate(u1, TS) + true.simulate(u2, TS) + rng.normal(0, 0.01, 800)
    together = fit(y, {"a": u1, "b": u2}, TS, model="fopdt")
    assert any(w.code == "correlated-mvs" for w in together.warnings)
    # Each is an object: the code, the sentence, and the numbers the sentence quotes.
    (data,) = [w for w in short.paths[0].warnings if w.code == "short-data"]
    assert data.numbers["response_s"] < data.numbers["needed_s"]
    assert str(data) == f"short-data: {data.message}"
    entry = short.to_dict()["models"][0]["warnings"][0]
    assert set(entry) == {"code", "message", "numbers"}
    assert FitWarning("x", "y", {"open": math.inf}).to_dict()["numbers"] == {"open": None}


@pytest.mark.parametrize(
    ("y", "inputs", "match"),
    [
        (np.zeros(10), {"mv": np.arange(10.0)}, "too few"),
        (np.zeros(50), {"mv": np.ones(50)}, "never moves"),
        (np.zeros(50), {"mv": np.arange(40.0)}, "same length"),
        (np.full(50, np.nan), {"mv": np.arange(50.0)}, "NaN"),
        (np.zeros(50), {}, "at least one MV"),
        (np.r_[np.zeros(49), 1e202], {"mv": np.arange(50.0)}, "PV.*sample 49.*1e\\+202"),
        (np.zeros(50), {"mv": np.r_[np.arange(49.0), -1e160]}, "'mv'.*sample 49"),
    ],
)
def test_bad_records_are_refused_clearly(
    y: np.ndarray, inputs: dict[str, np.ndarray], match: str
) -> None:
    """Unusable records raise IdentificationError saying what is wrong."""
    with pytest.raises(IdentificationError, match=match):
        fit(y, inputs, TS)


def test_identification_error_is_in_the_error_tree() -> None:
    """IdentificationError is the one in agent.errors, a StepAgentError and still a ValueError."""
    assert IdentificationError is errors.IdentificationError
    assert issubclass(IdentificationError, errors.StepAgentError)
    assert issubclass(IdentificationError, ValueError)
    assert "IdentificationError" in (errors.__doc__ or "")


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    gain=st.floats(0.001, 0.05) | st.floats(-0.05, -0.001),
    theta=st.floats(0.0, 120.0),
    tau=st.floats(5.0, 120.0),
)
def test_property_random_integrating_recovered(gain: float, theta: float, tau: float) -> None:
    """Any integrating process with a lag, in a plausible range, is recovered exactly."""
    true = ProcessModel("integrating", gain, theta, tau)
    u = prbs(1000, max(2, math.ceil(tau / TS)), 2.0, nbits=6)
    y = true.simulate(u, TS)
    result = fit(y, {"mv": u}, TS, model="integrating")
    assert_recovered(result.paths[0].model, true, tol=1e-5)


def test_the_step_response_band_holds_the_truth_and_is_seeded() -> None:
    """A 95 % band from the parameters' covariance: the true FOPDT's step response lies
    inside it at the end (the steady-state gain) and most of the way; the same seed
    draws the same band."""
    from agent.identify.band import step_band

    rng = np.random.default_rng(3)
    u = np.repeat(rng.choice([-1.0, 1.0], 80), 15)
    true = ProcessModel("fopdt", 2.0, 30.0, 60.0)
    y = true.simulate(u, 3.0) + 0.05 * rng.standard_normal(u.size)
    result = fit(y, {"OP": u}, 3.0, model="fopdt")
    band = step_band(result.paths[0], 3.0)
    truth = np.asarray(true.step_response(3.0, band.time_s[-1]).coefficients[: band.time_s.size])
    inside = (band.low - 1e-9 <= truth) & (truth <= band.high + 1e-9)
    assert inside[-1]
    assert inside.mean() > 0.9
    assert np.all(band.low <= band.nominal + 1e-12)
    assert np.all(band.nominal <= band.high + 1e-12)
    again = step_band(result.paths[0], 3.0)
    assert np.array_equal(band.low, again.low)


def test_a_higher_order_choice_keeps_its_fopdt_beside_it_and_says_what_it_does() -> None:
    """An overshooting process (lead 150 s over a 60 s lag, as an O2 trim taking back part
    of the fuel's effect): BIC picks second order, the FOPDT candidate is kept beside it
    in models.json, and the response is said in words (overshoot, then the gain)."""
    from agent.identify.report import describe_response, summary

    rng = np.random.default_rng(5)
    u = np.repeat(rng.choice([-1.0, 1.0], 50), 16)
    true = ProcessModel("sopdt", 1.6, 30.0, 60.0, 5.0, 150.0)
    y = true.simulate(u, 3.0) + 0.02 * rng.standard_normal(u.size)
    result = fit(y, {"TIC-101.OP": u}, 3.0, pv="TIC-101.PV")
    assert result.choice is not None
    assert result.choice.chosen == "sopdt"
    doc = result.to_dict()["models"][0]["structure"]
    assert set(doc["candidates"]) == {"fopdt", "integrating", "sopdt"}
    assert set(doc["candidates"]["fopdt"]) == {"gain", "deadtime_s", "lag_s"}
    words = describe_response(result.paths[0].model, "TIC-101.PV", "TIC-101.OP")
    assert "overshoots to" in words
    assert f"then settles at {result.paths[0].model.gain:.3g} per unit" in words
    assert "response  TIC-101.PV after a deadtime" in summary(result)


def test_a_record_shorter_than_the_process_leaves_the_gain_open() -> None:
    """Six hours of SP steps on a 16 h process in closed loop: lags up to the longest
    searched fit as well, so the interval is open on the gain's side (the truth inside),
    the lag's too, grade D, and the warning says what would determine the gain. The same
    process stepped open loop and held to steady state keeps a closed interval. (Through
    the simulation, tests/run/test_slow_loop.py, the Wald interval alone excluded the
    truth: [-14.1, -1.67] for -18.7.)"""
    true = ProcessModel("fopdt", -18.7, 120.0, 57600.0)
    ts = 60.0
    sp = np.zeros(360)
    for k, v in ((20, 5.0), (65, -5.0), (110, 4.0), (170, -3.0), (230, 5.0), (300, -4.0)):
        sp[k:] = v
    noise = np.random.default_rng(7).normal(0.0, 0.5, sp.size)
    pv, op = closed_loop_pi(true, sp, ts, kc=-1.5, ti_s=3600.0, noise=noise)
    path = fit(1500.0 + pv, {"PIC.OP": 50.0 + op}, ts, model="fopdt").paths[0]
    lo, hi = path.ci95["gain"]
    assert lo == -math.inf
    assert hi >= true.gain
    assert path.ci95["lag_s"][1] == math.inf
    assert path.grade == "D"
    assert any(w.code == "gain-undetermined" for w in path.warnings)

    u = steps(600, 10, 2.0)  # one step held 100 h at a 10 min scan: the steady state seen
    y = true.simulate(u, 600.0) + np.random.default_rng(8).normal(0.0, 0.5, u.size)
    settled = fit(1500.0 + y, {"PIC.OP": 50.0 + u}, 600.0, model="fopdt").paths[0]
    lo, hi = settled.ci95["gain"]
    assert math.isfinite(lo)
    assert lo <= true.gain <= hi
    assert not any(w.code == "gain-undetermined" for w in settled.warnings)


def test_a_forced_structure_the_record_refutes_carries_the_structure_error() -> None:
    """FOPDT forced on a second-order process with a lead: the free choice fits
    decisively better, so the FOPDT's gain interval is widened to hold the better
    structure's gain, its grade is at most B, and a warning gives the numbers. FOPDT
    forced on FOPDT data is left as it was."""
    true = ProcessModel("sopdt", 2.0, 30.0, 120.0, 40.0, 90.0)
    u = prbs(1500, 8, 1.0)
    y = true.simulate(u, TS) + np.random.default_rng(11).normal(0.0, 0.02, u.size)
    path = fit(y, {"mv": u}, TS, model="fopdt").paths[0]
    (why,) = [w for w in path.warnings if w.code == "structure-error"]
    assert "sopdt fits the record decisively better" in why.message
    lo, hi = path.ci95["gain"]
    assert lo <= 2.0 <= hi  # the truth, which the FOPDT's own interval missed
    assert lo <= why.numbers["gain_better"] <= hi  # the numbers the message quotes
    assert path.grade in "BCD"

    plain = ProcessModel("fopdt", 2.0, 30.0, 120.0)
    y = plain.simulate(u, TS) + np.random.default_rng(12).normal(0.0, 0.02, u.size)
    path = fit(y, {"mv": u}, TS, model="fopdt").paths[0]
    assert not any(w.code == "structure-error" for w in path.warnings)


def test_a_fopdt_stuck_in_a_poor_minimum_is_scanned_before_a_second_order_model_wins() -> None:
    """The fired heater's two steps, recorded by a run that stopped 6.5 min after the
    second and returned the OP: from the ARX start the FOPDT candidate stops 1,700 BIC
    worse than a second order model with a slow lead-lag pair (lag 2 h, its gain
    undetermined, grade D). The FOPDT fitted in full, deadtime scan included, wins and
    holds the true process (2 degC/%, deadtime 267 s and lag 186 s, plus the fuel
    loop's few seconds)."""
    path = Path(__file__).parent / "data" / "heater_two_steps_and_return.csv"
    record = np.loadtxt(path, delimiter=",", skiprows=4)
    op, pv, ignored = record[:, 0], record[:, 1], record[:, 2].astype(bool)
    result = fit(pv, {"TIC-101.OP": op}, 6.0, ignore=ignored, pv="TIC-101.PV")
    assert result.choice is not None
    assert result.choice.chosen == "fopdt", result.choice.reason
    assert result.choice.bic["fopdt"] < result.choice.bic["sopdt"]
    path_result = result.paths[0]
    assert path_result.grade == "A"
    assert path_result.model.gain == pytest.approx(2.0, rel=0.02)
    assert path_result.model.deadtime_s == pytest.approx(272.0, abs=8.0)
    assert path_result.model.lag_s == pytest.approx(186.0, rel=0.05)


def test_a_single_step_is_fitted_as_the_fopdt_it_is_not_a_slow_second_order() -> None:
    """One step at 10 min, 4 h recorded, SNR 10: the FOPDT from the ARX start stops
    some 2,700 BIC worse than a second order with two 8 h lags and a gain of about
    -4,600, which the search chose on every noise seed tried. Scanned in full, the
    FOPDT wins and holds the truth."""
    true = ProcessModel("fopdt", 2.0, 267.0, 186.0)
    u = steps(2400, 100, 5.0)
    clean = true.simulate(u, 6.0)
    y = 350.0 + clean + np.random.default_rng(5).normal(0.0, float(np.std(clean)) / 10.0, 2400)
    result = fit(y, {"mv": 50.0 + u}, 6.0)
    assert result.choice is not None
    assert result.choice.chosen == "fopdt", result.choice.reason
    model = result.paths[0].model
    assert model.gain == pytest.approx(2.0, rel=0.01)
    assert model.deadtime_s == pytest.approx(267.0, abs=6.0)
    assert model.lag_s == pytest.approx(186.0, rel=0.03)
    assert result.paths[0].grade == "A"


def test_a_pv_that_never_moved_is_fitted_as_no_response_not_a_crash() -> None:
    """A PV exactly 0.0 throughout (an unwired input reading 0) is met exactly by every
    deadtime: the fit says so (deadtime-ambiguity, residual ratio 1) with a gain of 0,
    grade D, instead of dividing by the best fit's zero residual."""
    u = np.repeat(np.random.default_rng(1).choice([-1.0, 1.0], 25), 10)
    result = fit(np.zeros(250), {"u": u}, 6.0)
    (path,) = result.paths
    assert path.model.gain == 0.0
    assert path.grade == "D"
    ambiguity = [w for w in path.warnings if w.code == "deadtime-ambiguity"]
    assert ambiguity
    assert ambiguity[0].numbers["residual_ratio"] == 1.0
    assert any(w.code == "no-response" for w in path.warnings)


@pytest.mark.parametrize("level", [350.0, -3.2, 1e6])
def test_a_flat_pv_at_any_level_grades_d_and_says_it_did_not_respond(level: float) -> None:
    """A PV constant at ``level`` with the MV moving fits a gain of rounding error (8e-15
    at 350, with an interval as narrow, so it graded C): no response, grade D, and a
    warning that says so."""
    u = np.repeat(np.random.default_rng(1).choice([-1.0, 1.0], 25), 10)
    (path,) = fit(np.full(250, level), {"u": u}, 6.0).paths
    assert path.grade == "D", (path.model.gain, path.ci95["gain"])
    (none,) = [w for w in path.warnings if w.code == "no-response"]
    assert "did not respond to u" in none.message
    assert none.numbers["pv_scale"] == abs(level)


def test_a_small_gain_well_determined_grades_by_its_interval_not_as_no_response() -> None:
    """A gain of 0.01 around a PV of 350 with little noise is a response (0.04 peak to
    peak, 400 times the noise): graded A by its interval, no no-response warning."""
    u = prbs(1200, 5, 2.0)
    true = ProcessModel("fopdt", 0.01, 60.0, 90.0)
    y = 350.0 + true.simulate(u, TS) + np.random.default_rng(1).normal(0.0, 1e-4, 1200)
    (path,) = fit(y, {"mv": u}, TS).paths
    assert path.ci95["gain"][0] < 0.01 < path.ci95["gain"][1]
    assert path.grade == "A"
    assert not [w for w in path.warnings if w.code == "no-response"]


def test_of_two_mvs_only_the_one_the_pv_did_not_respond_to_grades_d() -> None:
    """The PV follows ``a`` exactly and not ``b`` at all: ``b``'s rounding-error gain
    grades D with the no-response warning (not ``small-moves`` against a noise that is
    rounding error too); ``a`` is untouched."""
    ua, ub = prbs(1200, 5, 2.0), np.roll(prbs(1200, 7, 1.0, nbits=8), 33)
    y = 350.0 + ProcessModel("fopdt", 2.0, 60.0, 90.0).simulate(ua, TS)
    a, b = fit(y, {"a": ua, "b": ub}, TS).paths
    assert (a.grade, [w.code for w in a.warnings]) == ("A", [])
    assert b.grade == "D"
    assert [w.code for w in b.warnings] == ["no-response"]
