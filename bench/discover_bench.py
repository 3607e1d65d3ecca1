"""``discover`` over long windows of 1 s history: time and peak memory.

Run: ``python -m bench.discover_bench [--days 1 7 30] [--tags 20]`` (prints a Markdown
table; the 30-day row takes the longest).

The historian is a stand-in client (as in :mod:`bench.history_bench`) that hands out raw
1 s readings a chunk at a time, as HistoryRead does: TIC-1.OP moved ±3 % every three
hours or so (seeded) in MAN, TIC-1.PV its FOPDT response (0.8 %/%, 22.7 s, 45 s) with
noise 0.05, and DVs that never move. :func:`agent.history.discover.discover` then reads
the window a chunk at a time, searches it and fits each pair over its episodes. Memory is
the process's peak resident size (``ru_maxrss``) after each window, in a fresh process
per window so that one window's peak is not another's.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import math
import resource
import subprocess
import sys
import tempfile
import time
import zlib
from collections.abc import AsyncIterator
from datetime import datetime, timedelta
from pathlib import Path

import numpy as np

from agent.dcs.client import CompressionInfo, Reading, TagMeta
from agent.history.discover import discover
from agent.logs import configure_logging
from agent.plan import Plan, parse_plan

START = datetime.fromisoformat("2026-01-05T00:00:00+00:00")
GAIN, DEADTIME_S, LAG_S, NOISE = 0.8, 22.7, 45.0, 0.05


def _plan(n_tags: int) -> Plan:
    """TIC-1 (PV, SP, OP, MODE) and ``n_tags - 4`` DVs, at a 1 s scan."""
    return parse_plan(
        {
            "name": "discover bench",
            "server": {"endpoint": "opc.tcp://127.0.0.1:4840", "policy": "None", "mode": "None",
                       "username": None},
            "mvs": [{"tag": "TIC-1", "write": "OP", "mode": "MAN", "low": 40.0, "high": 60.0,
                     "max_move": 10.0, "min_hold_s": 3.0,
                     "signal": {"kind": "steps", "amplitude": 2.0},
                     "prior": {"gain": GAIN, "deadtime_s": DEADTIME_S, "lag_s": LAG_S}}],
            "cvs": [{"tag": "TIC-1.PV", "low": 0.0, "high": 100.0}],
            "dvs": [f"TI-{i}.PV" for i in range(n_tags - 4)],
            "required_modes": {"TIC-1": "MAN"},
            "scan_s": 1.0,
            "max_duration_s": 3600.0,
        }
    )  # fmt: skip


class _Archive:
    """The stand-in historian: 1 s readings of each tag, a chunk per read."""

    def __init__(self, days: float) -> None:
        rng = np.random.default_rng(28)
        gaps = rng.uniform(2.0, 4.0, size=math.ceil(days * 12) + 1) * 3600.0
        self.move_t = np.round(np.cumsum(gaps))  # OP writes on the 1 s grid, as stamped
        self.move_op = 50.0 + 3.0 * np.where(np.arange(gaps.size) % 2 == 0, 1.0, -1.0)
        self.values_read = 0

    def _op(self, t: np.ndarray) -> np.ndarray:
        k = np.searchsorted(self.move_t, t, side="right")
        op: np.ndarray = np.where(k > 0, self.move_op[np.maximum(k - 1, 0)], 50.0)
        return op

    def _pv(self, t: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        pv = np.full(t.shape, 60.0)
        steps = np.diff(np.concatenate([[50.0], self.move_op]))
        for tm, du in zip(self.move_t, steps, strict=True):
            late = t - tm - DEADTIME_S
            pv += np.where(late > 0, GAIN * du * (1.0 - np.exp(-np.maximum(late, 0) / LAG_S)), 0.0)
        noisy: np.ndarray = pv + rng.normal(0.0, NOISE, t.size)
        return noisy

    async def history_chunks(
        self, tag: str, start: datetime, end: datetime, chunk_s: float
    ) -> AsyncIterator[list[Reading]]:
        rng = np.random.default_rng([zlib.crc32(tag.encode()), int(start.timestamp())])
        t = start
        while t < end:
            t1 = min(t + timedelta(seconds=chunk_s), end)
            n = max(int((t1 - t).total_seconds()), 1)
            secs = (t - START).total_seconds() + np.arange(n, dtype=float)
            if tag == "TIC-1.OP":
                values = self._op(secs)
            elif tag == "TIC-1.PV":
                values = self._pv(secs, rng)
            elif tag == "TIC-1.MODE":
                values = np.zeros(n)
            else:
                values = 50.0 + rng.normal(0.0, 0.1, n)
            stamps = [t + timedelta(seconds=k) for k in range(n)]
            self.values_read += n
            yield [Reading(float(v), "Good", True, s) for v, s in zip(values, stamps, strict=True)]
            t = t1

    async def history(self, tag: str, start: datetime, end: datetime) -> list[Reading]:
        out: list[Reading] = []
        async for chunk in self.history_chunks(tag, start, end, (end - start).total_seconds() + 1):
            out += chunk
        return out

    async def compression(self, tag: str) -> CompressionInfo:
        return CompressionInfo(False, 0.0, 0.0)

    async def meta(self, tag: str) -> TagMeta:
        return TagMeta((0.0, 100.0), "%")


async def one(days: float, n_tags: int) -> dict[str, float]:
    archive = _Archive(days)
    plan = _plan(n_tags)
    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        doc = await discover(plan, archive, START, START + timedelta(days=days), Path(out))  # type: ignore[arg-type]  # duck-typed
        wall = time.perf_counter() - t0
    pair = next(p for p in doc["pairs"] if p["mv"] == "TIC-1.OP")
    m = pair.get("model") or {}
    return {
        "days": days,
        "tags": n_tags,
        "values": archive.values_read,
        "kept": len(pair["kept"]),
        "refused": len(pair["refused"]),
        "moves": int(np.sum(archive.move_t < days * 86400.0)),
        "gain": m.get("gain", float("nan")),
        "deadtime_s": m.get("deadtime_s", float("nan")),
        "wall_s": wall,
        "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
    }


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="python -m bench.discover_bench")
    ap.add_argument("--days", type=float, nargs="*", default=[1.0, 7.0, 30.0])
    ap.add_argument("--tags", type=int, default=20)
    ap.add_argument("--one", action="store_true", help=argparse.SUPPRESS)  # a child's run
    args = ap.parse_args(argv)
    configure_logging("console", "warning")
    logging.getLogger("asyncua").setLevel(logging.ERROR)
    if args.one:
        print(json.dumps(asyncio.run(one(args.days[0], args.tags))))
        return
    print("| window | tags | values read | OP moves | episodes kept | refused | gain | "
          "deadtime | time | peak memory |")  # fmt: skip
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for days in args.days:
        child = [sys.executable, "-m", "bench.discover_bench", "--one", "--days", str(days)]
        got = subprocess.run(
            [*child, "--tags", str(args.tags)], capture_output=True, text=True, check=True
        )
        r = json.loads(got.stdout.strip().splitlines()[-1])
        print(
            f"| {r['days']:g} d | {r['tags']} | {r['values']:,} | {r['moves']} | {r['kept']} | "
            f"{r['refused']} | {r['gain']:.4f} | {r['deadtime_s']:.2f} s | {r['wall_s']:.1f} s | "
            f"{r['peak_mb']:.0f} MB |",
            flush=True,
        )


if __name__ == "__main__":
    main()
