"""The simulated plant: signals, paths, loops and instruments stepped in fixed time.

One step of ``dt_s`` runs, in order: every path from ``t`` to ``t + dt`` with its source
held (a valve with a positioner at its position at ``t``; one without at the OP in force
from ``t``, so a write at ``t`` acts over this step and a path's deadtime is exactly
its own), then at ``t + dt`` every instrument is read and every controller
executes (cascade primaries before their secondaries), and at each historian scan the
historian stores every tag. The plant knows nothing of OPC UA: the server in
:mod:`agent.sim.server` maps its tags to nodes and its write outcomes to status codes.

Writes follow the DCS rules (OP only in MAN, SP only in AUTO) and return a
:class:`WriteOutcome` instead of raising, so the server can answer each one.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import datetime, timedelta

from agent.errors import SimulationError
from agent.logs import get_logger
from agent.sim.blocks import Path
from agent.sim.compression import CompressionSpec
from agent.sim.historian import Historian
from agent.sim.measurement import Measurement, tag_seed
from agent.sim.outcome import WriteOutcome
from agent.sim.pid import Mode, PidController, PidTuning
from agent.sim.plantfile import LoopDef, MeasurementDef, PlantFile
from agent.sim.routine import Routine
from agent.sim.valve import Valve
from agent.sim.watchdog import Watchdog

__all__ = ["Plant", "TagInfo", "WriteOutcome"]

_log = get_logger(__name__)


class TagKind(enum.Enum):
    """What a tag's value is, for the server's typing."""

    ANALOG = "analog"
    MODE = "mode"
    TUNING = "tuning"
    COUNTER = "counter"


@dataclass(frozen=True)
class TagInfo:
    """Static facts about one served tag (``TAG.PARAM``).

    Attributes
    ----------
    name
        ``TAG.PARAM``.
    kind
        Analog value, mode or tuning parameter.
    units
        Engineering units ("" when none).
    eu_range
        Instrument range ``(low, high)`` for analog values.
    writable
        A client may write it (subject to the mode rules).
    historised
        Stored by the historian.
    description
        Text for the node's Description.
    """

    name: str
    kind: TagKind
    units: str
    eu_range: tuple[float, float] | None
    writable: bool
    historised: bool
    description: str


class _Loop:
    def __init__(self, d: LoopDef, plant: Plant, pv0: float) -> None:
        self.d = d
        self.tag = d.tag
        self.meas = Measurement(d.pv.spec(), tag_seed(plant.seed, d.tag + ".PV"), pv0)
        self.pid = PidController(
            d.tuning.tuning(),
            d.action,
            d.pv.range,
            d.op.limits,
            plant.dt_s,
            d.initial_mode,
            pv0,
            d.op.initial,
            d.sp_tracks_pv,
        )
        if d.sp is not None:
            self.pid.sp = d.sp
        self.valve = (
            Valve(d.op.valve.spec(), plant.dt_s, d.op.initial) if d.op.valve is not None else None
        )
        self.secondary: _Loop | None = None
        self.primary: _Loop | None = None
        self.pv_shown = pv0

    def remote_sp(self) -> float | None:
        """The SP a primary's OP asks of this loop (OP % mapped onto this PV range)."""
        if self.primary is None:
            return None
        lo, hi = self.d.pv.range
        return lo + self.primary.pid.op / 100.0 * (hi - lo)

    def initialising(self) -> bool:
        """A primary whose secondary is not in CAS: its OP tracks the secondary's SP."""
        return self.secondary is not None and self.secondary.pid.mode is not Mode.CAS


class Plant:
    """A running simulated plant.

    Parameters
    ----------
    spec
        The validated plant file.
    """

    def __init__(self, spec: PlantFile) -> None:
        self.spec = spec
        self.dt_s = spec.dt_s
        self.seed = spec.seed
        self.start: datetime = spec.start
        self._k = 0
        self._scan_every = round(spec.scan_s / spec.dt_s)
        self._dist = {d.name: d.base for d in spec.disturbances}
        self._signals = {s.name: s.base for s in spec.signals}
        self._values: dict[str, float] = {**self._dist, **self._signals}
        self._initial = dict(self._values)
        self._loops: dict[str, _Loop] = {}
        for d in spec.loops:
            lp = _Loop(d, self, self._values[d.pv.signal])
            self._loops[d.tag] = lp
            if lp.valve is not None:
                self._values[f"{d.tag}.valve"] = lp.valve.position
                self._initial[f"{d.tag}.valve"] = lp.valve.position
        for lp in self._loops.values():
            if lp.d.op.cascade_to is not None:
                sec = self._loops[lp.d.op.cascade_to]
                lp.secondary, sec.primary = sec, lp
        # Primaries first, so a secondary in CAS sees its primary's new OP the same scan.
        self._order = sorted(self._loops.values(), key=lambda lp: lp.secondary is None)
        self._paths: list[tuple[str, str, Path]] = [
            (s.name, p.source, Path([e.build() for e in p.elements], self.dt_s))
            for s in spec.signals
            for p in s.paths
        ]
        self.path_factor = [1.0] * len(self._paths)  # each path's gain factor (drift)
        self._indicators = {
            i.tag: (
                i,
                Measurement(
                    i.pv.spec(), tag_seed(self.seed, i.tag + ".PV"), self._values[i.pv.signal]
                ),
            )
            for i in spec.indicators
        }
        self._ind_shown = {
            tag: self._values[i.pv.signal] for tag, (i, _) in self._indicators.items()
        }
        self._bad: set[str] = set()
        self._frozen: dict[str, float] = {}
        self.watchdog = (
            Watchdog(
                spec.watchdog.timeout_s,
                {tag: self._loops[tag].pid for tag in spec.watchdog.loops},
            )
            if spec.watchdog
            else None
        )
        self.tags: dict[str, TagInfo] = self._tag_infos()
        self.historian = Historian(
            {n: self._compression_of(n) for n, info in self.tags.items() if info.historised}
        )
        self._measure_and_control()
        self.historian.record(0.0, self.snapshot())
        self.routine = Routine(spec.routine, self.seed, self) if spec.routine else None

    # ----------------------------------------------------------------- description
    def _measurements(self) -> Iterator[tuple[str, MeasurementDef]]:
        for d in self.spec.loops:
            yield d.tag, d.pv
        for i in self.spec.indicators:
            yield i.tag, i.pv

    def _compression_of(self, name: str) -> CompressionSpec:
        tag, param = name.rsplit(".", 1)
        if param == "OP":
            return self._loops[tag].d.op.historian.spec()
        if param in ("PV", "SP"):
            meas = dict(self._measurements())[tag]
            return meas.historian.spec()
        return CompressionSpec()

    def _tag_infos(self) -> dict[str, TagInfo]:
        out: dict[str, TagInfo] = {}

        def add(info: TagInfo) -> None:
            out[info.name] = info

        for d in self.spec.loops:
            desc = d.description or d.tag
            rng, units = d.pv.range, d.pv.units
            add(
                TagInfo(
                    f"{d.tag}.PV", TagKind.ANALOG, units, rng, False, True, f"{desc}: measurement"
                )
            )
            add(
                TagInfo(f"{d.tag}.SP", TagKind.ANALOG, units, rng, True, True, f"{desc}: set-point")
            )
            add(
                TagInfo(
                    f"{d.tag}.OP", TagKind.ANALOG, "%", (0.0, 100.0), True, True, f"{desc}: output"
                )
            )
            add(TagInfo(f"{d.tag}.MODE", TagKind.MODE, "", None, True, True, f"{desc}: mode"))
            add(TagInfo(f"{d.tag}.KC", TagKind.TUNING, "", None, True, False, f"{desc}: gain, %/%"))
            add(
                TagInfo(
                    f"{d.tag}.TI", TagKind.TUNING, "s", None, True, False, f"{desc}: integral time"
                )
            )
            add(
                TagInfo(
                    f"{d.tag}.TD",
                    TagKind.TUNING,
                    "s",
                    None,
                    True,
                    False,
                    f"{desc}: derivative time",
                )
            )
        if self.spec.watchdog is not None:
            loops = ", ".join(self.spec.watchdog.loops)
            add(
                TagInfo(
                    "WATCHDOG.COUNT",
                    TagKind.COUNTER,
                    "",
                    None,
                    True,
                    False,
                    f"APC watchdog counter; stale for the timeout, {loops} are shed",
                )
            )
            add(
                TagInfo(
                    "WATCHDOG.STATE",
                    TagKind.COUNTER,
                    "",
                    None,
                    False,
                    False,
                    "APC watchdog: 0 idle, 1 armed, 2 tripped",
                )
            )
            add(
                TagInfo(
                    "WATCHDOG.TIMEOUT",
                    TagKind.TUNING,
                    "s",
                    None,
                    False,
                    False,
                    "APC watchdog timeout",
                )
            )
        for i in self.spec.indicators:
            add(
                TagInfo(
                    f"{i.tag}.PV",
                    TagKind.ANALOG,
                    i.pv.units,
                    i.pv.range,
                    False,
                    True,
                    i.description or i.tag,
                )
            )
        return out

    # ------------------------------------------------------------------ time
    @property
    def t_s(self) -> float:
        """Simulation time, s since the plant's start."""
        return self._k * self.dt_s

    @property
    def now(self) -> datetime:
        """Simulation time as a timezone-aware UTC timestamp."""
        return self.start + timedelta(seconds=self.t_s)

    def advance(self, seconds: float) -> float:
        """Run the plant forward by ``seconds`` (rounded to whole steps).

        Parameters
        ----------
        seconds
            Plant time to run, s (≥ 0).

        Returns
        -------
        float
            The new simulation time, s.
        """
        if not (math.isfinite(seconds) and seconds >= 0.0):
            raise SimulationError(f"advance needs a finite time >= 0 s, got {seconds!r}")
        for _ in range(round(seconds / self.dt_s)):
            self._step()
        return self.t_s

    def _step(self) -> None:
        v = self._values
        init = self._initial
        increments: dict[str, float] = dict.fromkeys(self._signals, 0.0)
        # A valve without a positioner follows the OP the instant it is written: its
        # position over this step is the OP now. One with a positioner moves over the
        # step: its position at the start is held, as for any signal.
        for lp in self._loops.values():
            if lp.valve is not None and lp.valve.spec.positioner_lag_s == 0.0:
                v[f"{lp.tag}.valve"] = lp.valve.step(lp.pid.op)
        for (target, source, path), factor in zip(self._paths, self.path_factor, strict=True):
            increments[target] += path.step(factor * (v[source] - init[source]))
        for lp in self._loops.values():
            if lp.valve is not None and lp.valve.spec.positioner_lag_s > 0.0:
                v[f"{lp.tag}.valve"] = lp.valve.step(lp.pid.op)
        for s in self.spec.signals:
            v[s.name] = s.base + increments[s.name]
        self._k += 1
        if self.routine is not None:
            self.routine.due(self)
        if self.watchdog is not None and self.watchdog.check(self.t_s):
            _log.warning("watchdog tripped: loops returned to their state when armed", t_s=self.t_s)
        self._measure_and_control()
        if self._k % self._scan_every == 0:
            self.historian.record(self.t_s, self.snapshot())

    def _measure_and_control(self) -> None:
        t = self.t_s
        for lp in self._loops.values():
            name = f"{lp.tag}.PV"
            measured = lp.meas.read(t, self._values[lp.d.pv.signal])
            lp.pv_shown = self._frozen.get(name, measured)
        for tag, (ind, meas) in self._indicators.items():
            measured = meas.read(t, self._values[ind.pv.signal])
            self._ind_shown[tag] = self._frozen.get(f"{tag}.PV", measured)
        for lp in self._order:
            pv = math.nan if f"{lp.tag}.PV" in self._bad else lp.pv_shown
            if lp.initialising():
                assert lp.secondary is not None  # initialising() implies a secondary
                sec = lp.secondary
                lo, hi = sec.d.pv.range
                lp.pid.update(pv)
                lp.pid.track_output(100.0 * (sec.pid.sp - lo) / (hi - lo))
            else:
                lp.pid.update(pv, lp.remote_sp())

    # ----------------------------------------------------------------- reading
    def value(self, name: str) -> float:
        """Current value of a served tag ``TAG.PARAM`` (frozen value when frozen).

        Raises
        ------
        SimulationError
            For a tag the plant does not serve.
        """
        tag, _, param = name.rpartition(".")
        if name in self._frozen:
            return self._frozen[name]
        if tag == "WATCHDOG" and self.watchdog is not None:
            wd = self.watchdog
            by_param = {"COUNT": float(wd.count), "STATE": float(wd.state), "TIMEOUT": wd.timeout_s}
            if param in by_param:
                return by_param[param]
        if tag in self._indicators and param == "PV":
            return self._ind_shown[tag]
        lp = self._loops.get(tag)
        if lp is None:
            raise SimulationError(f"no tag {name!r} in plant {self.spec.name!r}")
        pid = lp.pid
        values: dict[str, float] = {
            "PV": lp.pv_shown,
            "SP": pid.sp,
            "OP": pid.op,
            "MODE": float(pid.mode),
            "KC": pid.tuning.kc,
            "TI": pid.tuning.ti_s,
            "TD": pid.tuning.td_s,
        }
        if param not in values:
            raise SimulationError(f"no tag {name!r} in plant {self.spec.name!r}")
        return values[param]

    def is_good(self, name: str) -> bool:
        """False when a scenario has set the tag's status to bad."""
        return name not in self._bad

    def snapshot(self) -> dict[str, tuple[float, bool]]:
        """Every historised tag as ``{TAG.PARAM: (value, good)}``."""
        return {
            n: (self.value(n), n not in self._bad)
            for n, info in self.tags.items()
            if info.historised
        }

    def signal(self, name: str) -> float:
        """True (unmeasured) value of a process signal, disturbance or valve position."""
        try:
            return self._values[name]
        except KeyError:
            raise SimulationError(f"no signal {name!r} in plant {self.spec.name!r}") from None

    def disturbance(self, name: str) -> float:
        """A disturbance's value now, its units."""
        if name not in self._dist:
            raise SimulationError(
                f"no disturbance {name!r} (plant {self.spec.name!r} has {sorted(self._dist)})"
            )
        return self._dist[name]

    def path_index(self, signal: str, source: str) -> int:
        """The index of the path into ``signal`` from ``source`` (its ``path_factor``)."""
        for i, (target, src, _) in enumerate(self._paths):
            if (target, src) == (signal, source):
                return i
        raise SimulationError(
            f"plant {self.spec.name!r} has no path into {signal!r} from {source!r}"
        )

    def loop_tags(self) -> list[str]:
        """Tags of the loops (TIC-101, ...)."""
        return list(self._loops)

    # ----------------------------------------------------------------- writing
    def write(self, name: str, value: float) -> WriteOutcome:
        """Write a tag as a client would, under the DCS mode rules.

        The historian stores a written value stamped at the write's instant, as a DCS's
        historian stores a value from the time it changed (its source timestamp): the
        archive says the value in force from then, not from the next scan.

        Parameters
        ----------
        name
            ``TAG.PARAM``.
        value
            New value in the tag's units (a mode as its integer).
        """
        outcome = self._write(name, value)
        if outcome is WriteOutcome.OK and name in self.historian.archives:
            self.historian.note_change(name, self.t_s, self.value(name), self.is_good(name))
        return outcome

    def _write(self, name: str, value: float) -> WriteOutcome:
        tag, _, param = name.rpartition(".")
        lp = self._loops.get(tag)
        info = self.tags.get(name)
        if name == "WATCHDOG.COUNT" and self.watchdog is not None:
            if not (math.isfinite(value) and value == int(value) and value >= 0):
                return WriteOutcome.OUT_OF_RANGE
            self.watchdog.write(int(value), self.t_s)
            return WriteOutcome.OK
        if info is not None and not info.writable:
            return WriteOutcome.NOT_WRITABLE
        if lp is None or info is None:
            return WriteOutcome.UNKNOWN
        if not info.writable:
            return WriteOutcome.NOT_WRITABLE
        if not math.isfinite(value):
            return WriteOutcome.OUT_OF_RANGE
        pid = lp.pid
        if param == "OP":
            if pid.mode is not Mode.MAN or lp.initialising():
                return WriteOutcome.NOT_WRITABLE
            lo, hi = pid.op_limits
            if not lo <= value <= hi:
                return WriteOutcome.OUT_OF_RANGE
            pid.op = value
            return WriteOutcome.OK
        if param == "SP":
            if pid.mode is not Mode.AUTO:
                return WriteOutcome.NOT_WRITABLE
            lo, hi = lp.d.pv.range
            if not lo <= value <= hi:
                return WriteOutcome.OUT_OF_RANGE
            pid.sp = value
            return WriteOutcome.OK
        if param == "MODE":
            if value not in (0.0, 1.0, 2.0) or (value == Mode.CAS and lp.primary is None):
                return WriteOutcome.OUT_OF_RANGE
            pid.mode = Mode(int(value))
            return WriteOutcome.OK
        t = pid.tuning
        if param == "KC":
            if value <= 0.0:
                return WriteOutcome.OUT_OF_RANGE
            pid.tuning = PidTuning(value, t.ti_s, t.td_s)
        elif value < 0.0:
            return WriteOutcome.OUT_OF_RANGE
        elif param == "TI":
            pid.tuning = PidTuning(t.kc, value, t.td_s)
        else:
            pid.tuning = PidTuning(t.kc, t.ti_s, value)
        return WriteOutcome.OK

    # ---------------------------------------------------------------- scenarios
    def inject_disturbance(self, name: str, step: float) -> float:
        """Step a disturbance by ``step`` (its units); returns its new value."""
        if name not in self._dist:
            raise SimulationError(
                f"no disturbance {name!r} (plant {self.spec.name!r} has {sorted(self._dist)})"
            )
        if not math.isfinite(step):
            raise SimulationError(f"disturbance step must be finite, got {step!r}")
        self._dist[name] += step
        self._values[name] = self._dist[name]
        return self._dist[name]

    def set_bad(self, name: str, bad: bool) -> None:
        """Set a tag's status to bad (sensor failure) or back to good."""
        self._require(name)
        if bad:
            self._bad.add(name)
        else:
            self._bad.discard(name)

    def freeze(self, name: str, frozen: bool) -> None:
        """Hold a tag at its present value (a stuck transmitter), or release it."""
        self._require(name)
        if frozen:
            self._frozen[name] = self.value(name)
        else:
            self._frozen.pop(name, None)

    def set_mode_as_operator(self, tag: str, mode: Mode) -> WriteOutcome:
        """Change a loop's mode from the operator's console."""
        return self.write(f"{tag}.MODE", float(mode))

    def set_compression(self, name: str, spec: CompressionSpec) -> None:
        """Switch the historian's compression of one tag; applies from the next scan."""
        self._require(name)
        archive = self.historian.archives.get(name)
        if archive is None:
            raise SimulationError(f"{name} is not historised")
        archive.set_spec(spec)

    def _require(self, name: str) -> None:
        if name not in self.tags:
            raise SimulationError(f"no tag {name!r} in plant {self.spec.name!r}")
