"""``discover`` on the simulated fired heater in routine operation, against its truth.

Run: ``python -m bench.routine_heater_bench [--days 30] [--seed 101] [--plans ...]``
(prints Markdown tables; a day of the plant takes 15-40 s to simulate, its history read
over OPC UA HA and the fits the rest).

The heater (``config/plants/fired_heater.yaml``) is given a routine (``agent/sim/routine.py``):
TIC-101 mostly in AUTO with its SP moved, put in MAN twice a day for two to four hours
with its OP moved, and the feed (FI-102) stepping three times a day. Its history is served
over OPC UA Historical Access by the simulated server and discovered three times: with the
open-loop plan (TIC-101 in MAN: its OP moved by the operators), with the closed-loop
plan (TIC-101 in AUTO: its OP moved by its controller, each SP move or feed step the
cause; the feed fitted beside it), and with the O2 loop's closed-loop plan for AIC-103's
damper, which only its controller moves (refused: feedback). Each pair is compared with
the plant's truth under the plan's conditions: an OP's, the FOPDT that best fits the
plant's own noise-free step response (a second order found, the second order that fits it
best) (AIC-103 in AUTO: TIC-101.PV/OP 1.599 °C/%, θ 269.4
s, τ 162.6 s, where its fuel path alone is 1.6 at 267 s and 186 s, King Fig. 2.11: the O2
trim and FIC-101's loop make the response no first order's); the feed's likewise against
FI-102.PV (−0.5 °C per m³/h at 119 s: its path's 120 s less the plant step by which the
indicator shows a step). An interval open on a side (the data do not bound it) holds
the truth on that side. Each refusal is counted by its code; one sentence of each code
follows the table.
"""

from __future__ import annotations

import argparse
import asyncio
import collections
import resource
import sys
import tempfile
import time
from datetime import datetime
from pathlib import Path
from typing import Any

import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agent.dcs.client import DcsClient
from agent.history.discover import discover
from agent.history.window import RecordedHistory
from agent.logs import configure_logging
from agent.plan import parse_plan
from agent.sim import Plant, parse_plant
from agent.sim.equivalent import equivalent
from agent.sim.recording import record_scans
from agent.sim.server import SimServer, free_loopback_port

ROOT = Path(__file__).resolve().parents[1]
ROUTINE = {
    "moves": [
        {"loop": "TIC-101", "per_day": 8, "op_step": [1.0, 4.0], "op_band": 10,
         "sp_step": [2.0, 6.0], "sp_band": 12},
    ],
    "manual": [{"loop": "TIC-101", "per_day": 2, "hours": [2.0, 4.0]}],
    "feeds": [{"disturbance": "feed_flow", "per_day": 3, "step": [4.0, 10.0], "band": 20}],
}  # fmt: skip
#: The truth under AIC-103 in AUTO: each pair's, by structure, the model of that structure
#: that fits the plant's own noise-free answer to a step best (``agent.sim.equivalent``,
#: made in :func:`truths`): a FOPDT fitted is judged against the FOPDT, a second order
#: against the second order.
TRUE: dict[tuple[str, str], dict[str, dict[str, float]]] = {}
#: Each pair: the loops' modes while its input is stepped, the step, and the disturbance
#: stepped when the input is the indicator that measures it.
STEPPED: dict[tuple[str, str], tuple[dict[str, str], float, str | None]] = {
    ("TIC-101.PV", "TIC-101.OP"): ({"TIC-101": "MAN", "AIC-103": "AUTO"}, 5.0, None),
    ("TIC-101.PV", "FI-102.PV"): ({"TIC-101": "MAN", "AIC-103": "AUTO"}, 5.0, "feed_flow"),
    # The O2 against its damper with the fuel held (TIC-101 in AUTO would answer the air's
    # cooling with fuel, which lowers the O2: no first order's response, its best FOPDT
    # -0.22 %/% at 144 s).
    ("AIC-103.PV", "AIC-103.OP"): ({"AIC-103": "MAN", "TIC-101": "MAN"}, 5.0, None),
}
PLANS = ("heater_tic101_open_loop", "heater_tic101_closed_loop", "heater_aic103_closed_loop")
#: The inputs discovered per plan (all the plan's when absent): of the O2 loop's plan, its
#: damper's OP, which in routine operation only its controller moves.
MVS = {"heater_aic103_closed_loop": ["AIC-103.OP"]}


def heater(seed: int) -> Plant:
    """The fired heater with its routine, seeded."""
    data = yaml.safe_load((ROOT / "config" / "plants" / "fired_heater.yaml").read_text())
    data.update(seed=seed, routine=ROUTINE)
    return Plant(parse_plant(data, "routine heater"))


def truths(plant: Plant) -> list[str]:
    """Fill :data:`TRUE` with each pair's FOPDT and second-order equivalents; a line for
    each."""
    lines = []
    for (pv, mv), (modes, step, disturbance) in STEPPED.items():
        TRUE[pv, mv] = {}
        for kind in ("fopdt", "sopdt"):
            found = equivalent(
                plant.spec, pv, mv, modes, step=step, disturbance=disturbance, model=kind
            ).model
            TRUE[pv, mv][kind] = {"gain": found.gain, "deadtime_s": found.deadtime_s}
            shape = f"τ {found.lag_s:.1f} s"
            if kind == "sopdt":
                shape += f", τ2 {found.lag2_s:.1f} s, lead {found.lead_s:.1f} s"
            lines.append(
                f"- {pv} / {mv}, {kind}: gain {found.gain:.4g}, θ {found.deadtime_s:.1f} s, "
                f"{shape} (the best {kind} of its step response, {modes})"
            )
    return lines


def _plan(name: str, endpoint: str) -> Any:
    data = yaml.safe_load((ROOT / "config" / "plans" / f"{name}.yaml").read_text())
    data["server"] = {"endpoint": endpoint, "policy": "None", "mode": "None", "username": None}
    return parse_plan(data, name)


def _num(value: Any) -> float:
    """A figure of models.json (``None`` for an open bound or no estimate: NaN)."""
    return float("nan") if value is None else float(value)


def _holds(lo: float, hi: float, value: float) -> bool:
    """Whether an interval holds ``value``; a NaN bound is open (the data do not bound it)."""
    return not lo > value and not hi < value


def _row(plan: str, pair: dict[str, Any]) -> str:
    codes = collections.Counter(r["code"] for r in pair["refused"])
    refused = ", ".join(f"{c} {n}" for c, n in sorted(codes.items())) or "none"
    m = pair.get("model")
    truth = TRUE.get((pair["pv"], pair["mv"]), {}).get(m["type"] if m else "fopdt")
    if m is None:
        why = pair.get("not_identifiable") or pair.get("fit", "")
        cells = [plan, f"{pair['pv']} / {pair['mv']}", str(len(pair["kept"])), refused]
        return "| " + " | ".join([*cells, "—", "—", "—", "—", why]) + " |"
    lo, hi = (_num(v) for v in m["ci95"]["gain"])
    dlo, dhi = (_num(v) for v in m["ci95"]["deadtime_s"])
    gain = f"{_num(m['gain']):.3f} [{lo:.3f}, {hi:.3f}]"
    dead = f"{_num(m['deadtime_s']):.1f} [{dlo:.1f}, {dhi:.1f}]"
    if truth is None:
        vs = "no truth"
    elif m["gain"] is None or m["deadtime_s"] is None:
        vs = "no estimate: " + ", ".join(w["code"] for w in m.get("warnings", []))
    else:
        err = 100.0 * (m["gain"] / truth["gain"] - 1.0)
        held = _holds(lo, hi, truth["gain"]) and _holds(dlo, dhi, truth["deadtime_s"])
        vs = (
            f"gain {err:+.1f} %, θ {m['deadtime_s'] - truth['deadtime_s']:+.1f} s; "
            f"{'held' if held else 'MISSED'}"
        )
    cells = [plan, f"{pair['pv']} / {pair['mv']}", str(len(pair["kept"])), refused]
    return "| " + " | ".join([*cells, m["type"], gain, dead, m["grade"], vs]) + " |"


def _words(plan: str, pair: dict[str, Any]) -> list[str]:
    """A pair's refusals (the first of each code) and the episodes its fit took, in words."""
    head = f"- {plan}, {pair['pv']} / {pair['mv']}: "
    out = []
    seen: set[str] = set()
    for r in pair["refused"]:
        if r["code"] not in seen:
            seen.add(r["code"])
            out.append(f"{head}refused `{r['code']}`: {r['why']}")
    for key in ("not_identifiable", "fitted_over", "pinned_by"):
        if key in pair:
            out.append(f"{head}{key.replace('_', ' ')}: {pair[key]}")
    return out


async def main(days: float, seed: int, plans: list[str], recorded: bool) -> None:
    configure_logging(level="warning")
    plant = heater(seed)
    t0 = time.perf_counter()
    start = plant.now
    frame = None
    named: dict[str, Any] = {}  # recorded: the plans, their endpoint never dialled
    if recorded:  # straight onto the plans' scan grid, each OP's and DV's scan mean beside
        named = {name: _plan(name, "opc.tcp://127.0.0.1:4840") for name in plans}
        both = list(named.values())
        tags = list(dict.fromkeys(t for p in both for t in p.recorded_tags()))
        held = [t for t in tags if t.endswith(".OP") or any(t in p.dvs for p in both)]
        frame = record_scans(plant, days * 86_400.0, tags, both[0].scan_s, held=held)
    else:
        plant.advance(days * 86_400.0)
    sim_s = time.perf_counter() - t0
    kinds = collections.Counter(e.kind for e in plant.routine.log) if plant.routine else {}
    how = "recorded straight off the plant" if recorded else "served over OPC UA HA"
    print(f"## The heater in routine operation: {days:g} days, seed {seed}, {how}\n")
    print(
        f"Simulated in {sim_s:.0f} s; routine events: "
        + ", ".join(f"{k} {n}" for k, n in sorted(kinds.items()))
        + "\n"
    )
    print("The truth each pair is judged against:\n")
    print("\n".join(truths(plant)))
    print()
    heads = ["plan", "pair", "kept", "refused (by code)", "model", "gain [95 %]"]
    print("| " + " | ".join([*heads, "deadtime s [95 %]", "grade", "against the truth"]) + " |")
    print("| --- | --- | ---: | --- | --- | --- | --- | --- | --- |", flush=True)
    server = None
    if frame is None:
        server = SimServer(plant, port=free_loopback_port(), lockstep=True, allow_insecure=True)
        await server.start()
    timing: list[str] = []
    words: list[str] = []
    try:
        for name in plans:
            t1 = time.perf_counter()
            with tempfile.TemporaryDirectory() as out:
                if server is None:
                    assert frame is not None
                    plan = named[name]
                    history = RecordedHistory(plan, frame, {})
                    doc = await discover(
                        plan, None, start, plant.now, Path(out), mvs=MVS.get(name, ()),
                        history=history,
                    )  # fmt: skip
                else:
                    doc = await _served(name, server.endpoint, start, plant.now, Path(out))
            timing.append(f"{name}: {time.perf_counter() - t1:.0f} s")
            for pair in doc["pairs"]:
                print(_row(name, pair), flush=True)
                words.extend(_words(name, pair))
    finally:
        if server is not None:
            await server.stop()
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"\nDiscovery time: {'; '.join(timing)}; peak memory {peak:.0f} MB.\n")
    print("What each pair says (one refusal of each code, the fit's episodes):\n")
    print("\n".join(words))


async def _served(
    name: str, endpoint: str, start: datetime, end: datetime, out: Path
) -> dict[str, Any]:
    """One plan discovered over the simulated server's history."""
    plan = _plan(name, endpoint)
    # Server and client share one process: on a loaded machine a chunk of 50,000
    # readings took more than the default 10 s a request.
    dcs = DcsClient(
        endpoint, "urn:stepagent:sim", policy="None", mode="None", node_ids=plan.tags,
        timeout_s=120.0,
    )  # fmt: skip
    async with dcs:
        # Searched 4 h at a time: the server stores every 1 s step, and a chunk of
        # 50,000 scans (3.5 days) asked of it at once kept the shared event loop from
        # the session's keep-alive (disconnected).
        return await discover(plan, dcs, start, end, out, mvs=MVS.get(name, ()), chunk_s=4 * 3600.0)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--days", type=float, default=3.0)
    ap.add_argument("--seed", type=int, default=101)
    ap.add_argument("--plans", nargs="+", default=list(PLANS), choices=PLANS)
    ap.add_argument(
        "--recorded",
        action="store_true",
        help="record the plant straight onto the scan grid (no OPC UA): a month in minutes",
    )
    args = ap.parse_args()
    asyncio.run(main(args.days, args.seed, args.plans, args.recorded))
