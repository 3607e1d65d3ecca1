"""API latency of the service while it runs a test: 50 clients (in a process of their
own) poll ``GET /runs/{id}`` as fast as they can while the test records 1,000 tags every
second (the heater's tags
over and over, through the plan's tag map), on the wall clock against the embedded
simulated heater in real time.

Prints the latency percentiles of the polls and the samples the recorder lost (scans
missing or written as gaps).

    python -m bench.service_bench [TAGS] [SECONDS] [CLIENTS]
"""

from __future__ import annotations

import asyncio
import multiprocessing
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx
import pandas as pd
import yaml
from pydantic import SecretStr

from agent.service.live import LiveRun
from agent.service.server import serving
from agent.service.users import Role, add_user
from agent.settings import Settings
from agent.sim import Plant, load_plant_file

ROOT = Path(__file__).resolve().parents[1]
PLAN = "heater_tic101_closed_loop"


def config(tmp: Path, n_tags: int) -> Path:
    """The closed-loop plan at a 1 s scan, recording ``n_tags`` DVs (historised tags only:
    the gate reads their history)."""
    out = tmp / "config"
    shutil.copytree(ROOT / "config" / "plants", out / "plants")
    (out / "plans").mkdir()
    data = yaml.safe_load((ROOT / "config" / "plans" / f"{PLAN}.yaml").read_text())
    plant = Plant(load_plant_file(ROOT / "config" / "plants" / "fired_heater.yaml"))
    heater = [name for name, info in plant.tags.items() if info.historised]
    data["tags"] = {f"T{k:05d}": heater[k % len(heater)] for k in range(n_tags)}
    data["dvs"] = list(data["tags"])
    data["scan_s"] = 1.0
    data["mvs"][0]["min_hold_s"] = 60.0
    (out / "plans" / f"{PLAN}.yaml").write_text(yaml.safe_dump(data))
    return out


async def running(live: LiveRun) -> None:
    """Until the run is past its gate (it reads the history of every tag first)."""
    async for event in live.events():
        if event.get("state") == "RUNNING":
            return


async def poll(http: httpx.AsyncClient, url: str, until: float, out: list[float]) -> None:
    while time.perf_counter() < until:
        t0 = time.perf_counter()
        r = await http.get(url)
        out.append(time.perf_counter() - t0)
        assert r.status_code == 200


async def pollers(base: str, token: str, url: str, seconds: float, clients: int) -> list[float]:
    """``clients`` pollers of ``url`` for ``seconds``; every latency, s."""
    latencies: list[float] = []
    until = time.perf_counter() + seconds
    headers = {"Authorization": f"Bearer {token}"}
    async with (
        httpx.AsyncClient(base_url=base, headers=headers, timeout=30) as http,
        asyncio.TaskGroup() as tg,
    ):
        for _ in range(clients):
            tg.create_task(poll(http, url, until, latencies))
    return latencies


def pollers_process(
    base: str, token: str, url: str, seconds: float, clients: int, out: Any
) -> None:
    """The clients in a process of their own: the latencies are the service's, not the
    clients' event loop's."""
    out.put(asyncio.run(pollers(base, token, url, seconds, clients)))


async def bench(n_tags: int, seconds: float, clients: int) -> None:
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        settings = Settings(
            data_dir=tmp / "data",
            config_dir=config(tmp, n_tags),
            database_url=SecretStr(f"sqlite:///{tmp / 'service.db'}"),
            instance="bench",
            dcs_endpoint=None,
        )
        plant = Plant(load_plant_file(ROOT / "config" / "plants" / "fired_heater.yaml"))
        plant.advance(3600.0)  # settled, as the gate wants it
        async with serving(settings, port=0, plant=plant) as served:
            await served.service.db.run(
                lambda s: add_user(s, "op", Role.OPERATOR, "bench password")
            )
            async with httpx.AsyncClient(base_url=served.url, timeout=30) as http:
                token = (
                    await http.post(
                        "/api/v1/token", data={"username": "op", "password": "bench password"}
                    )
                ).json()["access_token"]
                http.headers["Authorization"] = f"Bearer {token}"
                await http.post(
                    f"/api/v1/plans/{PLAN}/approvals",
                    json={"valid_for_h": 8, "password": "bench password"},
                )
                run_id = (await http.post("/api/v1/runs", json={"plan": PLAN})).json()["id"]
                await running(served.service.live[run_id])
                if run_id not in served.service.live:
                    run = (await http.get(f"/api/v1/runs/{run_id}")).json()
                    raise SystemExit(f"the run ended before it ran: {run['state']} {run['reason']}")
                results: Any = multiprocessing.get_context("spawn").Queue()
                process = multiprocessing.get_context("spawn").Process(
                    target=pollers_process,
                    args=(served.url, token, f"/api/v1/runs/{run_id}", seconds, clients, results),
                )
                process.start()
                latencies: list[float] = await asyncio.to_thread(results.get)
                await asyncio.to_thread(process.join)
                live = served.service.live[run_id]
                await http.post(f"/api/v1/runs/{run_id}/stop")
                await live.ended.wait()
                run = (await http.get(f"/api/v1/runs/{run_id}")).json()
        data = pd.read_csv(Path(run["run_dir"]) / "data.csv", usecols=["time", "T00000.status"])
        times = pd.to_datetime(data["time"], utc=True)
        span = (times.iloc[-1] - times.iloc[0]).total_seconds()
        gaps = int(data["T00000.status"].astype(str).str.startswith("Gap").sum())
        missing = round(span) + 1 - len(data)
    q = statistics.quantiles(latencies, n=100)
    print("| tags | clients | polls | p50 (ms) | p99 (ms) | max (ms) | scans | lost |")
    print("| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    print(
        f"| {n_tags} | {clients} | {len(latencies)} | {q[49] * 1e3:.1f} | {q[98] * 1e3:.1f} | "
        f"{max(latencies) * 1e3:.1f} | {len(data)} | {gaps + missing} |"
    )


if __name__ == "__main__":
    args = [float(a) for a in sys.argv[1:]]
    n, secs, clients = (
        (int(args[0]) if args else 1000),
        (args[1] if len(args) > 1 else 30.0),
        (int(args[2]) if len(args) > 2 else 50),
    )
    asyncio.run(bench(n, secs, clients))
