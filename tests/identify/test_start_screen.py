"""The ARX start's screen of the delays leaves its answer as it was, to the last bit."""

from __future__ import annotations

import numpy as np
import pytest

from agent.identify import ModelType, ProcessModel, start
from agent.identify.start import _arx_init, _screened

from .signals import prbs


def _records() -> list[tuple[str, np.ndarray, np.ndarray]]:
    """Targets and MV deviations the start meets: noisy and exact first and second
    orders, a periodic PRBS (minima one period apart), an integrating target, a
    record whose MV holds still over most delays' windows, and a PV that never moved."""
    rng = np.random.default_rng(4)
    out = []
    for k in range(12):
        n = int(rng.integers(60, 900))
        hold = int(rng.integers(3, 30))
        u = np.repeat(rng.choice([-1.0, 1.0], size=n // hold + 1), hold)[:n]
        u[: int(rng.integers(1, 40))] = 0.0
        kind: ModelType = "sopdt" if k % 2 else "fopdt"
        m = ProcessModel(
            kind,
            rng.uniform(-3, 3),
            rng.uniform(0, 30),
            rng.uniform(1, 60),
            rng.uniform(0.5, 5) if kind == "sopdt" else 0.0,
        )
        noise = (0.0, 1e-3, 0.05, 0.5)[k % 4]
        y = 50.0 + m.simulate(u, 1.0) + rng.normal(0.0, noise, n)
        out.append((f"{kind}-{k}", y, u))
    u = prbs(500, 4, 1.0, nbits=5)
    out.append(("prbs", 20.0 + ProcessModel("fopdt", 1.0, 7.0, 5.0).simulate(u, 1.0), u))
    u = np.zeros(400)
    u[380:] = 1.0
    out.append(("late-move", 3.0 + ProcessModel("fopdt", 2.0, 2.0, 4.0).simulate(u, 1.0), u))
    y = 10.0 + np.cumsum(ProcessModel("fopdt", 0.1, 4.0, 6.0).simulate(u, 1.0))
    out.append(("integrating", np.concatenate([[0.0], np.diff(y)]), u))
    out.append(("flat", np.full(300, 7.0), np.r_[np.zeros(100), np.ones(200)]))
    return out


@pytest.mark.parametrize(
    ("name", "y", "u"), _records(), ids=lambda v: v if isinstance(v, str) else ""
)
def test_the_screened_start_is_the_full_scans(
    name: str, y: np.ndarray, u: np.ndarray, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The delay, lag and whole delay found with the screen are those every delay's
    regression finds; the screen left most delays out, except where the MV held still
    over most delays' equations (their normal equations singular: all regressed)."""
    d_max = len(y) // 2
    fast = _arx_init(y, [u], 0, [0], 1.0, d_max)
    kept = _screened(y, u, range(d_max + 1))
    monkeypatch.setattr(start, "SCREEN_ROWS", 0)
    slow = _arx_init(y, [u], 0, [0], 1.0, d_max)
    assert fast == slow
    assert fast[2] in kept
    if name not in ("flat", "late-move", "integrating"):
        assert len(kept) < d_max / 3
