"""Reading history onto the scan grid: rows per second and peak memory.

Run: ``python -m bench.history_bench [--days 7] [--tags 20]`` (prints Markdown tables;
about two minutes for the default week).

1. The records pipeline alone (:func:`agent.history.window.read_history` with a stand-in
   client that hands out raw readings a chunk at a time as arrays, as the client's
   ``history_chunks`` does, without OPC UA's decoding): a week of
   1 s history for 20 tags by default — rows per second, and the process's peak memory
   against the grid's own size.
2. OPC UA HistoryRead itself: one day of the pure-deadtime rig's archive (3 s scan)
   read through the simulated server with the same function — values per second.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import resource
import time
from collections.abc import AsyncIterator
from datetime import datetime, timedelta
from pathlib import Path

import numpy as np

from agent.dcs.client import CompressionInfo, DcsClient, TagMeta
from agent.history.window import read_history
from agent.logs import configure_logging
from agent.plan import Plan, parse_plan
from agent.records import Samples
from agent.records.samples import as_datetime64
from agent.sim import Plant, SimServer, free_loopback_port, load_plant_file

ROOT = Path(__file__).resolve().parents[1]
START = datetime.fromisoformat("2026-01-05T00:00:00+00:00")


def _plan(n_tags: int, scan_s: float, endpoint: str = "opc.tcp://127.0.0.1:4840") -> Plan:
    """A plan recording ``n_tags`` tags: one MV loop (PV, SP, OP, MODE) and DVs."""
    return parse_plan(
        {
            "name": "history bench",
            "server": {"endpoint": endpoint, "policy": "None", "mode": "None", "username": None},
            "mvs": [
                {
                    "tag": "TIC-1",
                    "write": "OP",
                    "mode": "MAN",
                    "low": 40.0,
                    "high": 60.0,
                    "max_move": 10.0,
                    "min_hold_s": 3 * scan_s,
                    "signal": {"kind": "steps", "amplitude": 2.0},
                }
            ],
            "cvs": [{"tag": "TIC-1.PV", "low": 0.0, "high": 100.0}],
            "dvs": [f"TI-{i}.PV" for i in range(n_tags - 4)],
            "scan_s": scan_s,
            "max_duration_s": 3600.0,
        }
    )


class _Archive:
    """A stand-in client: raw readings of every tag at the scan, a chunk per read."""

    def __init__(self, scan_s: float) -> None:
        self.scan_s = scan_s
        self.values_read = 0

    async def history_chunks(
        self, tag: str, start: datetime, end: datetime, chunk_s: float
    ) -> AsyncIterator[Samples]:
        rng = np.random.default_rng(abs(hash(tag)) % 2**32)
        t = start
        while t < end:
            t1 = min(t + timedelta(seconds=chunk_s), end)
            n = int((t1 - t).total_seconds() / self.scan_s)
            values = 50.0 + rng.standard_normal(n)
            step = np.timedelta64(round(self.scan_s * 1e6), "us")
            stamps = as_datetime64(t) + np.arange(n) * step
            self.values_read += n
            yield Samples(stamps, values, np.ones(n, dtype=bool))  # as the client's chunks
            t = t1

    async def compression(self, tag: str) -> CompressionInfo:
        return CompressionInfo(False, 0.0, 0.0)

    async def meta(self, tag: str) -> TagMeta:
        return TagMeta((0.0, 100.0), "degC")


def _peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


async def pipeline(days: float, n_tags: int) -> None:
    scan_s = 1.0
    plan = _plan(n_tags, scan_s)
    end = START + timedelta(days=days)
    archive = _Archive(scan_s)
    before = _peak_mb()
    t0 = time.perf_counter()
    records = await read_history(plan, archive, START, end)  # type: ignore[arg-type]  # duck-typed
    wall = time.perf_counter() - t0
    rows = len(records.frame)
    grid_mb = records.frame.memory_usage(deep=True).sum() / 2**20
    print("## 1. Records pipeline, raw readings onto the grid\n")
    print("| window | tags | scan | rows | values | wall time | rows/s | values/s |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    print(
        f"| {days:g} d | {n_tags} | {scan_s:g} s | {rows:,} | {archive.values_read:,} | "
        f"{wall:.1f} s | {rows / wall:,.0f} | {archive.values_read / wall:,.0f} |"
    )
    print("\n| memory | MB |\n| --- | ---: |")
    print(f"| the grid (the records the fit takes) | {grid_mb:.0f} |")
    print(f"| process peak before | {before:.0f} |")
    print(f"| process peak after | {_peak_mb():.0f} |")
    print(
        f"| all the readings at once, if they were held (≈ 200 B each) | "
        f"{archive.values_read * 200 / 2**20:,.0f} |\n"
    )


async def opcua(hours: float) -> None:
    plant = Plant(load_plant_file(ROOT / "config" / "plants" / "pure_deadtime.yaml"))
    t0 = time.perf_counter()
    start = plant.now
    plant.advance(hours * 3600.0)
    sim_wall = time.perf_counter() - t0
    server = SimServer(plant, port=free_loopback_port(), lockstep=True, allow_insecure=True)
    await server.start()
    try:
        dcs = DcsClient(server.endpoint, "urn:stepagent:sim", policy="None", mode="None")
        await dcs.connect()
        try:
            plan = _plan(4, plant.spec.scan_s, server.endpoint)
            plan = parse_plan(
                {
                    **plan.model_dump(mode="json"),
                    "mvs": [{**plan.model_dump(mode="json")["mvs"][0], "tag": "TIC-601"}],
                    "cvs": [{"tag": "TIC-601.PV", "low": 0.0, "high": 150.0}],
                    "dvs": [],
                }
            )
            t1 = time.perf_counter()
            records = await read_history(plan, dcs, start, plant.now)
            wall = time.perf_counter() - t1
        finally:
            await dcs.close()
    finally:
        await server.stop()
    tags = len(plan.recorded_tags())
    values = len(records.frame) * tags
    print("## 2. OPC UA HistoryRead through the simulated server (loopback)\n")
    print("| archive | tags | scan | values | wall time | values/s |")
    print("| --- | ---: | ---: | ---: | ---: | ---: |")
    print(
        f"| {hours:g} h | {tags} | {plant.spec.scan_s:g} s | {values:,} | {wall:.1f} s | "
        f"{values / wall:,.0f} |"
    )
    print(f"\n(simulating the {hours:g} h took {sim_wall:.1f} s.)\n")


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="python -m bench.history_bench")
    ap.add_argument("--days", type=float, default=7.0, help="window of the pipeline bench")
    ap.add_argument("--tags", type=int, default=20, help="tags of the pipeline bench")
    ap.add_argument("--hours", type=float, default=24.0, help="archive read over OPC UA")
    args = ap.parse_args(argv)
    configure_logging("console", "warning")
    logging.getLogger("asyncua").setLevel(logging.ERROR)
    asyncio.run(pipeline(args.days, args.tags))
    asyncio.run(opcua(args.hours))


if __name__ == "__main__":
    main()
