"""The DCS PID: modes, bumpless transfer, anti-windup, action and SP tracking."""

from __future__ import annotations

import pytest

from agent.sim.pid import Action, Mode, PidController, PidTuning


def make(mode: Mode = Mode.AUTO, action: Action = Action.REVERSE, **kw: float) -> PidController:
    tuning = PidTuning(kw.pop("kc", 1.0), kw.pop("ti_s", 10.0), kw.pop("td_s", 0.0))
    return PidController(
        tuning,
        action,
        pv_range=(0.0, 200.0),
        op_limits=(0.0, 100.0),
        dt_s=1.0,
        mode=mode,
        pv=100.0,
        op=50.0,
    )


def test_man_holds_the_output_and_tracks_the_pv() -> None:
    """In MAN the OP is the operator's and the SP follows the PV."""
    pid = make(Mode.MAN)
    for pv in (100.0, 104.0, 97.0):
        assert pid.update(pv) == 50.0
        assert pid.sp == pv


def test_auto_proportional_kick_and_integral_ramp() -> None:
    """A 2 % error gives Kc·e at once, then Kc·e·dt/Ti per scan (reverse action)."""
    pid = make(kc=2.0, ti_s=10.0)
    pid.sp = 104.0  # 2 % of the 200-unit span above the PV
    first = pid.update(100.0)
    assert first == pytest.approx(50.0 + 2.0 * (2.0 + 0.1 * 2.0))
    second = pid.update(100.0)
    assert second - first == pytest.approx(2.0 * 0.1 * 2.0)


def test_direct_action_moves_the_other_way() -> None:
    """Direct action raises the OP when the PV is above the SP."""
    pid = make(action=Action.DIRECT, kc=1.0, ti_s=0.0)
    pid.update(100.0)
    assert pid.update(110.0) == pytest.approx(55.0)


def test_derivative_acts_on_pv_only() -> None:
    """A SP change gives no derivative kick; a PV change does."""
    pid = make(kc=1.0, ti_s=0.0, td_s=5.0)
    pid.update(100.0)
    pid.update(100.0)
    pid.sp = 110.0
    assert pid.update(100.0) == pytest.approx(55.0)  # proportional kick only
    op = pid.update(102.0)  # PV up 1 %: P -1, D -5·(1 - 0)
    assert op == pytest.approx(55.0 - 1.0 - 5.0)


def test_man_to_auto_is_bumpless() -> None:
    """Switching to AUTO with the SP tracking the PV does not move the OP."""
    pid = make(Mode.MAN)
    for pv in (100.0, 103.0, 101.0):
        pid.update(pv)
    pid.mode = Mode.AUTO
    assert pid.update(101.0) == pytest.approx(50.0)


def test_retuning_is_bumpless() -> None:
    """A change of gain with no error present does not move the OP."""
    pid = make()
    pid.update(100.0)
    pid.tuning = PidTuning(5.0, 3.0, 0.0)
    assert pid.update(100.0) == pytest.approx(50.0)


def test_output_clamps_and_does_not_wind_up() -> None:
    """Held at a limit the OP leaves it on the first scan the error reverses."""
    pid = make(kc=1.0, ti_s=2.0)
    pid.sp = 200.0
    for _ in range(500):
        pid.update(100.0)
    assert pid.op == 100.0
    pid.sp = 50.0
    assert pid.update(100.0) < 100.0


def test_bad_pv_holds_the_output() -> None:
    """A NaN PV (bad quality) freezes the controller output."""
    pid = make(kc=1.0)
    pid.sp = 120.0
    op = pid.update(100.0)
    assert pid.update(float("nan")) == op


def test_cascade_secondary_uses_remote_sp() -> None:
    """In CAS the SP is the primary's request."""
    pid = make(Mode.CAS)
    pid.update(100.0, remote_sp=130.0)
    assert pid.sp == 130.0
