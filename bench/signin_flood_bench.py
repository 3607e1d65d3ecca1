"""The safety path under a sign-in flood: an operator's STOP and the run's end while 64
clients (in a process of their own) post wrong passwords to ``POST /api/v1/token`` as
fast as the service answers them, against the in-process service and its embedded
simulated heater in real time, on loopback; then SIGTERM of a ``stepagent serve``
process during the same flood.

Each row is one test run stopped by an operator: how long the STOP took to be answered
(``stop``), how long after the return (the run's final state) its catalog row said its
end (``final row``: state and ``ended_at``, read by a connection of the bench's own) and
its events stream sent ``end`` (``end event``), and what the flood got meanwhile. The
flood either meets the sign-in limiter as configured (``limited``) or a limiter whose
thresholds no flood reaches (``unlimited``: only the bounded hashing pool holds it).

    python -m bench.signin_flood_bench [-n RUNS] [CLIENTS [CASE ...]]

CASE: ``no flood``, ``limited``, ``unlimited``, ``sigterm`` (default: all four); each
RUNS times (default 5), each time on a service of its own: the median and the largest.
"""

from __future__ import annotations

import asyncio
import collections
import math
import multiprocessing
import os
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from asyncio.subprocess import DEVNULL, PIPE
from pathlib import Path
from typing import Any

import httpx
from pydantic import SecretStr
from sqlalchemy import create_engine, select

from agent.run.record.runstate import FINAL, RunState
from agent.service.schema import RunRow
from agent.service.server import serving
from agent.service.users import Role, add_user
from agent.settings import Settings
from agent.sim import Plant, load_plant_file

ROOT = Path(__file__).resolve().parents[1]
PLAN = "heater_tic101_closed_loop"
PASSWORD = "the bench's operator password"
WAIT_S = 60.0  # longest wait for a STOP's answer, a final row or an exit, s
UNLIMITED = {"signin_max_failures": 10**9, "signin_max_failures_per_address": 10**9}


def config(tmp: Path) -> Path:
    """The closed-loop plan, as shipped (the heater as shipped has TIC-101 in AUTO)."""
    out = tmp / "config"
    shutil.copytree(ROOT / "config" / "plants", out / "plants")
    (out / "plans").mkdir()
    shutil.copy(ROOT / "config" / "plans" / f"{PLAN}.yaml", out / "plans")
    return out


# ---------------------------------------------------------------------------- the flood
async def _flooder(
    http: httpx.AsyncClient, done: Any, started: Any, counts: collections.Counter[str]
) -> None:
    while not done.is_set():
        try:
            r = await http.post("/api/v1/token", data={"username": "admin", "password": "guess"})
            counts[str(r.status_code)] += 1
        except httpx.HTTPError as exc:
            counts[type(exc).__name__] += 1
        if counts.total() >= 64:
            started.set()


async def _flood(base: str, clients: int, done: Any, started: Any) -> dict[str, int]:
    counts: collections.Counter[str] = collections.Counter()
    limits = httpx.Limits(max_connections=clients, max_keepalive_connections=clients)
    async with (
        httpx.AsyncClient(base_url=base, timeout=WAIT_S, limits=limits) as http,
        asyncio.TaskGroup() as tg,
    ):
        for _ in range(clients):
            tg.create_task(_flooder(http, done, started, counts))
    return dict(counts)


def flood_process(base: str, clients: int, done: Any, started: Any, out: Any) -> None:
    """``clients`` wrong sign-ins at a time until ``done`` is set, in a process of its own
    (the service's loop is not the clients'); sets ``started`` after 64 answers; puts the
    count of each answer on ``out``."""
    out.put(asyncio.run(_flood(base, clients, done, started)))


class Flood:
    """The flood's process, from ``with`` until its end; ``answers``: how many of each."""

    def __init__(self, base: str, clients: int) -> None:
        context = multiprocessing.get_context("spawn")
        self._done: Any = context.Event()
        self._started: Any = context.Event()
        self._results: Any = context.Queue()
        self._process = context.Process(
            target=flood_process, args=(base, clients, self._done, self._started, self._results)
        )
        self.answers = ""
        self._clients = clients

    async def __aenter__(self) -> Flood:
        if self._clients:
            self._process.start()
            if not await asyncio.to_thread(self._started.wait, WAIT_S):  # 64 answers
                raise RuntimeError(f"the flood got no 64 answers in {WAIT_S:.0f} s")
        return self

    async def __aexit__(self, *_exc: object) -> None:
        if not self._clients:
            self.answers = "-"
            return
        self._done.set()
        counts: dict[str, int] = await asyncio.to_thread(self._results.get, True, WAIT_S)
        await asyncio.to_thread(self._process.join)
        self.answers = ", ".join(f"{k}: {v}" for k, v in sorted(counts.items()))


# ---------------------------------------------------------------------------- one STOP
class NotRunError(Exception):
    """The run ended before it was under way (its gate failed, or its connection)."""


async def _final_row(url: str, run_id: str) -> float:
    """Wait (polling every 10 ms, with a connection of its own) until the run's row says
    its end; returns when it did (``time.perf_counter``)."""
    engine = create_engine(url)
    try:
        deadline = time.perf_counter() + WAIT_S
        while time.perf_counter() < deadline:

            def ended() -> bool:
                with engine.connect() as c:
                    row = c.execute(
                        select(RunRow.state, RunRow.ended_at).where(RunRow.id == run_id)
                    ).one()
                return row.ended_at is not None and row.state in {s.value for s in FINAL}

            if await asyncio.to_thread(ended):
                return time.perf_counter()
            await asyncio.sleep(0.01)
        return float("nan")
    finally:
        engine.dispose()


async def stopped_run(
    served: Any, url: str, http: httpx.AsyncClient, clients: int
) -> tuple[dict[str, float], str]:
    """Approve, start and (once it runs, and the flood of ``clients`` with it) STOP one
    test: the STOP's latency and the times from its return to its final row and to its
    stream's ``end``, s; and the flood's answers."""
    r = await http.post(
        f"/api/v1/plans/{PLAN}/approvals", json={"valid_for_h": 8, "password": PASSWORD}
    )
    assert r.status_code == 201, r.text
    run_id = (await http.post("/api/v1/runs", json={"plan": PLAN})).json()["id"]
    live = served.service.live[run_id]
    returned = asyncio.get_running_loop().create_future()

    async def watch() -> None:
        async for event in live.events():
            state = event.get("state")
            if state in {s.value for s in FINAL} | {RunState.RETURN_PENDING.value}:
                returned.set_result(time.perf_counter())
                return

    async with asyncio.TaskGroup() as tg:
        tg.create_task(watch())
        async for event in live.events():
            if event.get("state") == RunState.RUNNING.value:
                break
            if event.get("state") in {s.value for s in FINAL}:
                raise NotRunError(f"{event['state']} before it ran: {event['reason']}")
        async with Flood(served.url, clients) as flood:  # 0 clients: no flood
            await asyncio.sleep(1.0)  # the test under way, the flood at its height
            t0 = time.perf_counter()
            try:
                r = await http.post(f"/api/v1/runs/{run_id}/stop", timeout=WAIT_S)
                stop_s = time.perf_counter() - t0
                assert r.status_code == 202, r.text
            except httpx.TimeoutException:
                stop_s = float("nan")
            t_return = await asyncio.wait_for(returned, WAIT_S)
            final = tg.create_task(_final_row(url, run_id))
            try:
                await asyncio.wait_for(live.ended.wait(), WAIT_S)
                end_s = time.perf_counter() - t_return
            except TimeoutError:
                end_s = float("nan")
            final_s = await final - t_return
    return {"stop": stop_s, "final": final_s, "end": end_s}, flood.answers


async def one_stop(case: str, clients: int) -> tuple[dict[str, float], str] | str:
    """One service, one run stopped, under ``case``'s flood: its times and the flood's
    answers, or why the run did not start."""
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        url = f"sqlite:///{tmp / 'service.db'}"
        extra = UNLIMITED if case == "unlimited" else {}
        settings = Settings(
            data_dir=tmp / "data",
            config_dir=config(tmp),
            database_url=SecretStr(url),
            instance="bench",
            dcs_endpoint=None,
            **extra,  # type: ignore[arg-type]  # settings that only some versions know
        )
        plant = Plant(load_plant_file(ROOT / "config" / "plants" / "fired_heater.yaml"))
        plant.advance(3600.0)  # settled, as the gate wants it
        async with serving(settings, port=0, plant=plant) as served:
            await served.service.db.run(lambda s: add_user(s, "op", Role.OPERATOR, PASSWORD))
            async with httpx.AsyncClient(base_url=served.url, timeout=WAIT_S) as http:
                r = await http.post("/api/v1/token", data={"username": "op", "password": PASSWORD})
                http.headers["Authorization"] = f"Bearer {r.json()['access_token']}"
                why = ""
                try:
                    n = 0 if case == "no flood" else clients
                    got = await stopped_run(served, url, http, n)
                except* NotRunError as group:
                    why = str(group.exceptions[0])
    return why or got


async def one_case(case: str, clients: int, repeats: int) -> None:
    """``repeats`` runs stopped under ``case``'s flood, each on a service of its own;
    prints the row: median and largest of each time, the flood's answers summed."""
    rows: list[dict[str, float]] = []
    answers: collections.Counter[str] = collections.Counter()
    for _ in range(repeats):
        got = await one_stop(case, clients)
        if isinstance(got, str):
            print(f"| {case} | the run did not start: {got} | | | |", flush=True)
            return
        times, flood = got
        rows.append(times)
        for part in flood.split(", ") if flood != "-" else []:
            key, n = part.split(": ")
            answers[key] += int(n)
    shown = ", ".join(f"{k}: {v}" for k, v in sorted(answers.items())) or "-"
    print(
        f"| {case} | {_spread([r['stop'] for r in rows])} | {_spread([r['final'] for r in rows])}"
        f" | {_spread([r['end'] for r in rows])} | {shown} |",
        flush=True,
    )


# ---------------------------------------------------------------------------- SIGTERM
async def sigterm(clients: int) -> tuple[float, str]:
    """``stepagent serve`` with a test running and the flood at its height, sent SIGTERM:
    seconds to its exit, and how its run's row ended."""
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        env = {
            **os.environ,
            "STEPAGENT_DATA_DIR": str(tmp / "data"),
            "STEPAGENT_CONFIG_DIR": str(config(tmp)),
            "STEPAGENT_INSTANCE": "bench",
            "STEPAGENT_LOG_LEVEL": "error",
        }
        cli = [sys.executable, "-m", "agent.cli"]
        await asyncio.to_thread(
            subprocess.run,
            [*cli, "users", "add", "op", "--role", "operator"],
            input=PASSWORD + "\n",
            env=env,
            check=True,
            capture_output=True,
            text=True,
        )
        proc = await asyncio.create_subprocess_exec(
            *cli, "serve", "--port", "0", env=env, stdout=PIPE, stderr=DEVNULL
        )
        try:
            assert proc.stdout is not None
            base = (await proc.stdout.readline()).decode().strip().rsplit(" ", 1)[-1]
            async with httpx.AsyncClient(base_url=base, timeout=WAIT_S) as http:
                r = await http.post("/api/v1/token", data={"username": "op", "password": PASSWORD})
                http.headers["Authorization"] = f"Bearer {r.json()['access_token']}"
                await http.post(
                    f"/api/v1/plans/{PLAN}/approvals",
                    json={"valid_for_h": 8, "password": PASSWORD},
                )
                run_id = (await http.post("/api/v1/runs", json={"plan": PLAN})).json()["id"]
                async with http.stream("GET", f"/api/v1/runs/{run_id}/events") as events:
                    async for line in events.aiter_lines():
                        if line.startswith("data: ") and '"state": "RUNNING"' in line:
                            break
                        if line.startswith("data: ") and '"state": "ABORTED"' in line:
                            raise SystemExit(f"the served run ended before it ran: {line}")
            async with Flood(base, clients):
                await asyncio.sleep(1.0)
                t0 = time.perf_counter()
                proc.send_signal(signal.SIGTERM)
                try:
                    await asyncio.wait_for(proc.wait(), WAIT_S)
                    exit_s = time.perf_counter() - t0
                except TimeoutError:
                    exit_s = float("nan")
        finally:
            if proc.returncode is None:
                proc.kill()
                await proc.wait()
        engine = create_engine(f"sqlite:///{tmp / 'data' / 'service' / 'stepagent.db'}")
        with engine.connect() as c:
            row = c.execute(
                select(RunRow.state, RunRow.cause, RunRow.ended_at, RunRow.returns).where(
                    RunRow.id == run_id
                )
            ).one()
        engine.dispose()
        returns = ",".join(r["status"] for r in row.returns or []) or "-"
        ended = "ended_at set" if row.ended_at is not None else "ended_at NULL"
        return exit_s, f"{row.state} ({row.cause}), {ended}, returns {returns}"


def _ms(seconds: float) -> str:
    return f"> {WAIT_S:.0f} s" if seconds != seconds else f"{seconds * 1e3:.0f} ms"


def _spread(values: list[float]) -> str:
    """Median and largest (a wait that ran out counts as the largest)."""
    ordered = sorted(values, key=lambda v: math.inf if v != v else v)
    return f"{_ms(statistics.median_low(ordered))}, {_ms(ordered[-1])}"


async def bench(clients: int, cases: list[str], repeats: int) -> None:
    print(f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())} before")
    print(
        f"| flood ({clients} clients), {repeats} runs | STOP answered (median, max) "
        "| final row after the return | `end` after the return | the flood's answers |"
    )
    print("| --- | ---: | ---: | ---: | --- |", flush=True)
    for case in cases:
        if case != "sigterm":
            await one_case(case, clients, repeats)
    if "sigterm" in cases:
        exits: list[float] = []
        ends: collections.Counter[str] = collections.Counter()
        for _ in range(repeats):
            exit_s, ended = await sigterm(clients)
            exits.append(exit_s)
            ends[ended] += 1
        rows = "; ".join(f"{n} x {e}" for e, n in ends.items())
        print(
            f"\nSIGTERM during the flood, {repeats} times: exited after {_spread(exits)}"
            f" (median, max); the run's row: {rows}"
        )
    print(f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())} after", flush=True)


if __name__ == "__main__":
    args = sys.argv[1:]
    runs = 5
    if args[:1] == ["-n"]:
        runs, args = int(args[1]), args[2:]
    asyncio.run(
        bench(
            int(args[0]) if args else 64,
            args[1:] or ["no flood", "limited", "unlimited", "sigterm"],
            runs,
        )
    )
