"""The recorder: value, status and time per scan, flushed per row, gaps and bad marked."""

from __future__ import annotations

import errno
import io
import json
import math
from datetime import UTC, datetime, timedelta
from pathlib import Path

import numpy as np
import pytest

from agent.cli import main
from agent.dcs.client import Reading
from agent.identify import ProcessModel
from agent.run.record.inforce import MvTrace
from agent.run.record.recorder import Recorder

from ...identify.signals import prbs

T0 = datetime(2026, 1, 5, 6, 0, tzinfo=UTC)


def good(v: float, t: datetime) -> Reading:
    return Reading(v, "Good", True, t)


def test_rows_survive_a_crash_and_mark_bad_and_gaps(tmp_path: Path) -> None:
    """Without close() every row is on disk; bad values are empty with their status."""
    path = tmp_path / "run" / "data.csv"
    rec = Recorder(path, ["TIC-101.PV", "TIC-101.OP"])
    rec.record(T0, {"TIC-101.PV": good(350.0, T0), "TIC-101.OP": good(50.0, T0)})
    t1 = T0 + timedelta(seconds=6)
    rec.record(
        t1,
        {
            "TIC-101.PV": Reading(math.nan, "BadSensorFailure", False, t1),
            "TIC-101.OP": good(50.0, t1),
        },
    )
    rec.gap(T0 + timedelta(seconds=12), "connection lost")
    # No close(): as if the process died here.
    df = Recorder.read(path)
    assert len(df) == 3
    assert df["TIC-101.PV"].iloc[0] == 350.0
    assert np.isnan(df["TIC-101.PV"].iloc[1])
    assert df["TIC-101.PV.status"].iloc[1] == "BadSensorFailure"
    assert df["TIC-101.OP.status"].iloc[2] == "Gap: connection lost"
    assert df["time"].iloc[2] == T0 + timedelta(seconds=12)
    assert df["TIC-101.PV.source_time"].iloc[1] == t1.isoformat()
    assert df["TIC-101.PV.source_time"].isna().iloc[2]  # a gap has no source time
    rec.close()
    again = Recorder(path, ["TIC-101.PV", "TIC-101.OP"])  # reopened after a restart
    again.record(T0 + timedelta(seconds=18), {})
    again.close()
    assert len(Recorder.read(path)) == 4


def test_a_recorded_run_fits_with_stepagent_fit(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The data file is what `stepagent fit` reads: time column, MV and PV columns."""
    true = ProcessModel("fopdt", 2.0, 60.0, 90.0)
    u = 50.0 + prbs(800, 6, 4.0)
    y = 350.0 + true.simulate(u - 50.0, 6.0)
    path = tmp_path / "data.csv"
    rec = Recorder(path, ["TIC-101.OP", "TIC-101.PV"])
    for k in range(800):
        t = T0 + timedelta(seconds=6 * k)
        rec.record(t, {"TIC-101.OP": good(float(u[k]), t), "TIC-101.PV": good(float(y[k]), t)})
    rec.close()
    args = ["fit", str(path), "--mv", "TIC-101.OP", "--pv", "TIC-101.PV", "--time-col", "time"]
    assert main([*args, "--model", "fopdt", "--json"]) == 0
    model = json.loads(capsys.readouterr().out)["models"][0]
    assert model["gain"] == pytest.approx(2.0, rel=1e-6)
    assert model["deadtime_s"] == pytest.approx(60.0, rel=1e-6)


def test_a_written_mv_is_recorded_as_the_value_in_force_over_each_scan(tmp_path: Path) -> None:
    """A move sent a hair after its scan's read lands in that scan's row (and one sent
    after half a scan in the next); the read is kept as ``.read``; a write whose outcome
    is unknown leaves the row empty; the last row is written at close()."""
    trace = MvTrace()
    trace.set("TIC-101.OP", T0, 50.0)
    path = tmp_path / "data.csv"
    rec = Recorder(
        path,
        ["TIC-101.OP", "TIC-101.PV"],
        trace=trace,
        written=["TIC-101.OP"],
        scan_s=6.0,
        test_starts=T0 + timedelta(seconds=6),
    )
    for k, op_read in enumerate([50.0, 50.0, 54.0, 54.0]):  # what each scan's read saw
        t = T0 + timedelta(seconds=6 * k)
        rec.record(t, {"TIC-101.OP": good(op_read, t), "TIC-101.PV": good(350.0, t)})
        if k == 1:
            trace.set("TIC-101.OP", t + timedelta(milliseconds=40), 54.0)  # after the read
        if k == 2:
            trace.set("TIC-101.OP", t + timedelta(seconds=4), math.nan)  # late, unconfirmed
    assert len(Recorder.read(path)) == 3  # the last row waits for its interval
    rec.close()
    rec.close()  # twice is harmless
    df = Recorder.read(path)
    assert list(df["phase"]) == ["baseline", "test", "test", "test"]
    assert list(df["TIC-101.OP.read"]) == [50.0, 50.0, 54.0, 54.0]
    assert list(df["TIC-101.OP"][:3]) == [50.0, 54.0, 54.0]
    assert math.isnan(df["TIC-101.OP"].iloc[3])  # sent 4 s into scan 2: it belongs to scan 3
    assert list(df.columns[:6]) == [
        "time", "phase", "TIC-101.OP", "TIC-101.OP.read", "TIC-101.OP.status",
        "TIC-101.OP.source_time",
    ]  # fmt: skip


def test_a_row_holds_only_what_was_read_within_its_own_scan(tmp_path: Path) -> None:
    """A read that returned 36 s after its 6 s scan is a gap row saying so (the MV's
    value in force, known from the writes, stays); the scans that passed meanwhile are
    gap rows; a source time before the interval or after it (the DCS's clock ahead of the
    agent's) is kept beside the scan's value, never judged against the agent's clock."""
    trace = MvTrace()
    trace.set("TIC-101.OP", T0, 50.0)
    path = tmp_path / "data.csv"
    rec = Recorder(
        path, ["TIC-101.OP", "TIC-101.PV"], trace=trace, written=["TIC-101.OP"], scan_s=6.0
    )

    def at(s: float) -> datetime:
        return T0 + timedelta(seconds=s)

    def read(s: float, pv_stamp: float) -> dict[str, Reading]:
        return {"TIC-101.OP": good(50.0, at(s)), "TIC-101.PV": good(350.0 + s, at(pv_stamp))}

    rec.record(at(0), read(0, -600), read_at=at(0.05))  # PV unchanged for 10 min: kept
    rec.record(at(6), read(42, 42), read_at=at(42))  # the drip: back 36 s late
    due = rec.overdue(at(12), at(42.1), "the scan before took until 36.1 s after its time")
    assert due == at(36)  # 36 + 6 s (and its tolerance) is not over at 42.1 s
    rec.record(at(36), read(36, 36), read_at=at(36.31))  # within 6 s * 1.05
    rec.record(at(42), read(42, 48.4), read_at=at(42.01))  # a PV stamped past 48.3 s
    rec.close()
    df = Recorder.read(path)
    assert list((df["time"] - T0).dt.total_seconds()) == [0, 6, 12, 18, 24, 30, 36, 42]
    pv, status = df["TIC-101.PV"], df["TIC-101.PV.status"]
    assert pv.iloc[0] == 350.0
    assert status.iloc[0] == "Good"
    assert status.iloc[1] == (
        "Gap: not read within its scan: the read returned 36 s after the scan's time, "
        "past its 6 s interval"
    )
    assert pv.iloc[1:6].isna().all()
    assert df["TIC-101.OP.status"].iloc[1] == status.iloc[1]
    assert list(df["TIC-101.OP"]) == [50.0] * 8  # the value in force is the writes'
    assert list(status.iloc[2:6].unique()) == [
        "Gap: not read within its scan: the scan before took until 36.1 s after its time"
    ]
    assert pv.iloc[6] == 386.0
    assert status.iloc[6] == "Good"
    # A source time past the interval, the read within it: the DCS's clock runs ahead
    # of the agent's. The value is the scan's (the read says so), its stamp the evidence.
    assert pv.iloc[7] == 392.0
    assert status.iloc[7] == "Good"
    assert df["TIC-101.PV.source_time"].iloc[7] == at(48.4).isoformat()
    assert df["TIC-101.OP.read"].iloc[7] == 50.0


def test_a_change_inside_a_scan_interval_is_in_force_from_the_next_row() -> None:
    """A change sent 2 s into a 6 s interval (the way back off the scan grid): the row
    stamped before it holds the old value, in force at its time; the first row at or
    after it the new one. Before, the row nearest the change (2 s before it) held it."""
    trace = MvTrace()
    trace.set("X", T0, 1.0)
    trace.set("X", T0 + timedelta(seconds=8), 2.0)
    assert trace.over("X", T0 + timedelta(seconds=6), 6.0) == 1.0
    assert trace.over("X", T0 + timedelta(seconds=12), 6.0) == 2.0


def test_the_trace_keeps_changes_in_time_order() -> None:
    """A change noted out of order (a resolution journalled late) still sorts by time."""
    trace = MvTrace()
    trace.set("X", T0 + timedelta(seconds=10), 2.0)
    trace.set("X", T0, 1.0)
    assert math.isnan(trace.at("X", T0))  # nothing before the first change
    assert trace.at("X", T0 + timedelta(seconds=5)) == 1.0
    assert trace.at("X", T0 + timedelta(seconds=11)) == 2.0
    assert trace.over("X", T0 + timedelta(seconds=6), 6.0) == 1.0  # 10 s is not before 9 s
    assert trace.over("X", T0 + timedelta(seconds=9), 6.0) == 2.0  # a quarter scan: its move
    assert math.isnan(trace.at("Y", T0))


class _FullDisk(io.StringIO):
    """A file on a full disk: every write lands in the buffer, every flush fails."""

    def flush(self) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    def close(self) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    def fileno(self) -> int:
        raise OSError(errno.ENOSPC, "No space left on device")


def test_close_on_a_full_disk_does_not_raise(tmp_path: Path) -> None:
    """The last row cannot be written and the file cannot be flushed: close() says so and
    returns (raised from the recorder's finally it turned an abort into an internal error)."""
    trace = MvTrace()
    trace.set("TIC-101.OP", T0, 50.0)
    rec = Recorder(
        tmp_path / "data.csv", ["TIC-101.OP"], trace=trace, written=["TIC-101.OP"], scan_s=6.0
    )
    rec.record(T0, {"TIC-101.OP": good(50.0, T0)})
    rec._fh.close()
    rec._fh = _FullDisk()  # the disk fills (the file handle is the seam)
    rec.close()
