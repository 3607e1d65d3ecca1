"""PID controller as a DCS has it: modes, bumpless transfer, limits, velocity form.

The algorithm is the velocity (incremental) form most DCSs use (King, ch. 3): each scan
adds ``ΔOP = Kc·[Δe + (dt/Ti)·e − (Td/dt)·Δ²PV]`` to the output, with proportional and
integral action on the error and derivative action on the PV. Error and PV are in % of
the PV range (``Kc`` is dimensionless, %OP per %PV), OP in % (0-100 by default).

Because the output is accumulated, clamping it at its limits is the anti-windup, and a
change of mode or tuning never bumps the output.

Modes (``Mode``): MAN — the OP is the operator's; AUTO — the controller moves the OP
towards its local SP; CAS — as AUTO with the SP taken from a primary controller's OP.
The DCS rule: the OP is writable only in MAN, the SP only in AUTO. In MAN the SP tracks
the PV when ``sp_tracks_pv`` is set, so going to AUTO starts with no error.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

__all__ = ["Action", "Mode", "PidController", "PidTuning"]


class Mode(enum.IntEnum):
    """Controller mode as served in ``TAG.MODE`` (Int32 with EnumStrings)."""

    MAN = 0
    AUTO = 1
    CAS = 2


class Action(enum.StrEnum):
    """Controller action. *Reverse*: the OP falls when the PV rises (use with Kp > 0)."""

    REVERSE = "reverse"
    DIRECT = "direct"


@dataclass(frozen=True)
class PidTuning:
    """Tuning of one controller.

    Attributes
    ----------
    kc
        Controller gain, %OP per %PV (dimensionless, > 0).
    ti_s
        Integral time, s; ``0`` for no integral action.
    td_s
        Derivative time, s; ``0`` for none.
    """

    kc: float
    ti_s: float = 0.0
    td_s: float = 0.0


class PidController:
    """One DCS PID block.

    Parameters
    ----------
    tuning
        Gain, integral and derivative times.
    action
        Reverse or direct.
    pv_range
        ``(low, high)`` of the PV in engineering units; the error is scaled by its span.
    op_limits
        ``(low, high)`` clamp of the OP, %.
    dt_s
        Execution interval, s.
    mode
        Initial mode.
    pv, op
        Initial PV (engineering units) and OP (%); the SP starts at the PV.
    sp_tracks_pv
        In MAN, keep the SP equal to the PV.
    """

    def __init__(
        self,
        tuning: PidTuning,
        action: Action,
        pv_range: tuple[float, float],
        op_limits: tuple[float, float],
        dt_s: float,
        mode: Mode,
        pv: float,
        op: float,
        sp_tracks_pv: bool = True,
    ) -> None:
        self.tuning = tuning
        self.action = action
        self.pv_range = pv_range
        self.op_limits = op_limits
        self.dt_s = dt_s
        self.mode = mode
        self.sp_tracks_pv = sp_tracks_pv
        self.pv = pv
        self.sp = pv
        self.op = op
        self._span = pv_range[1] - pv_range[0]
        e = self._error(pv)
        self._e1 = e
        self._p1 = self._pct(pv)
        self._p2 = self._p1

    def _pct(self, pv: float) -> float:
        return 100.0 * (pv - self.pv_range[0]) / self._span

    def _error(self, pv: float) -> float:
        e = 100.0 * (self.sp - pv) / self._span
        return e if self.action is Action.REVERSE else -e

    def clamp(self, op: float) -> float:
        """Clip an output to the OP limits."""
        lo, hi = self.op_limits
        return min(hi, max(lo, op))

    def update(self, pv: float, remote_sp: float | None = None) -> float:
        """Execute one scan.

        Parameters
        ----------
        pv
            Measured PV, engineering units (NaN when the measurement is bad: the
            output is then held, as a DCS does on bad PV).
        remote_sp
            The SP from a primary controller, used in CAS.

        Returns
        -------
        float
            The new OP, %.
        """
        if math.isnan(pv):
            return self.op
        if self.mode is Mode.CAS and remote_sp is not None:
            self.sp = remote_sp
        elif self.mode is Mode.MAN and self.sp_tracks_pv:
            self.sp = pv
        e = self._error(pv)
        p = self._pct(pv)
        if self.mode is not Mode.MAN:
            t = self.tuning
            sign = 1.0 if self.action is Action.REVERSE else -1.0
            delta = e - self._e1
            if t.ti_s > 0.0:
                delta += self.dt_s / t.ti_s * e
            if t.td_s > 0.0:
                delta -= sign * t.td_s / self.dt_s * (p - 2.0 * self._p1 + self._p2)
            self.op = self.clamp(self.op + t.kc * delta)
        self._e1, self._p2, self._p1 = e, self._p1, p
        self.pv = pv
        return self.op

    def track_output(self, op: float) -> None:
        """Initialise the OP from outside (a cascade primary whose secondary is not in CAS)."""
        self.op = self.clamp(op)
