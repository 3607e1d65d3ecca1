"""The whole plan (:class:`Plan`): its parts together, the checks across them (no engineer
should approve: a hold shorter than the scan, an MV listed twice, a required mode without
a mode node, a stop rule that cannot be met), and what follows from them (durations, the
refit interval, the loop map, the tags recorded)."""

from __future__ import annotations

import math
from typing import Literal

from pydantic import Field, model_validator

from agent.dcs.loops import (
    DEFAULT_MODE_NUMBERS,
    FF_MODE_BITS,
    LOOP_PARAMS,
    Loop,
    LoopMap,
    ModeCoding,
)
from agent.plan.fields import ModeName, Positive, Strict
from agent.plan.loops import LoopPlan
from agent.plan.run import ChecksPlan, RunPlan
from agent.plan.server import ServerPlan
from agent.plan.stop import REFIT_BOUNDS_S, StopPlan
from agent.plan.variables import CvPlan, MvPlan

__all__ = ["Plan"]


class Plan(Strict):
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
        self._dvs_independent()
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

    def _dvs_independent(self) -> None:
        """No DV is an OP the test writes, or the OP of a loop it keeps in AUTO or CAS: a
        controller's OP answers its own PV (a model of that PV against it, or of the OP
        against itself, is the loop's own response, not a disturbance's).

        Raises
        ------
        ValueError
            Naming the DV (``dvs.I``), its value and why.
        """
        written = {f"{mv.tag}.OP": i for i, mv in enumerate(self.mvs) if mv.write == "OP"}
        kept = {f"{mv.tag}.OP": (mv.tag, mv.mode) for mv in self.mvs if mv.mode != "MAN"}
        for tag, mode in self.required_modes.items():
            if mode != "MAN":
                kept.setdefault(f"{tag}.OP", (tag, mode))
        for i, dv in enumerate(self.dvs):
            if dv in written:
                raise ValueError(
                    f"dvs.{i}: {dv} is the OP the test writes (mvs.{written[dv]}): an MV, not a DV"
                )
            if dv in kept:
                loop, mode = kept[dv]
                raise ValueError(
                    f"dvs.{i}: {dv} is the OP of {loop}, kept in {mode}: a controller's OP "
                    "is not an independent disturbance: it answers its own PV (list its PV "
                    "as a CV, or put the loop in MAN for the test)"
                )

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
