"""``discover`` over a stand-in historian of 1 s history (no OPC UA): what it reads of
the server besides the history, and what its honesty figures are of (issue 28).

The stand-in hands out each tag's history a chunk at a time as arrays, as the client's
``history_chunks`` does, and counts the other reads a discovery makes of each tag (its
compression settings, its units and range). TIC-1.OP steps ±3 % every ten minutes in
MAN; TIC-1.PV is its FOPDT response (gain 0.8, deadtime 22.7 s, lag 45 s) with noise
0.05, seeded.
"""

from __future__ import annotations

import asyncio
import math
from collections import Counter
from collections.abc import AsyncIterator
from datetime import datetime, timedelta
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest

from agent.dcs.client import CompressionInfo, TagMeta
from agent.history.discover import discover, fitted_episodes
from agent.history.episodes import Episode, Move
from agent.history.excitation import excitation
from agent.plan import Plan, parse_plan
from agent.records import MAX_SEGMENTS, Samples
from agent.records.samples import as_datetime64

START = datetime.fromisoformat("2026-01-05T00:00:00+00:00")
GAIN, DEADTIME_S, LAG_S, NOISE = 0.8, 22.7, 45.0, 0.05


def _plan() -> Plan:
    return parse_plan(
        {
            "name": "stand-in",
            "server": {"endpoint": "opc.tcp://127.0.0.1:4840", "policy": "None", "mode": "None",
                       "username": None},
            "mvs": [{"tag": "TIC-1", "write": "OP", "mode": "MAN", "low": 40.0, "high": 60.0,
                     "max_move": 10.0, "min_hold_s": 3.0,
                     "signal": {"kind": "steps", "amplitude": 2.0},
                     "prior": {"gain": GAIN, "deadtime_s": DEADTIME_S, "lag_s": LAG_S}}],
            "cvs": [{"tag": "TIC-1.PV", "low": 0.0, "high": 100.0}],
            "required_modes": {"TIC-1": "MAN"},
            "scan_s": 1.0,
            "max_duration_s": 3600.0,
        }
    )  # fmt: skip


class _Historian:
    """1 s history of TIC-1 over ``seconds`` from :data:`START`, an OP step of ±3 %
    every ``every_s`` from ``every_s`` on; every read other than the history's counted."""

    def __init__(self, seconds: int, every_s: int, seed: int) -> None:
        rng = np.random.default_rng(seed)
        t = np.arange(seconds, dtype=float)
        moves = np.arange(every_s, seconds - every_s, every_s, dtype=float)
        ops = 50.0 + 3.0 * np.where(np.arange(moves.size) % 2 == 0, 1.0, -1.0)
        op = np.full(seconds, 50.0)
        pv = np.full(seconds, 60.0)
        for tm, du in zip(moves, np.diff(np.r_[50.0, ops]), strict=True):
            op[t >= tm] += du
            late = np.maximum(t - tm - DEADTIME_S, 0.0)
            pv += GAIN * du * (1.0 - np.exp(-late / LAG_S))
        self.moves = moves.size
        self.values = {
            "TIC-1.OP": op,
            "TIC-1.PV": pv + rng.normal(0.0, NOISE, seconds),
            "TIC-1.SP": pv.copy(),  # in MAN the SP tracks the PV
            "TIC-1.MODE": np.zeros(seconds),  # MAN
        }
        self.reads: Counter[tuple[str, str]] = Counter()

    async def history_chunks(
        self, tag: str, start: datetime, end: datetime, chunk_s: float
    ) -> AsyncIterator[Samples]:
        values = self.values[tag]
        a = int((start - START).total_seconds())
        final = min(int((end - START).total_seconds()), values.size - 1)
        while a <= final:
            b = min(a + int(chunk_s), final + 1)
            stamps = as_datetime64(START) + np.arange(a, b) * np.timedelta64(1_000_000, "us")
            yield Samples(stamps, values[a:b], np.ones(b - a, dtype=bool))
            a = b

    async def compression(self, tag: str) -> CompressionInfo:
        self.reads["compression", tag] += 1
        return CompressionInfo(False, 0.0, 0.0)

    async def meta(self, tag: str) -> TagMeta:
        self.reads["meta", tag] += 1
        return TagMeta((0.0, 100.0), "%")


async def _discover(h: _Historian, seconds: int, out: Path, chunk_s: float) -> dict[str, Any]:
    end = START + timedelta(seconds=seconds - 1)
    async with asyncio.timeout(120):
        doc: dict[str, Any] = await discover(_plan(), h, START, end, out, chunk_s=chunk_s)  # type: ignore[arg-type]  # duck-typed: the client's history reads
    return doc


@pytest.mark.asyncio
async def test_each_tags_settings_are_read_once_per_discovery(tmp_path: Path) -> None:
    """Four hours read in chunks of an hour, then its episodes read again for the fit:
    each tag's compression settings and units read once in all (they were read for
    every chunk and every episode fitted: 4 + 20 times a tag)."""
    seconds = 4 * 3600
    h = _Historian(seconds, 600, seed=1)
    doc = await _discover(h, seconds, tmp_path, chunk_s=3600.0)
    [pair] = doc["pairs"]
    assert len(pair["kept"]) == h.moves == 22, pair["refused"]
    assert len(pair["kept"]) > MAX_SEGMENTS  # the fit read 20 episodes again
    tags = _plan().recorded_tags()
    assert dict(h.reads) == {(what, tag): 1 for what in ("compression", "meta") for tag in tags}


@pytest.mark.asyncio
async def test_the_excitation_figures_are_of_the_episodes_fitted(tmp_path: Path) -> None:
    """Forty episodes kept, one fit takes twenty: the excitation's moves and its
    Cramér-Rao bound are of those twenty, so the bound is the fit's own interval's
    (within 20 %); of all forty it was √2 narrower than any the fit could give."""
    seconds = 42 * 600
    h = _Historian(seconds, 600, seed=2)
    doc = await _discover(h, seconds, tmp_path, chunk_s=50_000.0)
    [pair] = doc["pairs"]
    assert len(pair["kept"]) == h.moves == 40, pair["refused"]
    assert pair["fitted_over"].startswith(f"the {MAX_SEGMENTS} longest of its 40 episodes")
    x, m = pair["excitation"], pair["model"]
    assert (x["episodes"], x["moves"]) == (MAX_SEGMENTS, MAX_SEGMENTS)
    assert abs(m["gain"] / GAIN - 1.0) < 0.05
    ratio = x["gain_ci95_rel_bound"] / m["gain_ci95_rel"]
    assert 0.8 < ratio <= 1.2, ratio


def test_what_a_pair_needs_says_its_figures_are_of_the_episodes_one_fit_takes() -> None:
    """Thirty episodes of one OP move of 0.02 % (a PV effect of 0.3 noise SDs), twenty
    fitted: short of ±10 % in gain, and the sentence says it is of those twenty of the
    window's thirty, not of the window (with no more kept than fitted, of the window)."""
    settle = pd.Timedelta(seconds=203)
    starts = [pd.Timestamp(START) + k * pd.Timedelta(seconds=600) for k in range(30)]
    kept = [
        Episode("TIC-1.PV", "TIC-1.OP", t, t + 2 * settle, (Move(t + settle, 0.02, math.inf),),
                "open-loop")
        for t in starts
    ]  # fmt: skip
    model = {"type": "fopdt", "gain": GAIN, "deadtime_s": DEADTIME_S, "lag_s": LAG_S,
             "fit": {"noise_sd": NOISE}}  # fmt: skip
    fitted = fitted_episodes(kept)
    x = excitation(fitted, model, 1.0, "p.yaml", kept=len(kept))
    assert (x["episodes"], x["moves"]) == (MAX_SEGMENTS, MAX_SEGMENTS)
    assert x["gain_ci95_rel_bound"] > 0.10
    assert x["needs"].startswith(
        f"not identifiable from the {MAX_SEGMENTS} of this window's 30 episodes one fit takes"
    )
    alone = excitation(fitted, model, 1.0, "p.yaml", kept=MAX_SEGMENTS)
    assert alone["needs"].startswith("not identifiable from this window to ±10 % in gain")
