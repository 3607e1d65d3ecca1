"""The YAML description of a simulated plant, validated with clear errors.

A plant file (``config/plants/*.yaml``) declares:

- ``disturbances``: named external inputs (feed rate, steam demand) with a base value;
- ``signals``: process variables, each a base value plus the sum of *paths* from other
  signals, disturbances or valve positions (``TAG.valve``); a path is a chain of
  elements (``gain``, ``lag_s``, ``deadtime_s``, ``leadlag``, ``integrator_per_s``,
  ``second_order``), see :mod:`agent.sim.blocks`;
- ``loops``: PID controllers (TIC-101, ...) measuring a signal and driving a valve or,
  in cascade, a secondary's SP;
- ``indicators``: measured signals without a controller (FI-102);
- ``true_models``: the models a step test should find, in a form tests read;
- ``expected``: other facts a test can check (an oscillation's period);
- ``routine``: routine operation, the plant moving by itself (see :mod:`agent.sim.routine`).

All times are seconds; values are in the tag's engineering units.
"""

from __future__ import annotations

from datetime import UTC, datetime
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from agent.errors import PlantFileError
from agent.sim.blocks import (
    Deadtime,
    Element,
    FirstOrderLag,
    Gain,
    Integrator,
    LeadLag,
    SecondOrderLead,
)
from agent.sim.compression import CompressionSpec
from agent.sim.measurement import MeasurementSpec
from agent.sim.pid import Action, Mode, PidTuning
from agent.sim.routine import RoutineDef
from agent.sim.valve import ValveSpec
from agent.yamlfile import load_model, parse_model

__all__ = [
    "IndicatorDef",
    "LoopDef",
    "PlantFile",
    "TrueModel",
    "load_plant_file",
    "parse_plant",
]

PositiveS = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
NonNegative = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]
Finite = Annotated[float, Field(allow_inf_nan=False)]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class LeadLagDef(_Strict):
    lead_s: Finite
    lag_s: PositiveS


class SecondOrderDef(_Strict):
    tau1_s: PositiveS
    tau2_s: PositiveS
    lead_s: Finite = 0.0

    @model_validator(mode="after")
    def _ordered(self) -> SecondOrderDef:
        if self.tau2_s > self.tau1_s:
            raise ValueError("tau1_s must be the larger time constant (tau1_s >= tau2_s)")
        return self


class ElementDef(_Strict):
    """One element of a path; exactly one key is set."""

    gain: Finite | None = None
    lag_s: PositiveS | None = None
    deadtime_s: NonNegative | None = None
    leadlag: LeadLagDef | None = None
    integrator_per_s: Finite | None = None
    second_order: SecondOrderDef | None = None

    @model_validator(mode="after")
    def _one_key(self) -> ElementDef:
        given = [k for k, v in self.__dict__.items() if v is not None]
        if len(given) != 1:
            raise ValueError(
                "an element has exactly one of gain, lag_s, deadtime_s, leadlag, "
                f"integrator_per_s, second_order (got {given or 'none'})"
            )
        return self

    def build(self) -> Element:
        """The block this element describes."""
        if self.gain is not None:
            return Gain(self.gain)
        if self.lag_s is not None:
            return FirstOrderLag(self.lag_s)
        if self.deadtime_s is not None:
            return Deadtime(self.deadtime_s)
        if self.leadlag is not None:
            return LeadLag(self.leadlag.lead_s, self.leadlag.lag_s)
        if self.integrator_per_s is not None:
            return Integrator(self.integrator_per_s)
        assert self.second_order is not None  # _one_key guarantees one is set
        so = self.second_order
        return SecondOrderLead(so.tau1_s, so.tau2_s, so.lead_s)


class PathDef(_Strict):
    """A path into a signal from ``source`` (a signal, disturbance or ``TAG.valve``)."""

    source: str = Field(alias="from")
    elements: list[ElementDef] = Field(min_length=1)

    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=True)


class SignalDef(_Strict):
    name: str
    base: Finite
    paths: list[PathDef] = Field(default_factory=list)


class DisturbanceDef(_Strict):
    name: str
    base: Finite
    units: str = ""


class HistorianDef(_Strict):
    """Historian compression of a tag (PI-like); off unless ``compressing`` is true."""

    compressing: bool = False
    exc_dev: NonNegative = 0.0
    comp_dev: NonNegative = 0.0

    def spec(self) -> CompressionSpec:
        """As a :class:`CompressionSpec`."""
        return CompressionSpec(self.compressing, self.exc_dev, self.comp_dev)


class MeasurementDef(_Strict):
    signal: str
    range: tuple[Finite, Finite]
    units: str
    noise_sd: NonNegative = 0.0
    drift_per_h: Finite = 0.0
    resolution: NonNegative = 0.0
    analyser_interval_s: NonNegative = 0.0
    analyser_delay_s: NonNegative = 0.0
    historian: HistorianDef = HistorianDef()

    @field_validator("range")
    @classmethod
    def _range(cls, v: tuple[float, float]) -> tuple[float, float]:
        if not v[0] < v[1]:
            raise ValueError(f"range low must be below high, got {list(v)}")
        return v

    def spec(self) -> MeasurementSpec:
        """As a :class:`MeasurementSpec`."""
        return MeasurementSpec(
            self.noise_sd,
            self.drift_per_h,
            self.resolution,
            self.analyser_interval_s,
            self.analyser_delay_s,
        )


class ValveDef(_Strict):
    positioner_lag_s: NonNegative = 0.0
    deadband_pct: NonNegative = 0.0
    slip_jump_pct: NonNegative = 0.0

    @model_validator(mode="after")
    def _j_below_s(self) -> ValveDef:
        if self.slip_jump_pct > self.deadband_pct:
            raise ValueError("slip_jump_pct (J) cannot exceed deadband_pct (S)")
        return self

    def spec(self) -> ValveSpec:
        """As a :class:`ValveSpec`."""
        return ValveSpec(self.positioner_lag_s, self.deadband_pct, self.slip_jump_pct)


class OutputDef(_Strict):
    """Where the OP goes: a valve, or the SP of a secondary loop (cascade)."""

    limits: tuple[Finite, Finite] = (0.0, 100.0)
    initial: Finite = 50.0
    valve: ValveDef | None = None
    cascade_to: str | None = None
    historian: HistorianDef = HistorianDef()

    @model_validator(mode="after")
    def _one_target(self) -> OutputDef:
        if (self.valve is None) == (self.cascade_to is None):
            raise ValueError("an output drives exactly one of valve or cascade_to")
        lo, hi = self.limits
        if not 0.0 <= lo < hi <= 100.0:
            raise ValueError(f"limits must satisfy 0 <= low < high <= 100 %, got {[lo, hi]}")
        if not lo <= self.initial <= hi:
            raise ValueError(f"initial {self.initial} % is outside the limits {[lo, hi]}")
        return self


class TuningDef(_Strict):
    kc: Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
    ti_s: NonNegative = 0.0
    td_s: NonNegative = 0.0

    def tuning(self) -> PidTuning:
        """As a :class:`PidTuning`."""
        return PidTuning(self.kc, self.ti_s, self.td_s)


class LoopDef(_Strict):
    tag: str
    description: str = ""
    pv: MeasurementDef
    op: OutputDef
    tuning: TuningDef
    action: Action
    mode: Literal["MAN", "AUTO", "CAS"] = "AUTO"
    sp_tracks_pv: bool = True
    sp: Finite | None = Field(
        default=None, description="initial SP when it is not the PV (a loop started off target)"
    )

    @model_validator(mode="after")
    def _sp_in_range(self) -> LoopDef:
        if self.sp is not None and not self.pv.range[0] <= self.sp <= self.pv.range[1]:
            raise ValueError(f"sp {self.sp} is outside the PV range {list(self.pv.range)}")
        return self

    @property
    def initial_mode(self) -> Mode:
        """The initial mode as a :class:`Mode`."""
        return Mode[self.mode]


class IndicatorDef(_Strict):
    tag: str
    description: str = ""
    pv: MeasurementDef


class TrueModel(_Strict):
    """A model a step test should find: PV tag against MV tag, with its conditions.

    ``gain`` is in PV units per MV unit; for ``integrating`` it is PV units per second
    per MV unit. ``lag2_s`` and ``lead_s`` describe second order with lead.
    """

    pv: str
    mv: str
    type: Literal["fopdt", "sopdt", "integrating"]
    gain: Finite
    deadtime_s: NonNegative
    lag_s: NonNegative = 0.0
    lag2_s: NonNegative = 0.0
    lead_s: Finite = 0.0
    conditions: dict[str, Literal["MAN", "AUTO", "CAS"]] = Field(default_factory=dict)
    tolerance: Annotated[float, Field(gt=0.0, lt=1.0)] = 0.05
    note: str = ""

    def elements(self) -> list[Element]:
        """The model as a chain of blocks, to simulate its response."""
        out: list[Element] = [Deadtime(self.deadtime_s)]
        if self.type == "integrating":
            out.append(Integrator(self.gain))
        else:
            out.append(Gain(self.gain))
        lags = sorted((x for x in (self.lag_s, self.lag2_s) if x > 0.0), reverse=True)
        if len(lags) == 2:
            out.append(SecondOrderLead(lags[0], lags[1], self.lead_s))
        elif len(lags) == 1:
            out.append(LeadLag(self.lead_s, lags[0]) if self.lead_s else FirstOrderLag(lags[0]))
        return out


class OscillationDef(_Strict):
    """An oscillation the plant shows as shipped (a sticky valve, a loop tuned too tight)."""

    tag: str
    period_s: PositiveS
    note: str = ""


class ExpectedDef(_Strict):
    oscillations: list[OscillationDef] = Field(default_factory=list)


class WatchdogDef(_Strict):
    """The DCS's watchdog of an advanced-control application (see agent.sim.watchdog)."""

    timeout_s: PositiveS = 60.0
    loops: list[str] = Field(min_length=1)


class PlantFile(_Strict):
    name: str
    description: str = ""
    dt_s: PositiveS = 1.0
    scan_s: PositiveS = 1.0
    seed: int = 0
    start: datetime = datetime(2026, 1, 1, tzinfo=UTC)
    disturbances: list[DisturbanceDef] = Field(default_factory=list)
    signals: list[SignalDef] = Field(default_factory=list)
    loops: list[LoopDef] = Field(default_factory=list)
    indicators: list[IndicatorDef] = Field(default_factory=list)
    true_models: list[TrueModel] = Field(default_factory=list)
    expected: ExpectedDef = ExpectedDef()
    watchdog: WatchdogDef | None = None
    routine: RoutineDef | None = None

    @field_validator("start")
    @classmethod
    def _aware(cls, v: datetime) -> datetime:
        if v.tzinfo is None:
            raise ValueError("start must carry a timezone (write it with Z for UTC)")
        return v.astimezone(UTC)

    @model_validator(mode="after")
    def _consistent(self) -> PlantFile:
        ratio = self.scan_s / self.dt_s
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ValueError(
                f"scan_s ({self.scan_s}) must be a whole multiple of dt_s ({self.dt_s})"
            )
        names: dict[str, str] = {}
        for kind, items in (
            ("disturbance", [d.name for d in self.disturbances]),
            ("signal", [s.name for s in self.signals]),
            ("valve", [f"{lp.tag}.valve" for lp in self.loops if lp.op.valve is not None]),
        ):
            for n in items:
                if n in names:
                    raise ValueError(f"name {n!r} is used twice ({names[n]} and {kind})")
                names[n] = kind
        tags = [lp.tag for lp in self.loops] + [i.tag for i in self.indicators]
        dup = {t for t in tags if tags.count(t) > 1}
        if dup:
            raise ValueError(f"tag(s) {sorted(dup)} defined twice")
        for s in self.signals:
            for p in s.paths:
                if p.source not in names:
                    raise ValueError(
                        f"signal {s.name!r} has a path from {p.source!r}, which is not a "
                        f"signal, disturbance or valve (known: {sorted(names)})"
                    )
        signal_names = {s.name for s in self.signals} | {d.name for d in self.disturbances}
        for m_tag, m in [(lp.tag, lp.pv) for lp in self.loops] + [
            (i.tag, i.pv) for i in self.indicators
        ]:
            if m.signal not in signal_names:
                raise ValueError(f"{m_tag} measures {m.signal!r}, which is not a signal")
        loops = {lp.tag: lp for lp in self.loops}
        targets: dict[str, str] = {}
        for lp in self.loops:
            tgt = lp.op.cascade_to
            if tgt is None:
                continue
            if tgt not in loops or tgt == lp.tag:
                raise ValueError(f"{lp.tag} cascades to {tgt!r}, which is not another loop")
            if tgt in targets:
                raise ValueError(f"{tgt} is the secondary of both {targets[tgt]} and {lp.tag}")
            if loops[tgt].op.cascade_to is not None:
                raise ValueError(f"{tgt} is a cascade secondary and a primary: one level only")
            targets[tgt] = lp.tag
        for lp in self.loops:
            if lp.mode == "CAS" and lp.tag not in targets:
                raise ValueError(f"{lp.tag} starts in CAS but no loop cascades to it")
        for tm in self.true_models:
            for tag in tm.conditions:
                if tag not in loops:
                    raise ValueError(f"true model condition names {tag!r}, which is not a loop")
        for tag in self.watchdog.loops if self.watchdog else []:
            if tag not in loops:
                raise ValueError(f"the watchdog names {tag!r}, which is not a loop")
        return self

    def without_noise(self) -> PlantFile:
        """A copy with every instrument's noise and drift removed (for exact checks)."""

        def quiet(m: MeasurementDef) -> MeasurementDef:
            return m.model_copy(update={"noise_sd": 0.0, "drift_per_h": 0.0, "resolution": 0.0})

        loops = [lp.model_copy(update={"pv": quiet(lp.pv)}) for lp in self.loops]
        inds = [i.model_copy(update={"pv": quiet(i.pv)}) for i in self.indicators]
        return self.model_copy(update={"loops": loops, "indicators": inds})


def parse_plant(data: Any, source: str = "<plant>") -> PlantFile:
    """Validate a plant description already loaded from YAML.

    Raises
    ------
    PlantFileError
        Naming the first bad field, its value and why.
    """
    return parse_model(data, PlantFile, PlantFileError, source, "a plant file")


def load_plant_file(path: Path | str) -> PlantFile:
    """Read and validate a plant file (``config/plants/*.yaml``).

    Raises
    ------
    PlantFileError
        When the file is missing, is not YAML, or does not describe a valid plant.
    """
    return load_model(path, PlantFile, PlantFileError, "a plant file")
