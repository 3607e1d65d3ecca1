"""Model-quality monitoring over a month of the fired heater's routine operation: verdicts
over time, false alarms over seeds, and how soon a 20 % gain change is flagged.

Run: ``python -m bench.monitor_bench [--days 30] [--drift-day 20] [--drifting 1]
[--unchanged 2] [--cache DIR]`` (prints Markdown tables; each 30-day run simulates the
heater for about four minutes on a quiet 2-core machine, ``--cache`` keeps the records).

Each run is the heater of :mod:`tests.history.heater_month` (3 s step, AIC-103 in MAN,
operators moving TIC-101.OP in their spells in MAN and its SP in AUTO, the feed stepping),
recorded straight off the simulated plant; TIC-101.PV's approved models (the plant's
truth, with a good test's intervals) judged every hour on the hour's rows with 20 min of
warm-up, as the service judges them. A *drifting* run's fuel path gains 20 % over 6 h
from ``--drift-day``; an *unchanged* run never changes. A false alarm is an hour a pair
is ``drifting`` while its plant has not changed.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import pandas as pd

from tests.history.heater_month import (
    INPUTS,
    Hour,
    approved_entries,
    hourly,
    in_mode,
    path_models,
    routine_days,
)


def _frame(seed: int, days: float, drift_day: float | None, cache: Path | None) -> pd.DataFrame:
    name = f"heater_{seed}_{days:g}_{'none' if drift_day is None else f'{drift_day:g}'}.pkl"
    if cache is not None and (cache / name).is_file():
        frame: pd.DataFrame = pd.read_pickle(cache / name)  # our own cache
        return frame
    frame = routine_days(seed, days, drift_day=drift_day)
    if cache is not None:
        cache.mkdir(parents=True, exist_ok=True)
        frame.to_pickle(cache / name)
    return frame


def _day_table(hours: list[Hour], start: pd.Timestamp, days: int) -> list[str]:
    """Per day and pair: excited windows, differing ones, the verdict at the day's end."""
    head = "| day | " + " | ".join(f"{mv}: excited / differ / verdict" for mv in INPUTS) + " |"
    lines = [head, "|" + " --- |" * (len(INPUTS) + 1)]
    for d in range(days):
        today = [h for h in hours if d <= (h.end - start).total_seconds() / 86_400 < d + 1]
        if not today:
            continue
        cells = []
        for j in range(len(INPUTS)):
            ex = sum(h.checks[j].excited for h in today)
            diff = sum(bool(h.checks[j].differs) for h in today)
            cells.append(f"{ex} / {diff} / {today[-1].states[j].verdict}")
        lines.append(f"| {d} | " + " | ".join(cells) + " |")
    return lines


def _pair_row(seed: int, j: int, mv: str, hours: list[Hour], change: pd.Timestamp | None) -> str:
    """The summary's row of pair ``j``: ``change`` is when its plant changed (``None``:
    never); a false alarm is an hour ``drifting`` before it."""
    false = sum(
        h.states[j].verdict == "drifting" for h in hours if change is None or h.end < change
    )
    flagged = ""
    if change is not None:
        after = [h.end for h in hours if h.end >= change and h.states[j].verdict == "drifting"]
        flagged = f"{(after[0] - change).total_seconds() / 3600:.0f}" if after else "never"
    start = hours[0].end - pd.Timedelta(hours=1)
    drift = "none" if change is None else f"day {(change - start).total_seconds() / 86_400:.0f}"
    last = hours[-1].states[j]
    return (
        f"| {seed} | {drift} | TIC-101.PV/{mv} | {sum(h.checks[j].excited for h in hours)} | "
        f"{sum(bool(h.checks[j].differs) for h in hours)} | {false} | {flagged} | "
        f"{last.verdict} | {last.figure} |"
    )


def main() -> None:
    """Print the tables."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--days", type=float, default=30.0)
    ap.add_argument("--drift-day", type=float, default=20.0)
    ap.add_argument("--drifting", type=int, nargs="*", default=[1])
    ap.add_argument("--unchanged", type=int, nargs="*", default=[2])
    ap.add_argument("--cache", type=Path, default=None)
    args = ap.parse_args()
    models = path_models(approved_entries())
    runs = [(s, args.drift_day) for s in args.drifting] + [(s, None) for s in args.unchanged]
    summary = [
        "| seed | drift | pair | excited windows | differing | false-alarm hours | "
        "flagged after (h) | verdict at the end | figure |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    timing = ["| seed | simulate (s) | judge (s) | hours judged |", "| --- | --- | --- | --- |"]
    for seed, drift_day in runs:
        t0 = time.perf_counter()
        frame = _frame(seed, args.days, drift_day, args.cache)
        t1 = time.perf_counter()
        hours = hourly(frame, models, in_mode(frame))
        t2 = time.perf_counter()
        timing.append(f"| {seed} | {t1 - t0:.1f} | {t2 - t1:.1f} | {len(hours)} |")
        start = frame["time"].iloc[0]
        change = None if drift_day is None else start + pd.Timedelta(days=drift_day)
        for j, mv in enumerate(INPUTS):
            summary.append(_pair_row(seed, j, mv, hours, change if j == 0 else None))
        if drift_day is not None:
            print(f"\n### Seed {seed}: verdicts over time (gain +20 % from day {drift_day:g})\n")
            print("\n".join(_day_table(hours, start, round(args.days))))
    print("\n### Verdicts, false alarms and detection\n")
    print("\n".join(summary))
    print("\n### Time\n")
    print("\n".join(timing))


if __name__ == "__main__":
    main()
