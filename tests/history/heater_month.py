"""The fired heater's models as a step test finds them, and its routine operation for days
on end, recorded straight off the simulated plant (no OPC UA): what monitoring's tests
and ``bench.monitor_bench`` judge the models on (issue 28).

The heater runs at a 3 s step and scan (its loops are as stable there as at 1 s, and a day
takes a quarter of the time), with AIC-103 in MAN, so TIC-101.PV's gain from TIC-101.OP is
2 °C/% (King Fig. 2.11's other case is with AIC-103 in AUTO). Operators move TIC-101.OP in
its spells in MAN and its SP in AUTO; the feed steps a few times a day; AIC-103.OP is
never moved. ``drift_day`` starts the fuel path's gain change of ``ratio`` (over 6 h).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import yaml

from agent.history.monitor import (
    DriftRule,
    PairState,
    PathModel,
    WindowCheck,
    check_window,
    next_state,
)
from agent.sim import Plant
from agent.sim.pid import Mode
from agent.sim.plantfile import parse_plant
from agent.sim.recording import record_scans

__all__ = [
    "INPUTS",
    "PV",
    "TAGS",
    "TS",
    "Hour",
    "approved_entries",
    "heater",
    "hourly",
    "in_mode",
    "path_models",
    "routine_days",
]

ROOT = Path(__file__).resolve().parents[2]
TS = 3.0
PV = "TIC-101.PV"
INPUTS = ("TIC-101.OP", "FI-102.PV", "AIC-103.OP")
TAGS = (PV, *INPUTS, "TIC-101.MODE", "AIC-103.MODE", "FIC-101.MODE")
ROUTINE: dict[str, Any] = {
    "moves": [{"loop": "TIC-101", "per_day": 24, "op_step": [2.0, 5.0], "sp_step": [2.0, 5.0]}],
    "manual": [{"loop": "TIC-101", "per_day": 4, "hours": [1.0, 3.0]}],
    "feeds": [{"disturbance": "feed_flow", "per_day": 6, "step": [3.0, 8.0], "band": 20.0}],
}


def heater(seed: int, routine: dict[str, Any] | None = None) -> Plant:
    """The fired heater at a 3 s step, AIC-103 in MAN, with ``routine`` (none: still)."""
    data = yaml.safe_load((ROOT / "config" / "plants" / "fired_heater.yaml").read_text())
    data.update(dt_s=TS, scan_s=TS, seed=seed)
    for loop in data["loops"]:
        if loop["tag"] == "AIC-103":
            loop["mode"] = "MAN"
    if routine is not None:
        data["routine"] = routine
    return Plant(parse_plant(data, "monitored heater"))


#: TIC-101.PV's models as the plant file's truth has them (TIC-101.OP's as its step test
#: finds it, within 5 %), each with the intervals of a good test (gain ±3 %, deadtime ±5 s)
#: and the PV's noise: the ``models.json`` entries an engineer approved.
TRUTH = {"TIC-101.OP": (2.0, 267.0, 186.0), "FI-102.PV": (-0.5, 120.0, 240.0),
         "AIC-103.OP": (-0.4, 267.0, 186.0)}  # fmt: skip


def approved_entries() -> list[dict[str, Any]]:
    """TIC-101.PV's approved models, one per input of :data:`INPUTS` (``models.json``
    entries)."""
    out = []
    for mv, (gain, theta, tau) in TRUTH.items():
        half = 0.03 * abs(gain)
        out.append(
            {"pv": PV, "mv": mv, "type": "fopdt", "gain": gain, "deadtime_s": theta,
             "lag_s": tau, "ci95": {"gain": [gain - half, gain + half],
                                    "deadtime_s": [theta - 5.0, theta + 5.0],
                                    "lag_s": [tau - 10.0, tau + 10.0]},
             "fit": {"noise_sd": 0.25, "ts_s": TS}, "grade": "A"}
        )  # fmt: skip
    return out


def routine_days(
    seed: int,
    days: float,
    *,
    drift_day: float | None = None,
    ratio: float = 1.2,
    busy: float = 1.0,
) -> pd.DataFrame:
    """``days`` of the heater's routine operation on the 3 s grid (the tags of
    :data:`TAGS`), its fuel path's gain changing by ``ratio`` from ``drift_day`` on;
    operators and feeds ``busy`` times as often in MAN and moving (a test's short
    day)."""
    routine = dict(ROUTINE)
    routine["moves"] = [{**m, "per_day": busy * m["per_day"]} for m in ROUTINE["moves"]]
    routine["manual"] = [{**m, "per_day": busy * m["per_day"]} for m in ROUTINE["manual"]]
    routine["feeds"] = [{**f, "per_day": busy * f["per_day"]} for f in ROUTINE["feeds"]]
    if drift_day is not None:
        routine["drift"] = [
            {"signal": "outlet_temp", "from": "fuel_flow", "ratio": ratio,
             "from_day": drift_day, "over_h": 6.0}
        ]  # fmt: skip
    return record_scans(heater(seed, routine), days * 86_400.0, TAGS, TS)


def in_mode(frame: pd.DataFrame) -> np.ndarray:
    """Rows in the models' modes: TIC-101 and AIC-103 in MAN, FIC-101 in CAS."""
    return np.asarray(
        (frame["TIC-101.MODE"] == int(Mode.MAN))
        & (frame["AIC-103.MODE"] == int(Mode.MAN))
        & (frame["FIC-101.MODE"] == int(Mode.CAS)),
        dtype=bool,
    )


def path_models(entries: list[dict[str, Any]]) -> list[PathModel]:
    """The entries as monitoring takes them, in :data:`INPUTS`' order."""
    by_mv = {e["mv"]: PathModel.from_entry(e) for e in entries}
    return [by_mv[i] for i in INPUTS]


@dataclass(frozen=True)
class Hour:
    """One hourly window's checks, and each pair's verdict after it."""

    end: pd.Timestamp
    checks: tuple[WindowCheck, ...]
    states: tuple[PairState, ...]


def hourly(
    frame: pd.DataFrame,
    models: list[PathModel],
    mode: np.ndarray,
    rule: DriftRule | None = None,
    warmup_s: float = 1200.0,
) -> list[Hour]:
    """Every hour of ``frame`` judged as the service judges it (each window an hour, with
    ``warmup_s`` before it driving the models), the verdicts carried from hour to hour."""
    hour, warm = round(3600.0 / TS), round(warmup_s / TS)
    states: list[PairState | None] = [None] * len(models)
    out = []
    for b in range(hour + warm, len(frame) + 1, hour):
        a = b - hour - warm
        checks = check_window(
            frame.iloc[a:b].reset_index(drop=True), models, TS, warmup_rows=warm,
            in_mode=mode[a:b], rule=rule,
        )  # fmt: skip
        states = [next_state(s, c, rule) for s, c in zip(states, checks, strict=True)]
        out.append(Hour(frame["time"].iloc[b - 1], checks, tuple(s for s in states if s)))
    return out
