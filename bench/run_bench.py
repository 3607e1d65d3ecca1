"""The run through OPC UA: recorder throughput and abort latency.

Run: ``python -m bench.run_bench`` (prints Markdown tables; takes about three minutes).

1. Recorder throughput. The simulated heater is served by a separate process
   (``stepagent sim --speed 1``), so the CPU measured is the agent's alone. The recorder
   reads N tags (the heater's tags over and over, through the tag map) every second on
   the wall clock, with status and source timestamp, and appends each row to
   ``data.csv`` (fsynced). A sample is *lost* when its scan was not read and written
   before the next scan was due. CPU share is the agent process's CPU time over wall time.
2. Abort latency. A disturbance drives a CV past its limit mid-test; the latency runs
   from the first plant instant the CV is past the limit to the MV confirmed back at its
   value before the test; each run puts the fault at another phase of the scan (in
   lockstep the fault time moves, on the wall clock the agent's start). In
   lockstep (plant time, and the wall time it took) and on the wall clock with the
   server free-running at real speed (wall time, seen from the plant's side by a
   watcher polling the plant every millisecond).
"""

from __future__ import annotations

import asyncio
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import yaml

from agent.dcs.client import DcsClient
from agent.logs import configure_logging
from agent.plan import Plan, parse_plan
from agent.run import AbortCause, ApprovalKeys, LockstepClock, WallClock, approve, execute
from agent.run.record.recorder import Recorder
from agent.sim import Mode, Plant, SimServer, free_loopback_port, load_plant_file

ROOT = Path(__file__).resolve().parents[1]
HEATER = ROOT / "config" / "plants" / "fired_heater.yaml"
PLAN = ROOT / "config" / "plans" / "heater_tic101_open_loop.yaml"

KEYS = ApprovalKeys.ephemeral()  # benches sign their own approvals


def cpu_s() -> float:
    """CPU time of this process (user + system), s."""
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


@dataclass(frozen=True)
class Throughput:
    tags: int
    scans: int
    lost: int
    read_ms_median: float
    read_ms_max: float
    cpu_share: float


async def throughput(endpoint: str, n_tags: int, seconds: float, out: Path) -> Throughput:
    """Read and record ``n_tags`` every second for ``seconds`` of wall time."""
    plant_tags = list(Plant(load_plant_file(HEATER)).tags)
    logical = {f"T{k:05d}": plant_tags[k % len(plant_tags)] for k in range(n_tags)}
    dcs = DcsClient(endpoint, "urn:stepagent:sim", policy="None", mode="None", node_ids=logical)
    clock = WallClock()
    async with dcs:
        rec = Recorder(out / f"data-{n_tags}.csv", list(logical))
        t0 = clock.now() + timedelta(seconds=1)
        lost, reads = 0, []
        c0, w0 = cpu_s(), time.perf_counter()
        n = int(seconds)
        for k in range(n):
            due = t0 + timedelta(seconds=k)
            await clock.sleep_until(due)
            r0 = time.perf_counter()
            readings = await dcs.read(rec.tags)
            rec.record(due, readings)
            reads.append((time.perf_counter() - r0) * 1000.0)
            if clock.now() > due + timedelta(seconds=1):
                lost += 1
        share = (cpu_s() - c0) / (time.perf_counter() - w0)
        rec.close()
    return Throughput(n_tags, n, lost, statistics.median(reads), max(reads), share)


def serve_subprocess(port: int, data: Path) -> subprocess.Popen[bytes]:
    env = {**os.environ, "STEPAGENT_DATA_DIR": str(data), "STEPAGENT_LOG_LEVEL": "error"}
    return subprocess.Popen(
        [sys.executable, "-m", "agent.cli", "sim", "--port", str(port), "--allow-insecure"],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
    )


def bench_plan(endpoint: str, scan_s: float) -> Plan:
    """The open-loop plan with FI-102.PV (the feed flow) as a CV that a feed step breaks."""
    data = yaml.safe_load(PLAN.read_text())
    data["server"] = {"endpoint": endpoint, "policy": "None", "mode": "None", "username": None}
    data["cvs"].append({"tag": "FI-102.PV", "low": 100.0, "high": 140.0})
    data["scan_s"] = scan_s
    return parse_plan(data, "bench")


@dataclass(frozen=True)
class Latency:
    how: str
    plant_s: float | None
    wall_s: float


async def latency_lockstep(out: Path, phase_s: float) -> Latency:
    plant = Plant(load_plant_file(HEATER))
    plant.set_mode_as_operator("TIC-101", Mode.MAN)
    plant.advance(3600.0)
    srv = SimServer(plant, port=free_loopback_port(), lockstep=True, allow_insecure=True)
    op0 = plant.value("TIC-101.OP")
    crossing: list[tuple[float, float]] = []
    back: list[tuple[float, float]] = []
    fault_at = plant.t_s + 1200.0 + phase_s

    async def advance(seconds: float) -> datetime:
        # One plant second at a time around the fault, to time the crossing exactly.
        end = plant.t_s + seconds
        while plant.t_s < end:
            step = min(1.0, end - plant.t_s) if plant.t_s >= fault_at - 1 else end - plant.t_s
            if plant.t_s < fault_at <= plant.t_s + step:
                await srv.advance(fault_at - plant.t_s)
                plant.inject_disturbance("feed_flow", 30.0)
                continue
            await srv.advance(step)
            if not crossing and plant.value("FI-102.PV") > 140.0:
                crossing.append((plant.t_s, time.perf_counter()))
        return plant.now

    async with srv:
        dcs = DcsClient(srv.endpoint, "urn:stepagent:sim", policy="None", mode="None")
        async with dcs:
            plan = bench_plan(srv.endpoint, 6.0)
            clock = LockstepClock(plant.now, advance)
            gw_write = _watch_return(plant, op0, back)
            outcome = await execute(
                plan, approve(plan, "bench", KEYS, now=clock.now()), dcs, clock, out, keys=KEYS
            )
            gw_write()
    assert outcome.abort is not None
    assert outcome.abort.cause is AbortCause.CV_LIMIT
    return Latency("lockstep, scan 6 s", back[0][0] - crossing[0][0], back[0][1] - crossing[0][1])


def _watch_return(plant: Plant, op0: float, back: list[tuple[float, float]]) -> Any:
    """Note when the plant's OP is back at op0 after having moved (checked on write)."""
    original = plant.write
    moved = [False]

    def write(name: str, value: float) -> Any:
        result = original(name, value)
        if name == "TIC-101.OP":
            if value != op0:
                moved[0] = True
            elif moved[0] and not back:
                back.append((plant.t_s, time.perf_counter()))
        return result

    plant.write = write  # type: ignore[method-assign]  # bench instrumentation only

    def restore() -> None:
        plant.write = original  # type: ignore[method-assign]  # bench instrumentation only

    return restore


async def latency_wall(out: Path, phase_s: float) -> Latency:
    plant = Plant(load_plant_file(HEATER))
    plant.set_mode_as_operator("TIC-101", Mode.MAN)
    plant.advance(3600.0)
    srv = SimServer(plant, port=free_loopback_port(), allow_insecure=True, speed=1.0)
    op0 = plant.value("TIC-101.OP")
    crossing: list[float] = []
    back: list[tuple[float, float]] = []
    restore = _watch_return(plant, op0, back)
    async with srv:
        dcs = DcsClient(srv.endpoint, "urn:stepagent:sim", policy="None", mode="None")
        plan = bench_plan(srv.endpoint, 1.0)
        async with dcs, asyncio.TaskGroup() as tg:
            runner = tg.create_task(srv.run_free(0.01))

            async def fault() -> None:
                # After the first move has been written, step the feed.
                while plant.value("TIC-101.OP") == op0:  # noqa: ASYNC110 — watches the plant
                    await asyncio.sleep(0.01)
                await asyncio.sleep(3.0)
                plant.inject_disturbance("feed_flow", 30.0)
                while plant.value("FI-102.PV") <= 140.0:  # noqa: ASYNC110 — watches the plant
                    await asyncio.sleep(0.001)
                crossing.append(time.perf_counter())

            tg.create_task(fault())
            # The agent's scans keep a fixed phase to the plant's 1 s steps within a run;
            # shift it from run to run (a real agent's phase to its DCS is arbitrary).
            await asyncio.sleep(phase_s)
            clock = WallClock()
            outcome = await execute(
                plan,
                approve(plan, "bench", KEYS, now=datetime.now(UTC)),
                dcs,
                clock,
                out,
                keys=KEYS,
                fit=False,
            )
            runner.cancel()
    restore()
    assert outcome.abort is not None
    assert outcome.abort.cause is AbortCause.CV_LIMIT
    return Latency("wall clock, scan 1 s, speed 1", None, back[0][1] - crossing[0])


async def main() -> None:
    configure_logging("console", "error")
    import logging

    logging.getLogger("asyncua").setLevel(logging.ERROR)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        port = free_loopback_port()
        server = serve_subprocess(port, out / "sim")
        try:
            await asyncio.sleep(4.0)  # the server process starts (bench only)
            endpoint = f"opc.tcp://127.0.0.1:{port}/stepagent/sim"
            sizes = [int(a) for a in sys.argv[1:]] or [22, 220, 1100, 2200, 4400]
            rows = [await throughput(endpoint, n, 15.0, out) for n in sizes]
        finally:
            server.terminate()
            server.wait(10)
        print("Recorder throughput, scan 1 s on the wall clock, 15 scans each, None security\n")
        print("| tags per scan | scans | lost | read+write median (ms) | max (ms) | agent CPU |")
        print("| ---: | ---: | ---: | ---: | ---: | ---: |")
        for r in rows:
            print(
                f"| {r.tags} | {r.scans} | {r.lost} | {r.read_ms_median:.1f} | "
                f"{r.read_ms_max:.1f} | {100 * r.cpu_share:.1f} % |"
            )
        # The fault comes at a different phase of the scan in each run.
        lats = [await latency_lockstep(out / f"lock{k}", p) for k, p in enumerate((0, 2, 3, 5))]
        lats += [await latency_wall(out / f"wall{k}", 0.25 * k) for k in range(4)]
        print("\nAbort latency: CV past its limit -> MV confirmed back at its start value\n")
        print("| clock | run | plant time (s) | wall time (s) |")
        print("| --- | ---: | ---: | ---: |")
        for k, lat in enumerate(lats):
            plant = f"{lat.plant_s:.1f}" if lat.plant_s is not None else "-"
            print(f"| {lat.how} | {k % 4 + 1} | {plant} | {lat.wall_s:.3f} |")


if __name__ == "__main__":
    asyncio.run(main())
