"""``discover`` over long windows of 1 s history: time and peak memory.

Run: ``python -m bench.discover_bench [--days 1 7 30] [--tags 20] [--opcua-hours 24]``
(prints Markdown tables; the 30-day row takes the longest).

1. **The pipeline over a stand-in historian.** A stand-in client (as in
   :mod:`bench.history_bench`) hands out raw 1 s history a chunk at a time, as the real
   client's ``history_chunks`` does: :class:`~agent.records.Samples` (times, values, good
   flags as arrays), the chunk's values made by numpy. TIC-1.OP moved ±3 % every three
   hours or so (seeded) in MAN, TIC-1.PV its FOPDT response (0.8 %/%, 22.7 s, 45 s) with
   noise 0.05, and DVs that never move. :func:`agent.history.discover.discover` then
   reads the window a chunk at a time, searches it, and fits each pair over its episodes
   (the fit reads the episodes' windows again, as it does from a server). What the
   stand-in leaves out, and the real client pays: OPC UA's encoding and decoding of each
   DataValue, the network, the one conversion of DataValues to arrays
   (:func:`agent.dcs.reading.samples_of`), the read of the value in force at the start.
   Part 2 measures those. Memory is the process's peak resident size (``ru_maxrss``)
   after each window, in a fresh process per window so that one window's peak is not
   another's; ``of which fit`` is the part of the wall time spent fitting the pairs (and
   writing their reports), the rest is reading and searching; ``CPU time`` is the
   process's (all its threads'), which a loaded machine does not stretch as it does the
   wall time. BLAS runs on one thread, as the ``stepagent`` command sets it.
2. **End to end over OPC UA Historical Access.** The pure-deadtime rig
   (``config/plants/pure_deadtime.yaml``, 3 s scan, its four tags) simulated for
   ``--opcua-hours`` with an OP move every hour, served by the simulated server
   (:class:`agent.sim.SimServer`) on loopback in this same process, and discovered
   through a real :class:`~agent.dcs.client.DcsClient`: the whole time per value read,
   and the parts of it spent in the history reads (the server's encoding, loopback, the
   client's decoding: both ends in one process) and in the client's decoding of the
   replies off the wire (:mod:`agent.dcs.historywire`); and the property reads beside
   the history (compression settings, units and range: each tag's read once in a
   discovery). Then the client's share alone (:func:`decode_cost`), which a real
   server's speed does not change: a HistoryRead reply of 50,000 doubles decoded off the
   wire into arrays, against asyncua's decoding and its DataValues made arrays.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import math
import os
import resource
import subprocess
import sys
import tempfile
import time
import zlib
from collections.abc import AsyncIterator, Callable
from datetime import datetime, timedelta
from pathlib import Path
from typing import Any

# One BLAS thread, as the ``stepagent`` command sets it before NumPy loads (a value set
# outside wins): with OpenBLAS's own threads the fit's thin products contended with the
# machine's other work, and the bench measured a slower discovery than the command's.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np
import yaml

import agent.dcs.client as client_module
import agent.dcs.history as history_module
import agent.history.discover as discovery
from agent.dcs.client import CompressionInfo, DcsClient, TagMeta
from agent.dcs.reading import samples_of
from agent.history.discover import discover
from agent.logs import configure_logging
from agent.plan import Plan, parse_plan
from agent.records import Samples
from agent.records.samples import as_datetime64
from agent.sim import Plant, SimServer, free_loopback_port, load_plant_file

ROOT = Path(__file__).resolve().parents[1]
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
        """The PV at ``t`` (in time order): each move's FOPDT response added in turn.

        A move settled before ``t[0]`` by 40 lags adds exactly its gain's share (1 − e⁻⁴⁰
        is 1.0 in float64) and one after ``t[-1]`` nothing, so only the others' are
        computed: the same values, at a cost that does not grow with the window (a
        month's 361 moves over every chunk were about 7 s of the 30-day row)."""
        steps = np.diff(np.concatenate([[50.0], self.move_op]))
        settled = self.move_t + DEADTIME_S + 40.0 * LAG_S < t[0]
        level = 60.0
        for du in steps[settled]:  # in the order the whole sum adds them
            level += GAIN * du
        pv = np.full(t.shape, level)
        active = ~settled & (self.move_t + DEADTIME_S < t[-1])
        for tm, du in zip(self.move_t[active], steps[active], strict=True):
            late = t - tm - DEADTIME_S
            pv += np.where(late > 0, GAIN * du * (1.0 - np.exp(-np.maximum(late, 0) / LAG_S)), 0.0)
        noisy: np.ndarray = pv + rng.normal(0.0, NOISE, t.size)
        return noisy

    async def history_chunks(
        self, tag: str, start: datetime, end: datetime, chunk_s: float
    ) -> AsyncIterator[Samples]:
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
            stamps = as_datetime64(t) + np.arange(n) * np.timedelta64(1_000_000, "us")
            self.values_read += n
            yield Samples(stamps, values, np.ones(n, dtype=bool))
            t = t1

    async def compression(self, tag: str) -> CompressionInfo:
        return CompressionInfo(False, 0.0, 0.0)

    async def meta(self, tag: str) -> TagMeta:
        return TagMeta((0.0, 100.0), "%")


class _Timed:
    """Wraps an async or plain function and adds up the wall time spent in it."""

    def __init__(self, fn: Callable[..., Any]) -> None:
        self.fn, self.s, self.calls, self.values = fn, 0.0, 0, 0

    async def acall(self, *args: Any, **kw: Any) -> Any:
        t0 = time.perf_counter()
        try:
            out = await self.fn(*args, **kw)
            self.values += len(out) if isinstance(out, Samples) else 0
            return out
        finally:
            self.s += time.perf_counter() - t0
            self.calls += 1

    def call(self, *args: Any, **kw: Any) -> Any:
        t0 = time.perf_counter()
        try:
            out = self.fn(*args, **kw)
            self.values += len(out)
            return out
        finally:
            self.s += time.perf_counter() - t0
            self.calls += 1


async def one(days: float, n_tags: int) -> dict[str, float]:
    archive = _Archive(days)
    plan = _plan(n_tags)
    fits = _Timed(vars(discovery)["fit_history"])
    vars(discovery)["fit_history"] = fits.acall  # timed, the same function
    with tempfile.TemporaryDirectory() as out:
        t0, c0 = time.perf_counter(), time.process_time()
        doc = await discover(plan, archive, START, START + timedelta(days=days), Path(out))  # type: ignore[arg-type]  # duck-typed
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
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
        "cpu_s": cpu,
        "fit_s": fits.s,
        "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
    }


def _rig_plan(endpoint: str) -> Plan:
    data = yaml.safe_load((ROOT / "config" / "plans" / "pure_deadtime_open_loop.yaml").read_text())
    data["server"] = {"endpoint": endpoint, "policy": "None", "mode": "None", "username": None}
    return parse_plan(data)


async def opcua(hours: float) -> dict[str, float]:
    """Discover over ``hours`` of the rig's archive served over OPC UA on loopback."""
    plant = Plant(load_plant_file(ROOT / "config" / "plants" / "pure_deadtime.yaml"))
    plant.advance(600.0)
    start = plant.now
    rng = np.random.default_rng(28)
    t0 = time.perf_counter()
    for k in range(max(int(hours), 1)):
        plant.write("TIC-601.OP", 50.0 + float(rng.uniform(2.0, 4.0)) * (1 if k % 2 else -1))
        plant.advance(min(3600.0, hours * 3600.0))
    sim_wall = time.perf_counter() - t0
    server = SimServer(plant, port=free_loopback_port(), lockstep=True, allow_insecure=True)
    await server.start()
    raw = _Timed(vars(client_module)["raw_samples"])
    wire = _Timed(vars(history_module)["decode"])
    try:
        dcs = DcsClient(server.endpoint, "urn:stepagent:sim", policy="None", mode="None")
        await dcs.connect()
        try:
            plan = _rig_plan(server.endpoint)
            props = _Timed(dcs._property)
            vars(dcs)["_property"] = props.acall  # counted: compression settings, units
            vars(client_module)["raw_samples"] = raw.acall  # timed, the same function
            vars(history_module)["decode"] = wire.call
            with tempfile.TemporaryDirectory() as out:
                t1 = time.perf_counter()
                async with asyncio.timeout(1800):
                    doc = await discover(plan, dcs, start, plant.now, Path(out))
                wall = time.perf_counter() - t1
        finally:
            await dcs.close()
    finally:
        await server.stop()
    pair = next(p for p in doc["pairs"] if p["mv"] == "TIC-601.OP")
    return {
        "hours": hours,
        "tags": len(plan.recorded_tags()),
        "values": raw.values,
        "reads": raw.calls,
        "property_reads": props.calls,
        "kept": len(pair["kept"]),
        "wall_s": wall,
        "read_s": raw.s,
        "decode_s": wire.s,
        "sim_s": sim_wall,
    }


def decode_cost(n: int = 50_000) -> dict[str, float]:
    """The client's decoding of one HistoryRead reply of ``n`` doubles (source and server
    timestamps, status good), CPU µs a value: off the wire into arrays
    (:func:`agent.dcs.historywire.decode`), and asyncua's decoding with its DataValues made
    arrays (:func:`~agent.dcs.reading.samples_of`), as before; the client's share of a
    history read that no server, however fast, takes off it."""
    from asyncua import ua
    from asyncua.common.utils import Buffer
    from asyncua.ua.ua_binary import struct_from_binary, struct_to_binary

    from agent.dcs.historywire import decode

    t0 = START
    values = [
        ua.DataValue(
            ua.Variant(50.0 + 1e-4 * i, ua.VariantType.Double),
            ua.StatusCode(0),
            SourceTimestamp=t0 + timedelta(seconds=i),
            ServerTimestamp=t0 + timedelta(seconds=i),
        )
        for i in range(n)
    ]
    response = ua.HistoryReadResponse()
    response.Results = [ua.HistoryReadResult(HistoryData=ua.HistoryData(DataValues=values))]
    body = struct_to_binary(response)
    c0 = time.process_time()
    back = struct_from_binary(ua.HistoryReadResponse, Buffer(body))
    asyncua = time.process_time() - c0
    assert len(back.Results[0].HistoryData.DataValues) == n
    c0 = time.process_time()
    samples_of(back.Results[0].HistoryData.DataValues)
    convert = time.process_time() - c0
    c0 = time.process_time()
    for _ in range(10):
        got = decode(body)
    wire = (time.process_time() - c0) / 10
    assert got is not None
    assert len(got[1][0].samples) == n
    return {
        "bytes": len(body) / n,
        "asyncua_us": 1e6 * asyncua / n,
        "convert_us": 1e6 * convert / n,
        "wire_us": 1e6 * wire / n,
    }


def _per_value_us(seconds: float, values: float) -> str:
    return f"{1e6 * seconds / values:.2f} µs" if values else "—"


def _print_opcua(r: dict[str, float]) -> None:
    rest = r["wall_s"] - r["read_s"]
    print("\n## 2. End to end over OPC UA Historical Access (simulated server, loopback)\n")
    heads = [
        "window",
        "tags",
        "values read",
        "history reads",
        "property reads",
        "episodes kept",
        "time",
        "history reads (server and client)",
        "of which the client's decoding",
        "the rest (search, fit)",
    ]
    print("| " + " | ".join(heads) + " |")
    print("| --- " + "| ---: " * 9 + "|")
    v = r["values"]
    print(
        f"| {r['hours']:g} h at 3 s | {r['tags']} | {v:,} | {r['reads']} | "
        f"{r['property_reads']} | {r['kept']} | "
        f"{r['wall_s']:.1f} s | {r['read_s']:.1f} s ({_per_value_us(r['read_s'], v)}"
        f"/value) | {r['decode_s']:.2f} s ({_per_value_us(r['decode_s'], v)}/value) | "
        f"{rest:.1f} s |"
    )
    print(f"\n(simulating the {r['hours']:g} h took {r['sim_s']:.1f} s, not counted.)")
    d = decode_cost()
    month = 30 * 86400 * 20  # 30 days of 20 tags at 1 s
    print(
        f"\nThe client's share alone, a reply of 50,000 doubles ({d['bytes']:.0f} bytes a "
        "value), CPU a value:\n\n"
        "| decoding | µs a value | 30 days of 20 tags at 1 s |\n| --- | ---: | ---: |\n"
        f"| off the wire into arrays (`agent.dcs.historywire`) | {d['wire_us']:.3f} | "
        f"{month * d['wire_us'] / 1e6:.1f} s |\n"
        f"| asyncua's, then its DataValues made arrays | {d['asyncua_us']:.1f} + "
        f"{d['convert_us']:.1f} | {month * (d['asyncua_us'] + d['convert_us']) / 6e7:.1f} min |"
    )


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="python -m bench.discover_bench")
    ap.add_argument("--days", type=float, nargs="*", default=[1.0, 7.0, 30.0])
    ap.add_argument("--tags", type=int, default=20)
    ap.add_argument(
        "--opcua-hours", type=float, default=24.0, help="window read over OPC UA (0: none)"
    )
    ap.add_argument("--one", action="store_true", help=argparse.SUPPRESS)  # a child's run
    args = ap.parse_args(argv)
    configure_logging("console", "warning")
    logging.getLogger("asyncua").setLevel(logging.ERROR)
    if args.one:
        print(json.dumps(asyncio.run(one(args.days[0], args.tags))))
        return
    if args.days:
        print("## 1. The pipeline over a stand-in historian (1 s history, arrays per chunk)\n")
        print("| window | tags | values read | OP moves | episodes kept | refused | gain | "
              "deadtime | time | of which fit | CPU time | peak memory |")  # fmt: skip
        print("| --- " + "| ---: " * 11 + "|")
    for days in args.days:
        child = [sys.executable, "-m", "bench.discover_bench", "--one", "--days", str(days)]
        got = subprocess.run(
            [*child, "--tags", str(args.tags)], capture_output=True, text=True, check=True
        )
        r = json.loads(got.stdout.strip().splitlines()[-1])
        print(
            f"| {r['days']:g} d | {r['tags']} | {r['values']:,} | {r['moves']} | {r['kept']} | "
            f"{r['refused']} | {r['gain']:.4f} | {r['deadtime_s']:.2f} s | {r['wall_s']:.1f} s | "
            f"{r['fit_s']:.1f} s | {r['cpu_s']:.1f} s | {r['peak_mb']:.0f} MB |",
            flush=True,
        )
    if args.opcua_hours > 0:
        _print_opcua(asyncio.run(opcua(args.opcua_hours)))


if __name__ == "__main__":
    main()
