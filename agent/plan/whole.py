"""The test plan an operator approves: what may move, how far, and what is watched.

A plan (``config/plans/*.yaml``) names the server, the tag map and the DCS's mode
numbers, each MV with its envelope and signal, the CVs with hard limits, the DVs to
record, the scan, the longest test and the checks' settings. It is validated with one
message per bad field (name, value, why), including combinations no engineer should
approve: inverted limits, an amplitude that cannot fit, a hold shorter than the scan, a
closed-loop test that writes an OP, an open-loop test that writes an SP.

Tag convention: a logical tag ``TAG.PARAM`` maps to the string NodeId ``TAG.PARAM`` in
the plan's namespace URI unless the tag map says otherwise.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationInfo, field_validator, model_validator

from agent.dcs.loops import (
    DEFAULT_MODE_NUMBERS,
    FF_MODE_BITS,
    LOOP_PARAMS,
    Loop,
    LoopMap,
    ModeCoding,
)
from agent.errors import PlanError
from agent.identify.models import ProcessModel
from agent.signals.closed_loop import SignalTiming, closed_loop_timing
from agent.signals.schedule import MvEnvelope
from agent.yamlfile import load_model, parse_model

__all__ = [
    "REFIT_BOUNDS_S",
    "CvPlan",
    "HeartbeatPlan",
    "LoopPlan",
    "MvPlan",
    "Plan",
    "RunPlan",
    "StopPlan",
    "load_plan",
    "parse_plan",
]

Positive = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
NonNegative = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]
Finite = Annotated[float, Field(allow_inf_nan=False)]
ModeName = Literal["MAN", "AUTO", "CAS"]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class ServerPlan(_Strict):
    """Where the DCS is and how to talk to it (the password comes from settings).

    A username needs a secure policy: with policy None the password would cross the
    network in clear. Anonymous access (``username: null``) is the None policy's only
    login, for the loopback simulation.
    """

    endpoint: str = "opc.tcp://127.0.0.1:4840/stepagent/sim"
    namespace_uri: str = "urn:stepagent:sim"
    policy: Literal["Basic256Sha256", "Aes256Sha256RsaPss", "None"] = "Basic256Sha256"
    mode: Literal["Sign", "SignAndEncrypt", "None"] = "SignAndEncrypt"
    username: str | None = Field(default="operator", validate_default=True)
    server_certificate: Path | None = None
    trust_on_first_use: bool = False

    @field_validator("username")
    @classmethod
    def _no_password_in_clear(cls, username: str | None, info: ValidationInfo) -> str | None:
        # Only for the None/None pair: a mismatched pair is reported by _consistent.
        if username is not None and info.data.get("policy") == info.data.get("mode") == "None":
            raise ValueError(
                "a user logs in with a password, which policy None would send in clear; "
                "choose Basic256Sha256 or Aes256Sha256RsaPss, or username: null (anonymous)"
            )
        return username

    @model_validator(mode="after")
    def _consistent(self) -> ServerPlan:
        if (self.policy == "None") != (self.mode == "None"):
            raise ValueError("policy None goes with mode None, and only with it")
        if not self.endpoint.startswith("opc.tcp://"):
            raise ValueError(f"endpoint must be opc.tcp://..., got {self.endpoint!r}")
        return self


class PriorPlan(_Strict):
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


class TuningPlan(_Strict):
    """A loop's controller, for timing a closed-loop test (how fast the PV follows its SP)."""

    kc: Positive = Field(
        description="controller gain, % OP per PV unit (a DCS's dimensionless gain × "
        "100 / PV span); its action is taken to oppose the process"
    )
    ti_s: NonNegative = Field(default=0.0, description="integral time, s (0: none)")
    td_s: NonNegative = Field(default=0.0, description="derivative time, s")


class SignalPlan(_Strict):
    """The test signal of one MV."""

    kind: Literal["prbs", "gbn", "steps", "doublets"] = "prbs"
    amplitude: Positive
    periods: Annotated[int, Field(ge=2)] = 2
    seed: int = 0
    pv_margin: Positive | None = None


class MvPlan(_Strict):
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


class CvPlan(_Strict):
    """A CV watched during the test: hard limits (outside them the test aborts and the
    MVs go back) and, optionally, soft limits inside them (beyond one, now or predicted
    one deadtime ahead, a designed move that would push it further is held or reversed
    instead; see :mod:`agent.safety.relief`)."""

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


class ChecksPlan(_Strict):
    """Settings of the pre-test gate, with sensible defaults."""

    window_s: Positive | None = Field(
        default=None, description="steady-state and oscillation window; default the settling time"
    )
    lambda1: Annotated[float, Field(gt=0.0, le=1.0)] = 0.2
    lambda2: Annotated[float, Field(gt=0.0, le=1.0)] = 0.1
    lambda3: Annotated[float, Field(gt=0.0, le=1.0)] = 0.1
    r_steady: Positive = 2.0
    r_unsteady: Positive = 2.5
    regularity_limit: Positive = 1.0
    compression_unknown: Literal["WARN", "FAIL"] = "FAIL"
    cv_margin_fraction: Annotated[float, Field(ge=0.0, lt=0.5)] = 0.05
    max_bad_fraction: Annotated[float, Field(ge=0.0, le=1.0)] = 0.0


class HeartbeatPlan(_Strict):
    """The DCS watchdog the agent refreshes, so the DCS can shed it if the agent dies.

    Before arming it the agent makes sure nobody else has: with ``state_node`` it reads
    that node and refuses while it shows one of ``armed_states``; without, it refuses
    while the counter is not 0 (the agent writes 0 when it disarms).
    """

    node: str = Field(description="the counter written, e.g. WATCHDOG.COUNT")
    interval_s: Positive = 10.0
    state_node: str | None = Field(
        default=None, description="the watchdog's state, read before arming, e.g. WATCHDOG.STATE"
    )
    armed_states: list[int] = Field(
        default_factory=lambda: [1], description="values of state_node that mean armed"
    )


class ConnectionPlan(_Strict):
    """The OPC UA connection's own timing, fit for a plant network (asyncua's defaults —
    a health probe every second that gives up after one, a one-hour session — drop a
    slow but working link and let a write held in the network land an hour late)."""

    request_timeout_s: Positive = Field(
        default=10.0, description="how long one read or write waits for its answer, s"
    )
    probe_interval_s: Positive = Field(
        default=5.0,
        description="how often the connection's health probe reads the server, and how long "
        "it waits for the answer, s",
    )
    session_timeout_s: Annotated[float, Field(ge=1.0, le=3600.0)] = Field(
        default=60.0,
        description="the session timeout asked of the server, s: a write whose answer was "
        "lost counts as the agent's, and may still land, until its session has been idle "
        "this long",
    )


class RunPlan(_Strict):
    """What ends a run early, and how long the way back may take."""

    bad_scans: Annotated[int, Field(ge=1)] = Field(
        default=3, description="consecutive scans of Bad quality on an MV, CV or mode that abort"
    )
    frozen_s: Positive = Field(
        default=600.0, description="a CV that has not changed at all for this long aborts, s"
    )
    connection_lost_s: Positive = Field(
        default=30.0,
        description="a connection lost (or every scan read refused) for longer than this aborts, s",
    )
    return_timeout_s: Positive = Field(
        default=120.0, description="wall-clock bound of the return to the initial values, s"
    )
    baseline_s: NonNegative | None = Field(
        default=None,
        description=(
            "scans recorded before the first move, s (the state before the test, in the "
            "data and in the fit); default one settling time of the priors"
        ),
    )
    after_s: NonNegative | None = Field(
        default=None,
        description=(
            "scans recorded after a complete test's return, s (the last moves settling, "
            "in the data and in the fit); default one settling time of the priors"
        ),
    )
    ramp_return: bool = Field(
        default=True,
        description="return in steps of max_move one scan apart (else the steps back to back)",
    )
    heartbeat: HeartbeatPlan | None = None
    connection: ConnectionPlan = Field(default_factory=ConnectionPlan)


#: The default refit interval's bounds, s: a third of the priors' settling time, within
#: them (a refit's verdict is applied a minute after its data are taken).
REFIT_BOUNDS_S = (60.0, 300.0)


class StopPlan(_Strict):
    """When a test may end before its planned end: the models good enough.

    The run refits the data so far every ``refit_every_s`` of plant time
    (:meth:`Plan.refit_interval_s`); once every CV/MV pair's gain and dynamics are known
    to the relative 95 % half-widths asked (and the test has run ``min_duration_s`` and
    one full signal period, and the record holds one settling time of each pair), it
    ends DONE as after a complete test, ``ended: sufficient``. With ``count_return``
    (the default) "known" and "the record" are of what the test will leave once its MVs
    are back and the plant has settled, as the final fit sees it: the return is the
    last step of the test.
    """

    gain_ci95_rel: Annotated[float, Field(gt=0.0, le=1.0)] = Field(
        description="largest 95 % half-width of each gain, as a fraction of the gain"
    )
    dynamics_ci95_rel: Annotated[float, Field(gt=0.0, le=1.0)] = Field(
        default=0.25,
        description="largest 95 % half-width of each step response's shape, as a fraction "
        "of deadtime + lags (the grade's dynamics term)",
    )
    min_duration_s: NonNegative = Field(
        default=0.0, description="the test runs at least this long from its first move, s"
    )
    max_duration_s: Positive | None = Field(
        default=None,
        description="when the planned end comes and the target is not met, the test goes "
        "on (its signal repeated) up to this long in all, s, as the plan's max_duration_s "
        "counts (default: no extension)",
    )
    refit_every_s: Positive | None = Field(
        default=None,
        description="plant time between refits of the data so far, s (default: a third of "
        "the priors' settling time, within 1 .. 5 min; 5 min without a prior)",
    )
    count_return: bool = Field(
        default=True,
        description="judge the record the test will leave: the data so far, then each MV "
        "written as its OP back at its value before the test and the settle recorded "
        "after it (run.after_s), whose information is predicted from the current model "
        "(the Cramér-Rao bound) and whose length counts toward the settling-time rule; "
        "the return is counted on only for a pair whose present intervals are within "
        "twice the target (false: the data so far alone)",
    )


class LoopPlan(_Strict):
    """A loop that differs from the convention (PV, SP, OP and one MODE node).

    ``absent`` names the nodes it does not have (a hand controller: ``[PV, SP]``; a
    valve with no mode: ``[PV, SP, MODE]``). ``mode_target``: its target mode is a node
    of its own, logical tag ``TAG.MODE_TARGET``, and ``TAG.MODE`` is the actual mode
    (Foundation Fieldbus, DeltaV).
    """

    absent: list[Literal["PV", "SP", "MODE"]] = Field(default_factory=list)
    mode_target: bool = False
    cascade_to: str | None = Field(
        default=None,
        description="the secondary loop whose SP this loop's OP sets (its PV and SP are "
        "recorded, and the models say the OP's factor to that SP)",
    )

    @model_validator(mode="after")
    def _target_needs_mode(self) -> LoopPlan:
        if self.mode_target and "MODE" in self.absent:
            raise ValueError("a loop without a MODE node has no target mode node either")
        return self


class Plan(_Strict):
    """The whole plan."""

    name: str
    description: str = ""
    server: ServerPlan = ServerPlan()
    mode_coding: Literal["numbers", "bitmask"] = Field(
        default="numbers",
        description="mode values are numbers (modes says which) or Fieldbus bits",
    )
    modes: dict[ModeName, int] | None = Field(
        default=None,
        description="mode -> its number (numbers; default MAN 0, AUTO 1, CAS 2) or its bit "
        "(bitmask; default Foundation Fieldbus: MAN 16, AUTO 8, CAS 4)",
    )
    loops: dict[str, LoopPlan] = Field(
        default_factory=dict, description="loops whose nodes or mode differ from TAG.PARAM"
    )
    tags: dict[str, str] = Field(default_factory=dict, description="logical tag -> NodeId")
    mvs: list[MvPlan] = Field(min_length=1)
    cvs: list[CvPlan] = Field(default_factory=list)
    dvs: list[str] = Field(default_factory=list)
    required_modes: dict[str, ModeName] = Field(default_factory=dict)
    scan_s: Positive
    max_duration_s: Positive
    checks: ChecksPlan = ChecksPlan()
    run: RunPlan = RunPlan()
    stop_when: StopPlan | None = Field(
        default=None,
        description="end the test once the models are good enough (online identification)",
    )

    @model_validator(mode="after")
    def _consistent(self) -> Plan:
        for i, mv in enumerate(self.mvs):
            if mv.min_hold_s < self.scan_s:
                raise ValueError(
                    f"mvs.{i}: min_hold_s {mv.min_hold_s:g} s is below the scan {self.scan_s:g} s"
                )
        tags = [mv.tag for mv in self.mvs]
        if len(set(tags)) != len(tags):
            raise ValueError(f"an MV is listed twice: {tags}")
        for tag, lp in self.loops.items():
            if lp.cascade_to == tag:
                raise ValueError(f"loops.{tag}.cascade_to names the loop itself")
        loops = self.loop_map()
        values = loops.coding.values
        if len(set(values.values())) != len(values):
            raise ValueError(f"two modes share a value: {dict(values)}")
        if self.mode_coding == "bitmask":
            not_bits = {m: v for m, v in values.items() if v <= 0 or v & (v - 1)}
            if not_bits:
                raise ValueError(f"a bitmask mode is one bit, not {not_bits}")
        for tag in self.required_modes:
            if "MODE" not in loops.loop(tag).params:
                raise ValueError(
                    f"required_modes names {tag}, which has no MODE node (loops.{tag}.absent): "
                    "its mode could not be checked"
                )
        both = {cv.tag for cv in self.cvs} & set(self.dvs)
        if both:
            raise ValueError(f"{sorted(both)} listed as both CV and DV: a CV is watched")
        for mv in self.mvs:
            if loops.loop(mv.tag).node(mv.write) is None:
                raise ValueError(f"{mv.tag} has no {mv.write} node (loops.{mv.tag}.absent)")
        for mv in self.mvs:
            if mv.tag in self.required_modes and self.required_modes[mv.tag] != mv.mode:
                raise ValueError(
                    f"required_modes says {mv.tag} {self.required_modes[mv.tag]}, its MV says "
                    f"{mv.mode}"
                )
        if self.signal_duration_s() < 10.0 * self.scan_s:
            raise ValueError(
                f"the baseline of {self.baseline_duration_s():g} s leaves "
                f"{self.signal_duration_s():g} s of max_duration_s {self.max_duration_s:g} s "
                "for the signal: set run.baseline_s, or allow a longer test"
            )
        if self.run.heartbeat is not None and self.run.heartbeat.node in {m.node for m in self.mvs}:
            raise ValueError(f"the heartbeat node {self.run.heartbeat.node} is also an MV")
        stop = self.stop_when
        if stop is not None:
            if stop.max_duration_s is not None and stop.max_duration_s < self.max_duration_s:
                raise ValueError(
                    f"stop_when.max_duration_s {stop.max_duration_s:g} s is below max_duration_s "
                    f"{self.max_duration_s:g} s: an extension cannot end before the planned end"
                )
            if stop.max_duration_s is not None and stop.max_duration_s > self.max_duration_s:
                once = [mv.tag for mv in self.mvs if mv.signal.kind not in ("prbs", "gbn")]
                if once:
                    raise ValueError(
                        f"stop_when.max_duration_s extends the test by playing its signal "
                        f"again; {', '.join(once)} has a signal that is not repeated (only "
                        "prbs and gbn are)"
                    )
            longest = self.longest_duration_s() - self.baseline_duration_s()
            if stop.min_duration_s > longest:
                raise ValueError(
                    f"stop_when.min_duration_s {stop.min_duration_s:g} s is longer than the "
                    f"{longest:g} s the test may last after its baseline"
                )
            if stop.refit_every_s is not None and stop.refit_every_s < self.scan_s:
                raise ValueError(
                    f"stop_when.refit_every_s {stop.refit_every_s:g} s is below the scan "
                    f"{self.scan_s:g} s"
                )
        return self

    def longest_duration_s(self) -> float:
        """The longest the test may last, s: ``stop_when.max_duration_s`` when the plan
        allows an extension, else ``max_duration_s``."""
        stop = self.stop_when
        if stop is not None and stop.max_duration_s is not None:
            return stop.max_duration_s
        return self.max_duration_s

    def settling_time_s(self) -> float | None:
        """The slowest MV's settling time (deadtime + 4 lags of what its signal is timed
        from: the prior, or the closed loop), s; ``None`` without a prior."""
        settle = [mv.timing(self.scan_s).settling_time_s for mv in self.mvs if mv.prior]
        return max(settle) if settle else None

    def refit_interval_s(self) -> float:
        """Plant time between refits of a running test's data so far, s, in whole scans:
        ``stop_when.refit_every_s``, or a third of the priors' settling time within
        :data:`REFIT_BOUNDS_S` (a fast loop is not kept waiting 5 min for a verdict, a
        slow one not refitted needlessly), or 5 min without a prior."""
        stop = self.stop_when
        chosen = stop.refit_every_s if stop is not None else None
        if chosen is None:
            settle = self.settling_time_s()
            low, high = REFIT_BOUNDS_S
            chosen = high if settle is None else min(high, max(low, settle / 3.0))
        return max(self.scan_s, round(chosen / self.scan_s) * self.scan_s)

    def baseline_duration_s(self) -> float:
        """How long the run records before its first move, s, in whole scans: ``run.
        baseline_s``, or one settling time of the priors, or the checks' window (600 s
        without one)."""
        return self._in_scans(self.run.baseline_s)

    def after_duration_s(self) -> float:
        """How long the run records after a complete test's return, s, in whole scans:
        ``run.after_s``, or one settling time of the priors (the baseline's default, not
        ``run.baseline_s``), or the checks' window."""
        return self._in_scans(self.run.after_s)

    def _in_scans(self, chosen: float | None) -> float:
        if chosen is None:
            settle = self.settling_time_s()
            chosen = settle if settle is not None else (self.checks.window_s or 600.0)
        return math.ceil(chosen / self.scan_s - 1e-9) * self.scan_s

    def signal_duration_s(self) -> float:
        """The longest signal the designs may use, s: the test less its baseline."""
        return self.max_duration_s - self.baseline_duration_s()

    def node_id(self, logical: str) -> str:
        """The NodeId string for a logical tag (``ns`` filled in by the client)."""
        return self.tags.get(logical, logical)

    def loop_map(self) -> LoopMap:
        """The loops' nodes and how their modes read."""
        given: dict[str, int] = {str(k): v for k, v in (self.modes or {}).items()}
        if self.mode_coding == "bitmask":  # every Fieldbus bit named, so IMAN shows as IMAN
            values = {**FF_MODE_BITS, **given}
        else:
            values = given or dict(DEFAULT_MODE_NUMBERS)
        loops = {
            tag: Loop(tag, frozenset(LOOP_PARAMS) - set(lp.absent), lp.mode_target)
            for tag, lp in self.loops.items()
        }
        return LoopMap(loops, ModeCoding(self.mode_coding, values))

    def secondary_of(self, tag: str) -> str | None:
        """The cascade secondary whose SP loop ``tag``'s OP sets (``loops.TAG.cascade_to``)."""
        lp = self.loops.get(tag)
        return lp.cascade_to if lp is not None else None

    def wanted_modes(self) -> dict[str, ModeName]:
        """Each loop whose mode the test depends on, and the mode: the MVs' loops and the
        plan's ``required_modes``."""
        wanted: dict[str, ModeName] = {mv.tag: mv.mode for mv in self.mvs}
        wanted.update(self.required_modes)
        return wanted

    def recorded_tags(self) -> list[str]:
        """Every tag recorded: MVs (and their loops' PV, SP, OP, mode nodes), CVs, DVs,
        and the OP and mode nodes of the loops in ``required_modes``."""
        loops = self.loop_map()
        out: list[str] = []
        for mv in self.mvs:
            out += loops.loop(mv.tag).recorded()
            secondary = self.secondary_of(mv.tag)
            if secondary is not None:  # what the OP moves: the secondary's SP and PV
                out += loops.loop(secondary).recorded(("PV", "SP"))
        out += [cv.tag for cv in self.cvs] + list(self.dvs)
        for t in self.required_modes:  # its OP: what moves when a loop in AUTO holds its PV
            out += loops.loop(t).recorded(("OP", "MODE"))
        return list(dict.fromkeys(out))


def parse_plan(data: Any, source: str = "<plan>") -> Plan:
    """Validate a plan already loaded from YAML.

    Raises
    ------
    PlanError
        Naming the first bad field, its value and why.
    """
    return parse_model(data, Plan, PlanError, source, "a plan")


def load_plan(path: Path | str) -> Plan:
    """Read and validate a plan file (``config/plans/*.yaml``).

    Raises
    ------
    PlanError
        When the file is missing, not YAML, or not a valid plan.
    """
    return load_model(path, Plan, PlanError, "a plan")
