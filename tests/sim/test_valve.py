"""Valve shapes: perfect, hysteresis (King Fig. 2.15), stiction (Figs. 2.14, 2.16)."""

from __future__ import annotations

import numpy as np
import pytest

from agent.sim.valve import Valve, ValveSpec


def sweep(spec: ValveSpec, demand: np.ndarray) -> np.ndarray:
    valve = Valve(spec, 1.0, float(demand[0]))
    return np.array([valve.step(float(d)) for d in demand])


TRIANGLE = np.concatenate(
    [np.linspace(50, 60, 101), np.linspace(60, 40, 201), np.linspace(40, 60, 201)]
)


def test_perfect_valve_follows_the_demand() -> None:
    """S = 0 and no positioner lag: the position is the demand."""
    np.testing.assert_allclose(sweep(ValveSpec(), TRIANGLE), TRIANGLE)


def test_positioner_is_an_exact_first_order_lag() -> None:
    """A 10 % demand step settles as 1 - exp(-t/τ)."""
    pos = sweep(ValveSpec(positioner_lag_s=4.0), np.array([50.0] + [60.0] * 20))
    want = 50.0 + 10.0 * (1.0 - np.exp(-np.arange(0, 21) / 4.0))
    want[0] = 50.0
    np.testing.assert_allclose(pos, want, atol=1e-12)


def test_hysteresis_lags_by_half_the_deadband_with_no_jump() -> None:
    """J = 0: the position trails the demand by S/2 and reverses only after S of travel."""
    s = 4.0
    pos = sweep(ValveSpec(deadband_pct=s), TRIANGLE)
    steps = np.abs(np.diff(pos))
    assert steps.max() <= 0.1 + 1e-9  # never jumps more than the demand moved
    going_down = (TRIANGLE[1:] < TRIANGLE[:-1]) & (pos[1:] < pos[:-1])
    gap = TRIANGLE[1:][going_down] - pos[1:][going_down]
    np.testing.assert_allclose(gap, -s / 2.0, atol=1e-9)
    # After the turn at 60 % the valve holds until the demand has come back S.
    turn = 100
    held = pos[turn : turn + 30]
    assert np.ptp(held[: int(s / 0.1) - 1]) == pytest.approx(0.0, abs=1e-9)


def test_stiction_sticks_then_jumps_by_the_slip() -> None:
    """0 < J < S: after a reversal the valve holds, then jumps by about J."""
    spec = ValveSpec(deadband_pct=5.0, slip_jump_pct=2.0)
    pos = sweep(spec, TRIANGLE)
    jumps = np.abs(np.diff(pos))
    big = jumps[jumps > 0.5]
    assert len(big) >= 2
    np.testing.assert_allclose(big, 2.0 + 0.1, atol=0.11)


def test_stick_slip_in_one_direction_after_a_stop() -> None:
    """J = S: a valve at rest moves only after J of demand, then jumps to the demand."""
    spec = ValveSpec(deadband_pct=3.0, slip_jump_pct=3.0)
    demand = np.concatenate([[50.0] * 5, np.linspace(50.0, 55.0, 51)])
    pos = sweep(spec, demand)
    first_move = int(np.argmax(pos != 50.0))
    assert demand[first_move] - 50.0 > 3.0
    assert pos[first_move] == pytest.approx(demand[first_move])


def test_position_stays_within_travel() -> None:
    """Demands outside 0-100 % leave the valve at its stops."""
    pos = sweep(ValveSpec(), np.array([50.0, 120.0, -20.0]))
    assert pos.tolist() == [50.0, 100.0, 0.0]
