"""A run's trend read from data.csv files of growing length, as the service reads it.

Run: ``python -m bench.trend_bench`` (prints a Markdown table; a minute or two).

Each file is written as the recorder writes the heater's open-loop plan (every recorded
tag's value, status and source time, a 1 s or 6 s scan, a PRBS on the OP, a one-scan
spike on the PV near the end). For each: the file's size, the time
:func:`agent.service.trend.read_trend` takes for an 800-column trend, the points and the
JSON bytes it answers, whether the spike is in it, and the event loop's worst stall
while a :class:`~agent.service.trend.TrendReader` reads it in its thread (a task that
wakes every millisecond measures how late it wakes: STOP is answered by that loop).
"""

from __future__ import annotations

import asyncio
import json
import os
import sys
import tempfile
import time
from datetime import UTC, datetime, timedelta
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np

from agent.plan import load_plan
from agent.service.trend import TrendFiles, TrendReader, read_trend

ROOT = Path(__file__).resolve().parents[1]
PLAN = load_plan(ROOT / "config" / "plans" / "heater_tic101_open_loop.yaml")
SPIKE = 399.0
CASES = ((3600, 6.0), (21_600, 1.0), (86_400, 1.0), (172_800, 1.0))  # rows, scan s


def _write(folder: Path, rows: int, scan_s: float) -> Path:
    """A data.csv of ``rows`` scans as the recorder writes it, with plan.json beside."""
    (folder / "plan.json").write_text(json.dumps(PLAN.model_dump(mode="json")))
    tags = PLAN.recorded_tags()
    rng = np.random.default_rng(3)
    t0 = datetime(2026, 1, 5, 7, 0, tzinfo=UTC)
    header = ["time", "phase"]
    for t in tags:
        header += [t, f"{t}.status", f"{t}.source_time"]
    op = 50.0 + 4.0 * np.sign(np.sin(np.arange(rows) * scan_s / 900.0))
    values = 350.0 + 0.25 * rng.standard_normal((rows, len(tags)))
    values[:, tags.index("TIC-101.OP")] = op
    values[rows - 50, tags.index("TIC-101.PV")] = SPIKE
    path = folder / "data.csv"
    with path.open("w", encoding="utf-8") as f:
        f.write(",".join(header) + "\n")
        for k in range(rows):
            when = (t0 + timedelta(seconds=k * scan_s)).isoformat()
            cells = [when, "test"]
            for v in values[k]:
                cells += [repr(float(v)), "Good", when]
            f.write(",".join(cells) + "\n")
    return folder


def _files(folder: Path) -> TrendFiles:
    return TrendFiles(
        os.open(folder / "data.csv", os.O_RDONLY),
        None,
        os.open(folder / "plan.json", os.O_RDONLY),
        None,
    )


async def _worst_stall(folder: Path) -> tuple[float, dict[str, object]]:
    """The event loop's worst late wake (s) while a TrendReader reads the trend."""
    reader = TrendReader()
    worst = 0.0
    done = asyncio.Event()

    async def tick() -> None:
        nonlocal worst
        while not done.is_set():
            before = time.perf_counter()
            await asyncio.sleep(0.001)  # a bench measures the wall clock
            worst = max(worst, time.perf_counter() - before - 0.001)

    ticking = asyncio.ensure_future(tick())
    try:
        got = await reader.read(_files(folder), 800)
    finally:
        done.set()
        await ticking
        reader.close()
    return worst, got


def main() -> None:
    print(
        "| rows | scan | data.csv | read_trend | points | JSON | spike kept | loop's worst stall |"
    )
    print("| ---: | ---: | ---: | ---: | ---: | ---: | :---: | ---: |")
    for rows, scan_s in CASES:
        with tempfile.TemporaryDirectory() as tmp:
            folder = _write(Path(tmp), rows, scan_s)
            size = (folder / "data.csv").stat().st_size
            began = time.perf_counter()
            got = read_trend(_files(folder), 800)
            took = time.perf_counter() - began
            stall, _ = asyncio.run(_worst_stall(folder))
        pv = next(s for s in got["series"] if s["tag"] == "TIC-101.PV")
        kept = "yes" if SPIKE in pv["values"] else "NO"
        payload = len(json.dumps(got))
        print(
            f"| {rows} | {scan_s:g} s | {size / 2**20:.1f} MB | {took:.2f} s "
            f"| {len(got['t_s'])} | {payload / 1024:.0f} kB | {kept} | {stall * 1000:.1f} ms |"
        )


if __name__ == "__main__":
    main()
