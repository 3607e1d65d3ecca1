"""The plan's variables: each MV with what it may do (envelope, signal) and the
dynamics its signal is timed from (prior, tuning), and each CV with its hard and soft
limits; the checks of one variable's own fields."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, model_validator

from agent.identify.models import ProcessModel
from agent.plan.fields import Finite, ModeName, NonNegative, Positive, Strict
from agent.signals.closed_loop import SignalTiming, closed_loop_timing
from agent.signals.schedule import MvEnvelope

__all__ = ["CvPlan", "MvPlan", "PriorPlan", "SignalPlan", "TuningPlan"]


class PriorPlan(Strict):
    """Prior dynamics, when known (from an earlier test or a process engineer)."""

    type: Literal["fopdt", "integrating"] = "fopdt"
    gain: Finite
    deadtime_s: NonNegative
    lag_s: NonNegative
    noise_sd: Positive | None = Field(
        default=None, description="expected PV noise, for the predicted gain interval"
    )
    pv: str | None = Field(
        default=None,
        description="the PV these dynamics are of (default the MV's own loop's PV)",
    )

    def model(self) -> ProcessModel:
        """As a :class:`ProcessModel`."""
        return ProcessModel(self.type, self.gain, self.deadtime_s, self.lag_s)


class TuningPlan(Strict):
    """A loop's controller, for timing a closed-loop test (how fast the PV follows its SP)."""

    kc: Positive = Field(
        description="controller gain, % OP per PV unit (a DCS's dimensionless gain × "
        "100 / PV span); its action is taken to oppose the process"
    )
    ti_s: NonNegative = Field(default=0.0, description="integral time, s (0: none)")
    td_s: NonNegative = Field(default=0.0, description="derivative time, s")


class SignalPlan(Strict):
    """The test signal of one MV."""

    kind: Literal["prbs", "gbn", "steps", "doublets"] = "prbs"
    amplitude: Positive
    periods: Annotated[int, Field(ge=2)] = 2
    seed: int = 0
    pv_margin: Positive | None = None


class MvPlan(Strict):
    """One MV: the node written, the loop's mode, the envelope and the signal."""

    tag: str
    write: Literal["OP", "SP"]
    mode: ModeName
    low: Finite
    high: Finite
    max_move: Positive
    min_hold_s: Positive
    signal: SignalPlan
    prior: PriorPlan | None = None
    tuning: TuningPlan | None = Field(
        default=None,
        description="the loop's tuning, for a closed-loop (SP) test: its steps are timed "
        "from the loop's own settling time",
    )

    @property
    def node(self) -> str:
        """The logical tag written: ``TAG.OP`` or ``TAG.SP``."""
        return f"{self.tag}.{self.write}"

    @model_validator(mode="after")
    def _consistent(self) -> MvPlan:
        if not self.low < self.high:
            raise ValueError(f"low {self.low:g} must be below high {self.high:g}")
        if self.write == "OP" and self.mode != "MAN":
            raise ValueError(
                f"an open-loop test writes the OP of a loop in MAN; {self.mode} writes the SP "
                "(a closed-loop test must not write an OP)"
            )
        if self.write == "SP" and self.mode != "AUTO":
            raise ValueError(f"a closed-loop test writes the SP of a loop in AUTO, not {self.mode}")
        a = self.signal.amplitude
        if 2.0 * a > self.high - self.low:
            raise ValueError(
                f"amplitude {a:g} cannot fit inside {self.low:g} .. {self.high:g} "
                f"(a swing of {2 * a:g})"
            )
        if self.signal.kind in ("prbs", "gbn") and 2.0 * a > self.max_move:
            raise ValueError(f"a ±{a:g} {self.signal.kind} swings {2 * a:g}, above max_move")
        if self.signal.kind == "doublets" and self.signal.pv_margin is None:
            raise ValueError("doublets need signal.pv_margin (the level excursion allowed)")
        if self.signal.kind != "steps" and self.prior is None:
            raise ValueError(f"a {self.signal.kind} is timed from the prior dynamics: give prior")
        if self.tuning is not None and self.write != "SP":
            raise ValueError("tuning times a closed-loop (SP) test; an open-loop test has none")
        return self

    def timing(self, scan_s: float) -> SignalTiming:
        """The dynamics the MV's signal is timed from: the prior's (open loop), the
        loop's under its tuning (closed loop), or one scan without a prior."""
        if self.prior is None:
            return SignalTiming(0.0, scan_s, "no prior: timed from the scan")
        if self.write == "OP":
            return SignalTiming(self.prior.deadtime_s, self.prior.lag_s)
        t = self.tuning
        if t is None:
            return closed_loop_timing(self.prior.model(), scan_s)
        return closed_loop_timing(self.prior.model(), scan_s, t.kc, t.ti_s, t.td_s)

    def envelope(self, scan_s: float, max_duration_s: float) -> MvEnvelope:
        """The envelope for signal design."""
        return MvEnvelope(
            self.low, self.high, self.max_move, self.min_hold_s, max_duration_s, scan_s
        )


class CvPlan(Strict):
    """A CV watched during the test: hard limits (outside them the test aborts and the
    MVs go back) and, optionally, soft limits inside them (beyond one, now or predicted
    one deadtime ahead, a designed move that would push it further is held or reversed
    instead; see :mod:`agent.run.kernel.relief`)."""

    tag: str
    low: Finite
    high: Finite
    soft_low: Finite | None = None
    soft_high: Finite | None = None

    @property
    def has_soft(self) -> bool:
        """Whether either side has a soft limit."""
        return self.soft_low is not None or self.soft_high is not None

    @model_validator(mode="after")
    def _ordered(self) -> CvPlan:
        if not self.low < self.high:
            raise ValueError(f"low {self.low:g} must be below high {self.high:g}")
        for name in ("soft_low", "soft_high"):
            v = getattr(self, name)
            if v is not None and not self.low < v < self.high:
                raise ValueError(
                    f"{name} {v:g} must lie inside the hard limits {self.low:g} .. {self.high:g}"
                )
        lo, hi = self.soft_low, self.soft_high
        if lo is not None and hi is not None and not lo < hi:
            raise ValueError(f"soft_low {lo:g} must be below soft_high {hi:g}")
        return self
