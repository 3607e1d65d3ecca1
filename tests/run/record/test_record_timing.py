"""What data.csv says about time, against truths the recorder does not make: a row holds
only what was read within its own scan (the reads' own return times), and a complete
test's last level ends in the data when it ended on the plant (the plant file's true
gain, noise off)."""

from __future__ import annotations

import asyncio
import json
from collections.abc import Sequence
from datetime import datetime, timedelta
from pathlib import Path
from typing import Any

import pandas as pd
import pytest
import yaml

from agent.dcs.client import DcsClient, Reading
from agent.errors import PlantRejectedError
from agent.plan import Plan
from agent.run import AbortCause, RunState, WallClock, approve, execute
from agent.run.kernel.returning import _Walk
from agent.run.record.recorder import LATE_TOLERANCE, Recorder
from agent.sim import Plant, load_plant_file
from agent.sim.plantfile import parse_plant

from ..harness import ROOT, WallRig, fast_mv, fast_pure_plant, rig, wall_rig

pytestmark = [pytest.mark.asyncio, pytest.mark.integration]

PURE = ROOT / "config" / "plants" / "pure_deadtime.yaml"
SCAN_S = 0.2
SLOW_S = 1.0  # one read blocks this long: five scans
SCAN_PURE_S = 3.0  # the pure-deadtime plan's scan


def _fast_plan(r: WallRig, **run: float) -> Plan:
    """The rig's open-loop PRBS plan for the fast plant: 0.2 s scans, 16 s long, a second
    of baseline and of settle (``run`` adds to the plan's run section)."""
    mv = fast_mv(0.4)
    return r.plan(
        "pure_deadtime_open_loop.yaml",
        mvs=[mv],
        scan_s=SCAN_S,
        max_duration_s=16.0,
        checks={"window_s": 10.0},
        run={"baseline_s": 1.0, "after_s": 1.0, **run},
    )


class _Reads:
    """Every read of the recorded tags and when it returned (the wall clock), the
    ``slow``-th of them blocked for :data:`SLOW_S` first (a link that stalls, then
    delivers)."""

    def __init__(self, dcs: DcsClient, tags: Sequence[str], slow: int) -> None:
        self._read = dcs.read
        self._tags = list(tags)
        self._slow = slow
        self.returned: list[tuple[datetime, dict[str, Reading]]] = []

    async def __call__(self, tags: Sequence[str], *, marks_lost: bool = True) -> dict[str, Reading]:
        mine = list(tags) == self._tags
        if mine and len(self.returned) + 1 == self._slow:
            await asyncio.sleep(SLOW_S)
        readings = await self._read(tags, marks_lost=marks_lost)
        if mine:
            self.returned.append((WallClock().now(), readings))
        return readings


async def test_a_read_that_returns_scans_late_leaves_gap_rows_not_back_filled_ones(
    tmp_path: Path,
) -> None:
    """On the wall clock, one scan's read blocked for five scans: every row with a value
    holds a read that returned within that row's own scan interval (matched by the PV's
    source timestamp), the blocked scan's row is a gap saying how late the read came,
    and the scans that passed meanwhile are gap rows, never filled from later reads."""
    plant = fast_pure_plant(SCAN_S)
    plant.advance(30.0)
    async with asyncio.timeout(120), wall_rig(plant) as r:
        plan = _fast_plan(r)
        reads = _Reads(r.dcs, plan.recorded_tags(), slow=15)
        r.dcs.read = reads  # type: ignore[method-assign]  # the test's seam on the link
        clock = WallClock()
        approval = approve(plan, "test operator", r.keys, now=clock.now())
        out = await execute(plan, approval, r.dcs, clock, tmp_path, keys=r.keys)
    assert out.state is RunState.DONE, out.reason
    df = Recorder.read(out.run_dir.data)
    # Two reads may return the same source time (the plant had not stepped between
    # them on the wall clock): a row holds one of them, so each is a candidate.
    returned: dict[pd.Timestamp, list[datetime]] = {}
    for at, rd in reads.returned:
        if rd["TIC-601.PV"].source_time is not None:
            returned.setdefault(pd.Timestamp(rd["TIC-601.PV"].source_time), []).append(at)
    interval = timedelta(seconds=SCAN_S * (1.0 + LATE_TOLERANCE))
    valued = df[df["TIC-601.PV.status"] == "Good"]
    assert len(valued) > 0.6 * len(df)
    for _, row in valued.iterrows():
        ats = returned[pd.Timestamp(row["TIC-601.PV.source_time"])]
        assert any(row["time"] <= at < row["time"] + interval for at in ats), (row["time"], ats)
    status = df["TIC-601.PV.status"]
    late = df[status.str.contains("the read returned", regex=False)]
    # The blocked read among them (on a loaded machine another read may be late too).
    # Each says how late its read came: past its scan's interval.
    after = late["TIC-601.PV.status"].str.extract(r"the read returned ([0-9.]+) s")[0]
    assert len(late) >= 1, list(status)
    assert (after.astype(float) > SCAN_S).all(), list(status)
    passed = df[status.str.contains("the scan before took", regex=False)]
    assert len(passed) >= 3, list(status)  # 1 s of 0.2 s scans, less the one read
    assert passed.index[0] - 1 in late.index  # the scans right after a late one
    steps = df["time"].diff().dropna().dt.total_seconds()
    assert steps.round(6).eq(SCAN_S).all()  # the grid stays regular: nothing bridged


def _traced(plant: Plant) -> list[tuple[float, str, float]]:
    """The plant's own trace of its writes: ``(plant time s, name, value)`` as each lands."""
    landed: list[tuple[float, str, float]] = []
    original = plant.write

    def write(name: str, value: float) -> Any:
        landed.append((plant.t_s, name, value))
        return original(name, value)

    plant.write = write  # type: ignore[method-assign]  # the plant's trace of its writes
    return landed


def _quiet_pure_plant() -> Plant:
    """The pure-deadtime rig (gain 0.8, θ 22.7 s, τ 45 s, scan 3 s) with the PV's noise
    all but off and a DCS watchdog, settled."""
    data = yaml.safe_load(PURE.read_text())
    data["loops"][0]["pv"]["noise_sd"] = 1e-6  # not 0: the gate refuses a frozen PV
    data["watchdog"] = {"timeout_s": 60.0, "loops": ["TIC-601"]}
    plant = Plant(parse_plant(data, "quiet pure deadtime"))
    plant.advance(600.0)
    return plant


async def test_a_complete_tests_return_starts_on_the_scan_grid_so_the_gain_is_unbiased(
    tmp_path: Path,
) -> None:
    """A heartbeat every 7 s, off the 3 s scan grid: the return's first write lands at the
    test's last scan (the plant's own trace), not at the next refresh, so the noise-free
    record's FOPDT gain is the plant file's to 1e-4 (it was 0.8032 with the return at the
    heartbeat's wake, the last level cut a second short in the data)."""
    plant = _quiet_pure_plant()
    truth = next(m for m in load_plant_file(PURE).true_models if m.mv == "TIC-601.OP")
    landed = _traced(plant)
    async with asyncio.timeout(120), rig(plant) as r:
        start_s = plant.t_s
        heartbeat = {"node": "WATCHDOG.COUNT", "interval_s": 7.0}
        plan = r.plan(
            "pure_deadtime_open_loop.yaml",
            max_duration_s=1500.0,
            run={"baseline_s": 240.0, "after_s": 300.0, "heartbeat": heartbeat},
        )
        out = await r.execute(plan, tmp_path)
    assert out.state is RunState.DONE, out.reason
    schedule = json.loads((out.run_dir.path / "schedule.json").read_text())["TIC-601.OP"]
    end_s = start_s + schedule["starts_at_s"] + schedule["duration_s"]
    back = [t for t, name, v in landed if name == "TIC-601.OP" and v == 50.0]
    assert back[-1] == pytest.approx(end_s, abs=1e-6)  # the return, at the last scan
    assert (end_s - start_s) % 7.0 != 0.0  # which is not a heartbeat instant
    m = _model(out.run_dir.path)
    assert m["gain"] == pytest.approx(truth.gain, abs=1e-4)
    assert m["deadtime_s"] == pytest.approx(truth.deadtime_s, abs=0.01)


def _model(run_dir: Path) -> dict[str, Any]:
    doc = json.loads((run_dir / "models.json").read_text())
    model: dict[str, Any] = doc["models"][0]
    return model


class _SlowLink:
    """Every read of the recorded tags, from the ``first``-th on, returns ``delay_s``
    late: a link that still answers, but never within a scan."""

    def __init__(self, dcs: DcsClient, tags: Sequence[str], first: int, delay_s: float) -> None:
        self._read = dcs.read
        self._tags = list(tags)
        self._first, self._delay = first, delay_s
        self.count = 0

    async def __call__(self, tags: Sequence[str], *, marks_lost: bool = True) -> dict[str, Reading]:
        if list(tags) == self._tags:
            self.count += 1
            if self.count >= self._first:
                await asyncio.sleep(self._delay)
        return await self._read(tags, marks_lost=marks_lost)


async def test_a_link_that_answers_every_scan_too_late_ends_the_test_in_seconds(
    tmp_path: Path,
) -> None:
    """On the wall clock, every read from the 15th on returns 0.3 s late (0.2 s scans):
    no row gets a value, and after ``connection_lost_s`` (1 s) of it the test ends
    connection_lost, the MV walked back — timed in seconds, not in the reads that kept
    coming back. Before, a read answering at all reset the count and the test ran on to
    its end with no data."""
    plant = fast_pure_plant(SCAN_S)
    plant.advance(30.0)
    op0 = plant.value("TIC-601.OP")
    async with asyncio.timeout(120), wall_rig(plant) as r:
        plan = _fast_plan(r, connection_lost_s=1.0)
        r.dcs.read = _SlowLink(r.dcs, plan.recorded_tags(), 15, 0.3)  # type: ignore[method-assign]  # the test's seam on the link
        clock = WallClock()
        approval = approve(plan, "test operator", r.keys, now=clock.now())
        started = clock.now()
        out = await execute(plan, approval, r.dcs, clock, tmp_path, keys=r.keys)
        ended = clock.now()
    assert out.abort is not None, out.reason
    assert out.abort.cause is AbortCause.CONNECTION_LOST
    assert "within its scan" in out.abort.message
    assert (ended - started).total_seconds() < 12.0  # not the 16 s test run to its end
    assert plant.value("TIC-601.OP") == pytest.approx(op0)


REFUSED = 2  # the return's first steps refused (a busy DCS): it lands 10 s late


async def test_a_return_write_off_the_scan_grid_is_in_the_row_whose_interval_holds_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The walk back's first two steps refused by a busy DCS (it tries again 5 s later
    each time): the return's write lands 10 s after the test's last scan, 1 s into a 3 s
    scan interval (the plant's own trace). The row of that interval, stamped before the
    write, holds the old value (in force at its time); the first row at or after the
    write, the returned one. Before, the row nearest the write (stamped 1 s before it)
    already held the returned value. The noise-free record's FOPDT gain is the plant
    file's to 1e-4: the fit takes the mean in force over the row's interval (0.8033 with
    the write a scan early, 0.7937 with it a scan late as the rows hold it)."""
    plant = _quiet_pure_plant()
    landed = _traced(plant)
    refused = [0]
    step = _Walk._step

    async def busy(self: _Walk, mv: Any, initial: float) -> Any:
        if refused[0] < REFUSED:
            refused[0] += 1
            raise PlantRejectedError("TIC-601.OP", "BadTooManyOperations", "the test's seam")
        return await step(self, mv, initial)

    monkeypatch.setattr(_Walk, "_step", busy)
    async with asyncio.timeout(120), rig(plant) as r:
        start_s = plant.t_s
        plan = r.plan(
            "pure_deadtime_open_loop.yaml",
            max_duration_s=1500.0,
            run={"baseline_s": 240.0, "after_s": 300.0},
        )
        out = await r.execute(plan, tmp_path)
    assert out.state is RunState.DONE, out.reason
    assert refused[0] == REFUSED
    schedule = json.loads((out.run_dir.path / "schedule.json").read_text())["TIC-601.OP"]
    end_s = start_s + schedule["starts_at_s"] + schedule["duration_s"]
    back = [t for t, name, v in landed if name == "TIC-601.OP" and v == 50.0]
    assert back[-1] == pytest.approx(end_s + 5.0 * REFUSED, abs=1e-6)
    df = Recorder.read(out.run_dir.data)
    since = (df["time"] - plant.start).dt.total_seconds() - back[-1]
    before = df[(since < 0.0) & (since > -SCAN_PURE_S)]
    after = df[since >= 0.0]
    assert len(before) == 1
    assert float(since[before.index[0]]) == pytest.approx(-1.0)
    assert before["TIC-601.OP"].iloc[0] != 50.0  # the old value: the row's time is before
    assert after["TIC-601.OP"].iloc[0] == 50.0  # from the first row at or after the write
    assert (after["TIC-601.OP"] == 50.0).all()
    truth = next(m for m in load_plant_file(PURE).true_models if m.mv == "TIC-601.OP")
    m = _model(out.run_dir.path)  # the fit takes the mean in force over that interval
    assert m["gain"] == pytest.approx(truth.gain, abs=1e-4)  # 0.8033 before, 0.7937 held late
    assert m["deadtime_s"] == pytest.approx(truth.deadtime_s, abs=0.05)
