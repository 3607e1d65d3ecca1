"""Model-quality monitoring's verdicts (issue 28): a window's prediction, its excitation and
one-parameter-at-a-time refit on records of known truth, the rule that turns windows into
a pair's verdict, and the fired heater's routine day with a gain drifting in it."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from agent.errors import IdentificationError
from agent.history.monitor import (
    DriftRule,
    PairState,
    PathModel,
    WindowCheck,
    check_window,
    next_state,
)
from agent.identify.models import ProcessModel

from .heater_month import approved_entries, hourly, in_mode, path_models, routine_days

TS = 2.0
MODEL = PathModel(
    "TI-1.PV", "TI-1.OP", "fopdt", 1.5, 40.0, 60.0, noise_sd=0.1,
    gain_ci95=(1.45, 1.55), deadtime_ci95=(38.0, 42.0),
)  # fmt: skip


def _window(
    true_gain: float, steps: list[tuple[int, float]], seed: int = 1, rows: int = 1800
) -> pd.DataFrame:
    """An hour of TI-1 at a 2 s scan: OP steps ``(row, size)``, the PV their response
    through the true gain (the model's dynamics) with white noise of the model's SD."""
    u = np.full(rows, 50.0)
    for row, size in steps:
        u[row:] += size
    truth = ProcessModel("fopdt", true_gain, 40.0, 60.0)
    noise = np.random.default_rng(seed).normal(0.0, 0.1, rows)
    y = 300.0 + truth.simulate(u - 50.0, TS) + noise
    times = pd.date_range("2026-01-05T00:00:00Z", periods=rows, freq="2s")
    return pd.DataFrame({"time": times, "TI-1.PV": y, "TI-1.OP": u})


def test_an_unchanged_model_holds_its_gain_within_the_windows_error() -> None:
    """Three OP steps, the truth the model: excited, the gain found within three of its
    standard errors, the deadtime within a scan, the error the noise's, nothing differs."""
    [c] = check_window(_window(1.5, [(200, 4.0), (700, -6.0), (1200, 3.0)]), [MODEL], TS)
    assert c.excited
    assert c.moves == 3
    assert c.gain is not None
    assert c.gain_se is not None
    assert c.deadtime_s is not None
    assert abs(c.gain - 1.5) < 3 * c.gain_se
    assert abs(c.deadtime_s - 40.0) < TS
    assert c.error_sd is not None
    assert 0.8 < c.error_sd < 1.2
    assert c.differs is False
    assert c.figure == ""


def test_a_gain_changed_by_a_fifth_differs_and_says_by_how_much() -> None:
    """The same steps through a gain 20 % higher: the window prefers it, says so."""
    [c] = check_window(_window(1.8, [(200, 4.0), (700, -6.0), (1200, 3.0)]), [MODEL], TS)
    assert c.excited
    assert c.differs
    assert c.gain is not None
    assert abs(c.gain / 1.8 - 1.0) < 0.02
    assert "1.2 times the model's 1.5" in c.figure
    assert c.error_sd is not None
    assert c.error_sd > 2.0


def test_a_deadtime_changed_differs_with_the_gain_holding() -> None:
    """A deadtime 20 s longer (a third of a lag), the gain the same: the deadtime differs."""
    frame = _window(1.5, [(200, 4.0), (700, -6.0), (1200, 3.0)])
    late = PathModel("TI-1.PV", "TI-1.OP", "fopdt", 1.5, 20.0, 60.0, noise_sd=0.1,
                     gain_ci95=(1.45, 1.55), deadtime_ci95=(18.0, 22.0))  # fmt: skip
    [c] = check_window(frame, [late], TS)
    assert c.differs
    assert c.deadtime_s is not None
    assert abs(c.deadtime_s - 40.0) < TS
    assert "deadtime" in c.figure
    assert "gain" not in c.figure


@pytest.mark.parametrize(
    ("steps", "why"),
    [
        ([], "did not move"),
        ([(200, 0.2)], "did not move"),  # 0.3 °C: three noise SDs, not five
        ([(1740, 6.0)], "did not move"),  # too late: less than a deadtime and two lags after
    ],
)
def test_a_window_without_a_telling_move_is_not_excited(
    steps: list[tuple[int, float]], why: str
) -> None:
    """No move, one too small for the PV's noise, one too late to be answered: not
    excited, whatever the gain is (here 30 % off), and no gain is claimed."""
    [c] = check_window(_window(1.95, steps), [MODEL], TS)
    assert not c.excited
    assert why in c.why
    assert c.differs is None
    assert c.gain is None


def test_rows_out_of_the_models_mode_are_no_data() -> None:
    """The same excited hour, but the loop out of the model's mode from before the
    steps: not excited; all of it out: no stretch to judge at all."""
    frame = _window(1.8, [(900, 4.0), (1200, -6.0)])
    mode = np.arange(len(frame)) < 800
    [c] = check_window(frame, [MODEL], TS, in_mode=mode)
    assert not c.excited
    assert c.rows < 800
    [none] = check_window(frame, [MODEL], TS, in_mode=np.zeros(len(frame), dtype=bool))
    assert not none.excited
    assert "no stretch" in none.why
    assert none.rows == 0


def test_the_warm_up_drives_the_model_but_is_not_judged() -> None:
    """The rows judged start after the warm-up: a step in them excites them, with the
    model driven from the window's start; one in the warm-up does not (its answer is
    partly there, where the PV's initial state takes it)."""
    frame = _window(1.8, [(100, 5.0), (160, 5.0)])
    [c] = check_window(frame, [MODEL], TS, warmup_rows=150)
    assert c.start == frame["time"].iloc[150]
    assert c.excited
    assert c.differs
    assert c.moves == 1
    [early] = check_window(_window(1.8, [(140, 5.0)]), [MODEL], TS, warmup_rows=150)
    assert not early.excited
    assert "in the rows judged" in early.why


def test_one_pairs_drift_is_not_read_as_anothers() -> None:
    """Two inputs moved in one window, the first's gain 20 % off: the second's judged with
    the first's gain fitted beside it, so it holds."""
    frame = _window(1.8, [(200, 4.0), (1000, -5.0)])
    dv = np.full(len(frame), 10.0)
    dv[500:] += 3.0
    dv[1300:] -= 3.0
    frame["FI-2.PV"] = dv
    frame["TI-1.PV"] += ProcessModel("fopdt", -0.8, 20.0, 90.0).simulate(dv - 10.0, TS)
    other = PathModel("TI-1.PV", "FI-2.PV", "fopdt", -0.8, 20.0, 90.0, noise_sd=0.1,
                      gain_ci95=(-0.82, -0.78), deadtime_ci95=(18.0, 22.0))  # fmt: skip
    first, second = check_window(frame, [MODEL, other], TS)
    assert first.differs
    assert second.excited
    assert second.differs is False


def test_an_entry_without_its_gain_is_one_clear_message() -> None:
    """A models.json entry lacking its gain is refused, naming it."""
    with pytest.raises(IdentificationError, match="gain"):
        PathModel.from_entry({"pv": "A", "mv": "B", "type": "fopdt", "deadtime_s": 1, "lag_s": 2})


def _check(excited: bool, differs: bool | None) -> WindowCheck:
    return WindowCheck("P", "M", None, None, 10, excited, "", 1, 9.0, 1.0, differs=differs,
                       figure="gain 2.4 preferred" if differs else "")  # fmt: skip


E, D, Q = _check(True, False), _check(True, True), _check(False, None)


@pytest.mark.parametrize(
    ("windows", "verdict"),
    [
        ([], "not excited"),
        ([Q, Q], "not excited"),
        ([E], "holds"),
        ([E, D, D], "holds"),  # two in a row differ: not yet
        ([E, D, D, D], "drifting"),
        ([E, D, Q, D, Q, D], "drifting"),  # quiet windows neither count nor break a run
        ([E, D, D, E, D], "holds"),  # an agreeing window breaks the run
        ([D, D, D, E, E], "drifting"),  # as many agreeing to leave drifting
        ([D, D, D, E, E, E], "holds"),
        ([E] + [Q] * 4, "not excited"),  # stale after stale_windows
    ],
)
def test_a_pairs_verdict_over_its_windows(windows: list[WindowCheck], verdict: str) -> None:
    """``drifting`` after three differing excited windows in a row, ``holds`` once they
    agree (three to leave ``drifting``), ``not excited`` before any and when stale."""
    rule = DriftRule(windows=3, stale_windows=4)
    state: PairState | None = None
    for w in windows:
        state = next_state(state, w, rule)
    assert (state or PairState()).verdict == verdict


@pytest.fixture(scope="module")
def drifting_day() -> pd.DataFrame:
    """A day and a quarter of the heater's routine with operators busy (two and a half
    times as often in MAN and moving), the fuel path's gain up 20 % from hour 12."""
    return routine_days(7, 1.25, drift_day=0.5, busy=2.5)


def test_the_heaters_gain_change_is_flagged_and_its_other_pairs_are_not(
    drifting_day: pd.DataFrame,
) -> None:
    """Hour by hour: TIC-101.PV/TIC-101.OP holds before its gain changes and is
    ``drifting`` within 18 h of it, preferring a gain about 1.2 times the model's;
    FI-102.PV's pair never drifts; AIC-103.OP, never moved, stays ``not excited``."""
    frame = drifting_day
    hours = hourly(frame, path_models(approved_entries()), in_mode(frame))
    change = frame["time"].iloc[0] + pd.Timedelta(hours=12)
    op = [(h.end, h.states[0]) for h in hours]
    assert any(s.verdict == "holds" for t, s in op if t < change)
    assert all(s.verdict != "drifting" for t, s in op if t < change)
    flagged = [t for t, s in op if s.verdict == "drifting"]
    assert flagged
    assert flagged[0] - change < pd.Timedelta(hours=18), flagged
    last = op[-1][1]
    assert last.verdict == "drifting"
    ratio = float(last.figure.split(" times")[0].rsplit(" ", 1)[1])
    assert 1.1 < ratio < 1.3, last.figure
    assert all(h.states[1].verdict != "drifting" for h in hours)
    assert any(h.states[1].verdict == "holds" for h in hours)
    assert all(h.states[2].verdict == "not excited" for h in hours)
    assert all(not h.checks[2].excited for h in hours)
