"""Episodes of routine operation (issue 28): the moves an identification can use, found
in a plant's history, and every look-alike refused with its code and why. The history is
the simulated rig's, scripted so that each stretch's truth is known."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from datetime import timedelta
from pathlib import Path
from typing import Literal

import numpy as np
import pandas as pd
import pytest
import yaml

from agent.history.discover import _pinning, feedback_checked, fit_windows, fitted_episodes
from agent.history.episodes import (
    Episode,
    EpisodeOptions,
    Move,
    PairSpec,
    _level_change,
    find_episodes,
    find_in_chunks,
    moves_of,
    noise_sd,
)
from agent.records import MAX_SEGMENTS, fit_rows
from agent.sim import Plant
from agent.sim.pid import Mode
from agent.sim.plantfile import parse_plant

ROOT = Path(__file__).resolve().parents[2]
SCAN_S = 3.0
SETTLE_S = 22.7 + 4 * 45.0  # the rig's deadtime and four lags
COLUMNS = ("TIC-601.PV", "TIC-601.OP", "TIC-601.SP", "TIC-601.MODE", "FI-1.PV")
OP_PAIR = PairSpec("TIC-601.PV", "TIC-601.OP", ("FI-1.PV",), SETTLE_S)
UNDER_CONTROL = PairSpec(
    "TIC-601.PV",
    "TIC-601.OP",
    ("FI-1.PV",),
    SETTLE_S,
    feedback_of="TIC-601.SP",
    feedback_pv="TIC-601.PV",
)
Script = dict[float, Callable[[Plant], object]]


def rig() -> Plant:
    """The pure-deadtime rig at a 3 s step, in MAN, with a measured feed (FI-1) into its PV."""
    data = yaml.safe_load((ROOT / "config" / "plants" / "pure_deadtime.yaml").read_text())
    data.update(dt_s=SCAN_S, scan_s=SCAN_S)
    data["disturbances"] = [{"name": "feed", "base": 10.0, "units": "m3/h"}]
    data["signals"][0]["paths"].append(
        {"from": "feed", "elements": [{"gain": -0.5}, {"deadtime_s": 12.0}, {"lag_s": 60.0}]}
    )
    data["indicators"] = [
        {"tag": "FI-1", "pv": {"signal": "feed", "range": [0, 20], "units": "m3/h",
                               "noise_sd": 0.02}}
    ]  # fmt: skip
    data.pop("true_models")
    return Plant(parse_plant(data, "episode rig"))


def history(plant: Plant, hours: float, script: Script) -> pd.DataFrame:
    """The rig's tags on the scan grid for ``hours``, with ``script``'s actions done at
    their times (h); NaN where a tag was bad."""
    rows: dict[str, list[float]] = {c: [] for c in COLUMNS}
    times = []
    actions = sorted(script.items())
    for k in range(round(hours * 3600 / SCAN_S)):
        t_h = k * SCAN_S / 3600
        while actions and actions[0][0] <= t_h + 1e-9:
            actions.pop(0)[1](plant)
        times.append(plant.now)
        for c in COLUMNS:
            rows[c].append(plant.value(c) if plant.is_good(c) else float("nan"))
        plant.advance(SCAN_S)
    return pd.DataFrame({"time": pd.to_datetime(times), **rows})


def op(value: float) -> Callable[[Plant], object]:
    return lambda p: p.write("TIC-601.OP", value)


def feed(step: float) -> Callable[[Plant], object]:
    return lambda p: p.inject_disturbance("feed", step)


def not_in_man(frame: pd.DataFrame) -> dict[str, np.ndarray]:
    return {"TIC-601 not in MAN": frame["TIC-601.MODE"].to_numpy() != float(Mode.MAN)}


SCRIPT: Script = {
    1.0: op(53.0),  # kept: one move
    2.0: lambda p: (p.write("TIC-601.OP", 55.0), p.inject_disturbance("feed", 2.0)),
    3.0: op(52.0),  # kept, with the feed's step 2 min later fitted beside it
    3.03: feed(-2.0),
    4.0: op(50.0),  # the PV bad 2 min after
    4.03: lambda p: p.set_bad("TIC-601.PV", True),
    4.06: lambda p: p.set_bad("TIC-601.PV", False),
    4.98: feed(1.5),  # the PV still answering the feed when the OP moves: not steady
    5.0: op(53.0),
    6.0: op(51.0),  # the loop to AUTO and back within the settle time
    6.02: lambda p: p.set_mode_as_operator("TIC-601", Mode.AUTO),
    6.05: lambda p: p.set_mode_as_operator("TIC-601", Mode.MAN),
    7.0: lambda p: p.freeze("TIC-601.PV", True),  # a stuck transmitter over a move
    7.1: op(54.0),
    7.4: lambda p: p.freeze("TIC-601.PV", False),
    8.0: op(52.0),  # kept: two moves within the settle time, one episode
    8.05: op(49.0),
    9.0: op(51.0),  # the record ends before the PV settles
}


@pytest.fixture(scope="module")
def scripted() -> pd.DataFrame:
    return history(rig(), 9.05, SCRIPT)


def _at(frame: pd.DataFrame, hours: float) -> pd.Timestamp:
    start: pd.Timestamp = pd.Timestamp(frame["time"].iloc[0])
    return start + timedelta(hours=hours)


def _near(t: pd.Timestamp, frame: pd.DataFrame, hours: float) -> bool:
    return abs((t - _at(frame, hours)).total_seconds()) <= 2 * SCAN_S


def test_each_stretch_is_kept_or_refused_with_its_code(scripted: pd.DataFrame) -> None:
    """The script's truth, stretch by stretch: which moves make an episode, and what
    refuses each of the others."""
    found = find_episodes(scripted, [OP_PAIR], SCAN_S, not_in_man(scripted))
    kept = {
        round((e.moves[0].time - _at(scripted, 0)).total_seconds() / 3600, 2): e for e in found.kept
    }
    refused = {
        round((r.first_move - _at(scripted, 0)).total_seconds() / 3600, 2): r for r in found.refused
    }
    assert sorted(kept) == [1.0, 3.0, 8.0]
    assert kept[1.0].kind == "open-loop"
    assert len(kept[1.0].moves) == 1
    assert kept[1.0].moves[0].size == pytest.approx(3.0)
    assert kept[3.0].with_inputs == ("FI-1.PV",)
    assert [m.size for m in kept[8.0].moves] == pytest.approx([-2.0, -3.0])
    codes = {t: r.code for t, r in refused.items()}
    assert codes == {
        2.0: "inseparable",
        4.0: "bad",
        5.0: "not-steady",
        6.0: "mode",
        7.1: "frozen",
        9.0: "cut-short",
    }, {t: r.why for t, r in refused.items()}
    assert "FI-1.PV moved at" in refused[2.0].why
    assert "TIC-601 not in MAN from" in refused[6.0].why
    assert "TIC-601.PV was bad at" in refused[4.0].why


def test_an_episode_spans_its_steady_time_and_its_settle_time(scripted: pd.DataFrame) -> None:
    """From the settle time before its first move to the settle time after its last."""
    found = find_episodes(scripted, [OP_PAIR], SCAN_S, not_in_man(scripted))
    e = next(e for e in found.kept if _near(e.moves[0].time, scripted, 8.0))
    assert (e.moves[0].time - e.start).total_seconds() == pytest.approx(SETTLE_S, abs=SCAN_S)
    assert (e.stop - e.moves[-1].time).total_seconds() == pytest.approx(SETTLE_S, abs=SCAN_S)


@pytest.mark.parametrize("rows", [400, 1000, 3000])
def test_the_search_in_chunks_finds_what_the_whole_frame_does(
    scripted: pd.DataFrame, rows: int
) -> None:
    """Read a chunk at a time (an episode across a chunk's edge too), the episodes and
    refusals are those of the whole frame, each once."""
    whole = find_episodes(scripted, [OP_PAIR], SCAN_S, not_in_man(scripted))
    chunks = (
        scripted.iloc[i : i + rows].reset_index(drop=True) for i in range(0, len(scripted), rows)
    )
    parts = find_in_chunks(chunks, [OP_PAIR], SCAN_S, not_in_man)
    assert parts.kept == whole.kept
    assert parts.refused == whole.refused


def test_a_noisy_input_moves_only_beyond_five_noise_sds() -> None:
    """A measured feed with noise 0.02: a step of 0.2 (10 SDs) is a move, one of 0.05
    (2.5 SDs) is not; the noise is read robustly through the steps."""
    rng = np.random.default_rng(3)
    x = 10.0 + rng.normal(0.0, 0.02, 3000)
    x[1000:] += 0.2
    x[2000:] += 0.05
    times = pd.date_range("2026-01-01", periods=3000, freq="3s", tz="UTC")
    assert noise_sd(x) == pytest.approx(0.02, rel=0.1)
    found = moves_of(x, times, EpisodeOptions())
    assert [abs((m.time - times[1000]).total_seconds()) <= 2 * SCAN_S for m in found] == [True]
    assert found[0].size_sd > 5.0


@pytest.mark.parametrize("sp_step", [True, False])
def test_a_controller_s_op_needs_an_external_cause(sp_step: bool) -> None:
    """The loop in AUTO: its OP moves by the controller. With an SP step, the stretch
    around it is a closed-loop episode naming its cause; with none (the OP's wander is
    its PV's noise fed back), the pair has nothing to identify it from, and says so."""
    plant = rig()
    plant.set_mode_as_operator("TIC-601", Mode.AUTO)
    step = {1.0: lambda p: p.write("TIC-601.SP", p.value("TIC-601.SP") + 2)}
    frame = history(plant, 4.0, step if sp_step else {})
    found = find_episodes(frame, [UNDER_CONTROL], SCAN_S)
    if sp_step:
        assert [(e.kind, e.with_inputs, e.caused_by) for e in found.kept] == [
            ("closed-loop", (), ("TIC-601.SP",))
        ]
        assert _near(found.kept[0].moves[0].time, frame, 1.0)
        assert found.unexcited == ()
    else:
        assert found.kept == ()
        [quiet] = found.unexcited
        assert "moved only by its controller" in quiet.why
        assert "TIC-601.SP or FI-1.PV" in quiet.why


def test_a_feed_step_its_controller_answers_is_a_closed_loop_episode_with_the_feed() -> None:
    """The loop in AUTO, its feed stepped: the OP's answer is a closed-loop episode caused
    by the feed, with the feed to be fitted beside it (never the SP, which is no input of
    PV against OP)."""
    plant = rig()
    plant.set_mode_as_operator("TIC-601", Mode.AUTO)
    frame = history(plant, 4.0, {1.0: feed(2.0)})
    found = find_episodes(frame, [UNDER_CONTROL], SCAN_S)
    assert [(e.kind, e.with_inputs, e.caused_by) for e in found.kept] == [
        ("closed-loop", ("FI-1.PV",), ("FI-1.PV",))
    ]


def test_an_op_that_answers_another_pv_needs_its_own_sp_step() -> None:
    """The same OP taken as one whose controller answers another PV (``AIC-9.PV``, as an
    O2 loop's damper answers the flue gas, not the heater's temperature): the feed's step
    moves such an OP only through that loop's own PV, so the stretch is refused as
    feedback, and says what the OP answers."""
    plant = rig()
    plant.set_mode_as_operator("TIC-601", Mode.AUTO)
    frame = history(plant, 4.0, {1.0: feed(2.0)})
    other = replace(UNDER_CONTROL, feedback_pv="AIC-9.PV")
    assert other.causes() == ("TIC-601.SP",)
    found = find_episodes(frame, [other], SCAN_S)
    assert found.kept == ()
    assert {r.code for r in found.refused} == {"feedback"}
    assert "(it answers AIC-9.PV, not TIC-601.PV)" in found.refused[0].why
    assert "no step of TIC-601.SP to identify it from" in found.refused[0].why


def test_an_input_never_moved_is_said_so(scripted: pd.DataFrame) -> None:
    """A pair whose input never moved in the window: unexcited, with the threshold."""
    pair = PairSpec("TIC-601.PV", "TIC-601.SP", (), SETTLE_S)
    found = find_episodes(scripted.iloc[:1000], [pair], SCAN_S)
    [quiet] = found.unexcited
    assert quiet.mv == "TIC-601.SP"
    assert "never moved by more than 5 noise SDs" in quiet.why


def test_every_refusal_says_its_stretch(scripted: pd.DataFrame) -> None:
    """Each refusal's sentence names a tag and a time, and its stretch holds its move."""
    found = find_episodes(scripted, [OP_PAIR], SCAN_S, not_in_man(scripted))
    for r in found.refused:
        assert r.start <= r.first_move <= r.stop
        assert "TIC-601" in r.why or "FI-1" in r.why
    assert all(isinstance(e, Episode) for e in found.kept)


def test_a_pair_is_fitted_over_the_episodes_its_fit_would_keep() -> None:
    """Of more episodes than one fit takes, those read again are the segments the fit
    would keep of them all (the longest, the earlier of equal ones), in time order; of
    fewer, all."""
    rng = np.random.default_rng(28)
    t0 = pd.Timestamp("2026-01-05T00:00:00Z")
    starts = np.cumsum(rng.integers(2_000, 4_000, size=MAX_SEGMENTS + 9))
    lengths = rng.choice([300, 400, 500], size=starts.size)  # rows, many equal
    kept = [
        Episode(
            "TIC-1.PV",
            "TIC-1.OP",
            t0 + pd.Timedelta(seconds=int(a)),
            t0 + pd.Timedelta(seconds=int(a + n - 1)),
            (),
            "open-loop",
        )
        for a, n in zip(starts, lengths, strict=True)
    ]
    good = np.zeros(int(starts[-1] + 600), dtype=bool)
    for a, n in zip(starts, lengths, strict=True):
        good[a : a + n] = True
    blocked = np.zeros(good.size, dtype=bool)
    want = fit_rows(good, blocked, lead_in_rows=0).segments
    got = fitted_episodes(kept)
    assert [(int((e.start - t0).total_seconds()), int((e.stop - t0).total_seconds()) + 1)
            for e in got] == list(want)  # fmt: skip
    assert len(got) == MAX_SEGMENTS
    assert fitted_episodes(kept[:5]) == kept[:5]


def test_the_fit_takes_the_episodes_no_other_input_moved_in_first() -> None:
    """More episodes than one fit takes: those where no other input moved come first,
    the longest of them, before a longer one that would bring another input's path in
    (the heater's month: the feed's path from one step took part of the OP's response);
    the others only to fill the fit."""
    clean = [_episode("TIC-101.OP", 60 * k, 60 * k + 30) for k in range(MAX_SEGMENTS + 2)]
    busy = replace(_episode("TIC-101.OP", 5000, 5050), with_inputs=("FI-102.PV",))
    got = fitted_episodes([*clean, busy])
    assert busy not in got
    assert got == clean[:MAX_SEGMENTS]  # equal lengths: the earlier ones
    some = fitted_episodes([*clean[:5], busy])
    assert some == [*clean[:5], busy]  # fewer than a fit takes: every one
    short = replace(_episode("TIC-101.OP", 6000, 6010), with_inputs=("FI-102.PV",))
    filled = fitted_episodes([*clean[: MAX_SEGMENTS - 1], short, busy])
    assert filled == [*clean[: MAX_SEGMENTS - 1], busy]  # the longer of the two to fill it


def _episode(
    mv: str,
    start_min: float,
    stop_min: float,
    kind: Literal["open-loop", "closed-loop"] = "open-loop",
) -> Episode:
    """An episode of ``mv`` from ``start_min`` to ``stop_min`` minutes past 06:00."""
    t0 = pd.Timestamp("2026-01-05T06:00:00Z")
    at = pd.Timedelta(minutes=1)
    move = Move(t0 + start_min * at, 1.0, 10.0)
    return Episode(
        "TIC-101.PV",
        mv,
        t0 + start_min * at,
        t0 + stop_min * at,
        (move,),
        kind,
    )


def test_overlapping_episodes_are_read_as_one_window() -> None:
    """An episode whose steady time began in the one before's settle time: the two read
    as one window (no row fitted twice); one apart from them stays apart."""
    windows = fit_windows([_episode("X", 30, 70), _episode("X", 0, 40), _episode("X", 80, 90)])
    t0 = pd.Timestamp("2026-01-05T06:00:00Z")
    assert [((w.start - t0).seconds // 60, (w.end - t0).seconds // 60) for w in windows] == [
        (0, 70),
        (80, 90),
    ]


def test_a_dv_is_fitted_with_the_sp_moved_episodes_of_the_op_that_answers_it() -> None:
    """The feed's episodes with the OP under feedback beside it take that OP's
    closed-loop episodes too (where its SP moved it); an OP pair takes none, nor a DV
    pair whose episodes had no such OP beside them."""
    op = replace(UNDER_CONTROL, pv="TIC-101.PV", mv="TIC-101.OP", others=("FI-102.PV",))
    dv = PairSpec("TIC-101.PV", "FI-102.PV", ("TIC-101.OP",), SETTLE_S)
    feed = replace(_episode("FI-102.PV", 100, 140), with_inputs=("TIC-101.OP",))
    still = _episode("FI-102.PV", 200, 240)
    by_sp = _episode("TIC-101.OP", 0, 40, "closed-loop")
    found = [by_sp, feed, still]
    assert _pinning(dv, [op, dv], [feed, still], found) == [by_sp]
    assert _pinning(dv, [op, dv], [still], found) == []
    assert _pinning(op, [op, dv], [by_sp], found) == []


def test_a_closed_loop_model_with_no_deadtime_is_graded_d_and_says_why() -> None:
    """An OP under feedback fitted with a deadtime under a scan (the controller's own
    answer to its PV taken for the process): graded D, saying so; with a deadtime of
    its own, or open-loop, the model is as fitted."""
    model = {"gain": -0.185, "deadtime_s": 0.0, "grade": "A", "warnings": []}
    checked = feedback_checked(model, UNDER_CONTROL, SCAN_S)
    assert checked["grade"] == "D"
    [warning] = checked["warnings"]
    assert warning["code"] == "feedback-deadtime"
    assert "controller's answer to TIC-601.PV" in warning["message"]
    assert "a step of TIC-601.SP" in warning["message"]
    assert feedback_checked({**model, "deadtime_s": 22.7}, UNDER_CONTROL, SCAN_S)["grade"] == "A"
    assert feedback_checked(model, OP_PAIR, SCAN_S) == model


def _level_change_everywhere(x: np.ndarray, w: int) -> np.ndarray:
    """The level change at every row as the search first took it: two rolling medians."""
    s = pd.Series(x)
    before = s.rolling(w, min_periods=w).median().shift(1).to_numpy()
    after = s[::-1].rolling(w, min_periods=w).median()[::-1].to_numpy()
    out: np.ndarray = after - before
    return out


@pytest.mark.parametrize("seed", range(6))
def test_the_level_change_is_taken_only_where_it_can_be_a_move(seed: int) -> None:
    """On noisy inputs with steps, ramps, bad values and still stretches, the change
    taken where the windows' extremes allow a move is, wherever it is taken, the rolling
    medians' change, and every row the rolling medians call a move is one of them."""
    rng = np.random.default_rng(seed)
    n = 5_000
    x = 50.0 + rng.normal(0.0, 0.1, n) * rng.choice([0.0, 1.0])
    for at in rng.integers(0, n, 8):
        x[at:] += rng.choice([-1.0, 1.0]) * rng.uniform(0.05, 2.0)
    x[rng.integers(0, n, 10)] = np.nan
    x[1_000:1_300] += np.linspace(0.0, 1.5, 300)
    w = EpisodeOptions().level_scans
    threshold = 5.0 * max(noise_sd(x), 1e-9)
    got = _level_change(x, w, threshold)
    want = _level_change_everywhere(x, w)
    taken = np.isfinite(got)
    np.testing.assert_array_equal(got[taken], want[taken])
    big = np.abs(np.nan_to_num(want)) > threshold
    assert big.any()
    assert (taken | ~big).all()
