"""Control valve: positioner lag, then stiction and hysteresis (Choudhury's model).

The stiction model is the two-parameter data-driven model of Choudhury, Thornhill and
Shah (2005), "Modelling valve stiction", *Control Engineering Practice* 13, 641-658:

- ``deadband_pct`` is their ``S`` (deadband plus stickband, % of travel);
- ``slip_jump_pct`` is their ``J`` (the jump when the valve breaks free, % of travel).

``J = 0`` gives pure hysteresis (backlash, King Fig. 2.15); ``J = S`` pure stick-slip
(Fig. 2.16); ``0 < J < S`` the usual sticky valve (Fig. 2.14). ``S = 0`` is a
perfect valve. Positions are in % of travel, 0-100.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["Valve", "ValveSpec"]


@dataclass(frozen=True)
class ValveSpec:
    """Static description of a valve.

    Attributes
    ----------
    positioner_lag_s
        First-order lag of the positioner, s (0 for none).
    deadband_pct
        Choudhury's ``S``, % of travel.
    slip_jump_pct
        Choudhury's ``J``, % of travel (``0 ≤ J ≤ S``).
    """

    positioner_lag_s: float = 0.0
    deadband_pct: float = 0.0
    slip_jump_pct: float = 0.0


class Valve:
    """Stateful valve stepped at a fixed interval.

    Parameters
    ----------
    spec
        The valve's description.
    dt_s
        Step, s.
    position_pct
        Initial position (and initial demand), % of travel.
    """

    def __init__(self, spec: ValveSpec, dt_s: float, position_pct: float) -> None:
        self.spec = spec
        self._a = math.exp(-dt_s / spec.positioner_lag_s) if spec.positioner_lag_s > 0 else 0.0
        self._x = position_pct  # positioner output (stem force demand)
        self._x_prev = position_pct
        self._v_prev = 0.0
        self._x_stuck = position_pct
        self._stuck = True
        self._dir_before_stick = 0.0
        self.position = position_pct

    def step(self, demand_pct: float) -> float:
        """Advance one step with the controller output held at ``demand_pct``.

        Parameters
        ----------
        demand_pct
            Controller output, % of travel.

        Returns
        -------
        float
            Valve position at the end of the step, % of travel, clipped to 0-100.
        """
        # Positioner: exact first-order response to a held demand.
        x = self._a * self._x + (1.0 - self._a) * demand_pct
        self._x = x
        s, j = self.spec.deadband_pct, self.spec.slip_jump_pct
        if s <= 0.0:
            y = x
        else:
            v = x - self._x_prev
            reversed_ = self._v_prev != 0.0 and math.copysign(1.0, v) != math.copysign(
                1.0, self._v_prev
            )
            if (v == 0.0 or reversed_) and not self._stuck:
                # The valve stops (or turns round): it sticks where the demand was.
                self._stuck = True
                self._x_stuck = self._x_prev
                self._dir_before_stick = math.copysign(1.0, self._v_prev) if self._v_prev else 0.0
            y = self.position
            if v != 0.0:
                direction = math.copysign(1.0, v)
                if self._stuck:
                    moved = abs(x - self._x_stuck)
                    if self._dir_before_stick == 0.0:
                        # At rest from the start, the demand centred in the band: it must
                        # cross half the deadband and the stickband, then jumps by J.
                        threshold = (s + j) / 2.0
                    elif direction == self._dir_before_stick:
                        threshold = j
                    else:
                        threshold = s
                    if moved > threshold:
                        self._stuck = False
                        y = x - direction * (s - j) / 2.0
                else:
                    y = x - direction * (s - j) / 2.0
                self._v_prev = v
        self._x_prev = x
        self.position = min(100.0, max(0.0, y))
        return self.position
