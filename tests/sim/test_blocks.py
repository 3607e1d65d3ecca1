"""Each block's sampled response against its analytic solution, fractional deadtime included."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.errors import SimulationError
from agent.sim.blocks import (
    Deadtime,
    Element,
    FirstOrderLag,
    Gain,
    Integrator,
    LeadLag,
    Path,
    SecondOrderLead,
)

DT = 1.0
N = 400


def sampled_step(elements: list[Element], dt: float = DT, n: int = N) -> np.ndarray:
    """Response at t = dt, 2dt, ... to a unit step applied at t = 0."""
    path = Path(elements, dt)
    return np.array([path.step(1.0) for _ in range(n)])


def analytic(
    step: Callable[[float], float], theta: float, dt: float = DT, n: int = N
) -> np.ndarray:
    """The continuous step response, delayed by theta, sampled at the left limit."""
    t = dt * np.arange(1, n + 1)
    return np.array([step(tk - theta) if tk - theta > 0 else 0.0 for tk in t])


@pytest.mark.parametrize("theta", [0.0, 3.0, 3.4, 7.999, 12.5])
def test_first_order_lag_with_deadtime_matches_analytic(theta: float) -> None:
    """K(1 - exp(-(t-θ)/τ)) to 1e-9, whole and fractional deadtimes alike."""
    k, tau = 2.5, 17.3
    got = sampled_step([Gain(k), Deadtime(theta), FirstOrderLag(tau)])
    want = analytic(lambda s: k * (1.0 - math.exp(-s / tau)), theta)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-9)


def test_pure_gain_is_immediate() -> None:
    """A gain answers K·u at the end of the step the input was applied in."""
    np.testing.assert_allclose(sampled_step([Gain(-3.0)], n=5), [-3.0] * 5, atol=0)


@pytest.mark.parametrize("theta", [0.0, 2.0, 2.6])
def test_pure_deadtime_delays_the_held_input(theta: float) -> None:
    """A delay alone shows u(t - θ): the step appears once t - θ has passed zero."""
    got = sampled_step([Deadtime(theta)], n=6)
    want = [1.0 if (k + 1) * DT - theta > 1e-12 else 0.0 for k in range(6)]
    np.testing.assert_allclose(got, want, atol=0)


@pytest.mark.parametrize(("lead", "lag"), [(5.0, 20.0), (40.0, 10.0), (-8.0, 12.0)])
def test_lead_lag_matches_analytic(lead: float, lag: float) -> None:
    """1 + (Tlead/Tlag - 1)·exp(-t/Tlag), inverse response for a negative lead."""
    got = sampled_step([LeadLag(lead, lag), Deadtime(1.25)])
    want = analytic(lambda s: 1.0 + (lead / lag - 1.0) * math.exp(-s / lag), 1.25)
    np.testing.assert_allclose(got, want, atol=1e-9)


def test_integrator_with_fractional_deadtime_ramps() -> None:
    """K·(t - θ) after the deadtime."""
    got = sampled_step([Integrator(0.01), Deadtime(4.7)])
    want = analytic(lambda s: 0.01 * s, 4.7)
    np.testing.assert_allclose(got, want, atol=1e-9)


@pytest.mark.parametrize(
    ("tau1", "tau2", "ta"),
    [(30.0, 8.0, 0.0), (30.0, 8.0, -12.0), (30.0, 8.0, 45.0), (20.0, 19.0, 5.0)],
)
def test_second_order_with_lead_matches_analytic(tau1: float, tau2: float, ta: float) -> None:
    """Inverse response (Ta < 0), overshoot (Ta > τ1) and plain second order."""
    k, theta = 1.7, 6.3
    got = sampled_step([Gain(k), SecondOrderLead(tau1, tau2, ta), Deadtime(theta)])

    def step(s: float) -> float:
        c1 = (ta - tau1) / (tau1 - tau2)
        c2 = (ta - tau2) / (tau1 - tau2)
        return k * (1.0 + c1 * math.exp(-s / tau1) - c2 * math.exp(-s / tau2))

    np.testing.assert_allclose(got, analytic(step, theta), atol=1e-9)


def test_inverse_response_first_moves_the_wrong_way() -> None:
    """With Ta < 0 the output dips below zero before settling at +K."""
    y = sampled_step([Gain(1.0), SecondOrderLead(30.0, 8.0, -12.0)])
    assert y.min() < -0.1
    assert y[-1] == pytest.approx(1.0, abs=1e-5)


def test_two_lags_in_series_equal_second_order() -> None:
    """Elements multiply out: two lags are the second-order element with no lead."""
    a = sampled_step([FirstOrderLag(30.0), FirstOrderLag(8.0), Deadtime(2.2)])
    b = sampled_step([SecondOrderLead(30.0, 8.0, 0.0), Deadtime(2.2)])
    np.testing.assert_allclose(a, b, atol=1e-9)


@settings(max_examples=40, deadline=None)
@given(
    theta=st.floats(0.0, 20.0),
    tau=st.floats(0.5, 60.0),
    dt=st.sampled_from([0.5, 1.0, 2.0]),
    seed=st.integers(0, 2**32 - 1),
)
def test_any_held_input_is_the_sum_of_step_responses(
    theta: float, tau: float, dt: float, seed: int
) -> None:
    """For a random ZOH input, the output is the superposition of delayed step responses."""
    rng = np.random.default_rng(seed)
    u = rng.normal(size=60)
    path = Path([Gain(1.3), Deadtime(theta), FirstOrderLag(tau)], dt)
    got = np.array([path.step(float(x)) for x in u])
    du = np.diff(np.concatenate([[0.0], u]))
    t = dt * np.arange(1, len(u) + 1)
    want = np.zeros(len(u))
    for j, d in enumerate(du):
        s = t - j * dt - theta
        want += d * 1.3 * np.where(s > 0, 1.0 - np.exp(-np.clip(s, 0, None) / tau), 0.0)
    np.testing.assert_allclose(got, want, atol=1e-9)


def test_reset_returns_to_equilibrium() -> None:
    """After reset the path holds zero output for zero input."""
    path = Path([Gain(2.0), Deadtime(3.5), FirstOrderLag(5.0)], DT)
    for _ in range(20):
        path.step(1.0)
    path.reset()
    assert [path.step(0.0) for _ in range(10)] == [0.0] * 10


def test_gain_property_reports_steady_state_and_integrating() -> None:
    """Self-regulating paths report K; integrating ones report infinity."""
    assert Path([Gain(2.0), FirstOrderLag(5.0)], DT).gain == pytest.approx(2.0)
    assert math.isinf(Path([Integrator(0.1)], DT).gain)


@pytest.mark.parametrize(
    "element", [FirstOrderLag(0.0), FirstOrderLag(-1.0), Deadtime(-0.5), LeadLag(1.0, 0.0)]
)
def test_unphysical_elements_are_refused(element: Element) -> None:
    """A non-positive lag or a negative deadtime is an error, not a silent simulation."""
    with pytest.raises(SimulationError, match="must be"):
        Path([element], DT)
