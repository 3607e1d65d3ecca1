"""The model matrix an MPC package imports: CVs × independents (MVs, then DVs) from the
``models.json`` of one or more runs, at one controller interval and one horizon.

Rules (docs/export.md):

- **Which model**: per (CV, independent) pair the model of the newest run (its ``run.end``;
  a run without one counts as oldest; on a tie the source given last wins).
- **Interval**: the sources' scan when all are equal; else the largest when every other
  scan divides it (6 s and 2 s give 6 s); scans that do not divide it clash and need an
  explicit interval. Each curve is the model's exact discrete step response at the
  interval (:meth:`ProcessModel.discrete_tf`), whatever scan it was fitted at.
- **Horizon**: one coefficient count for the whole matrix, by default the slowest
  included curve's 99 % settling time at the interval (rounded up).
- **Held at the gain**: from its own settling time on, each curve is its gain exactly (so
  the last coefficient is the gain, never 0.99·K); an integrating model's curve is a
  ramp, kept ramping to the horizon, and its CV is flagged ``ramp``.
- **Zeroed**: a curve graded D, ungraded (``-``, e.g. a controlled PV), excluded by the
  caller, or with no model at all is written as zeros, and says why (``reason``).
- **Cascade**: with ``cascade_sp`` a model carrying ``secondary`` (a cascade primary's OP)
  is written per unit of the secondary's SP — gain / ``sp_per_op``, the independent named
  as the SP; a model of the same OP without ``secondary`` (a closed-loop run's) borrows
  the newest conversion of that OP, the loop's and not the CV's.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, replace
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np

from agent.errors import ConfigError
from agent.identify.models import ProcessModel

__all__ = [
    "Curve",
    "ModelMatrix",
    "Source",
    "build_matrix",
    "load_source",
    "model_of",
]

#: Grades whose curves are zeroed: D (not fit for use) and ``-`` (ungraded: a controlled PV).
ZEROED_GRADES = frozenset({"D", "-"})


@dataclass(frozen=True)
class Source:
    """One ``models.json`` and where it came from.

    Attributes
    ----------
    name
        The path given (a run directory or the file), for messages.
    document
        The parsed ``models.json``.
    """

    name: str
    document: Mapping[str, Any]

    @property
    def scan_s(self) -> float | None:
        """The run's scan, s (``None`` when the document does not say)."""
        scan = self.document.get("run", {}).get("scan_s")
        return float(scan) if scan is not None else None

    @property
    def end(self) -> datetime | None:
        """When the run's record ends (``None`` when the document does not say)."""
        end = self.document.get("run", {}).get("end")
        if end is None:
            return None
        try:
            return datetime.fromisoformat(str(end))
        except ValueError:
            raise ConfigError(self.name, "run.end", end, "not an ISO 8601 time") from None


@dataclass(frozen=True)
class Curve:
    """One cell of the matrix: a CV's response to a unit step in one independent.

    Attributes
    ----------
    cv, independent
        Tags (the independent is the SP's tag for a cascade primary with ``cascade_sp``).
    role
        ``mv`` or ``dv`` (a DV's curve is feedforward).
    model
        The model written (per unit of the independent); ``None`` when there is none.
    grade
        A..D, ``-`` (ungraded) or ``""`` (no model).
    units
        ``(cv units, independent units)`` (``None`` where unknown).
    reason
        Why the curve is zeroed, ``None`` when it is used.
    coefficients
        The response at ``interval, 2·interval, ...`` to the horizon, CV units per
        independent unit (all zeros when zeroed).
    run
        The run the model is from (its id, else the source's path).
    secondary
        The model's ``secondary`` entry (cascade conversion), when it has one.
    """

    cv: str
    independent: str
    role: str
    model: ProcessModel | None
    grade: str
    units: tuple[str | None, str | None]
    reason: str | None
    coefficients: tuple[float, ...]
    run: str
    secondary: Mapping[str, Any] | None = None

    @property
    def include(self) -> bool:
        """The curve is used (not zeroed)."""
        return self.reason is None

    @property
    def gain(self) -> float:
        """The gain written: the model's, 0 when zeroed (integrating: per second)."""
        return self.model.gain if self.model is not None and self.include else 0.0

    @property
    def ramp(self) -> bool:
        """The curve is a ramp (an integrating model, used)."""
        return self.include and self.model is not None and self.model.type == "integrating"


@dataclass(frozen=True)
class ModelMatrix:
    """CVs × independents at one interval and one horizon.

    Attributes
    ----------
    interval_s
        The controller interval between coefficients, s.
    n_coefficients
        Coefficients per curve.
    cvs
        The dependents, in order.
    independents
        The MVs then the DVs, in order.
    curves
        Per ``(cv, independent)``, every pair of the grid.
    """

    interval_s: float
    n_coefficients: int
    cvs: tuple[str, ...]
    independents: tuple[str, ...]
    curves: Mapping[tuple[str, str], Curve]

    @property
    def time_to_steady_state_s(self) -> float:
        """The horizon, s (coefficients × interval)."""
        return self.n_coefficients * self.interval_s

    def role(self, independent: str) -> str:
        """``mv`` or ``dv`` of an independent."""
        return next(c.role for (_, i), c in self.curves.items() if i == independent)

    def ramp(self, cv: str) -> bool:
        """A CV with an integrating (ramp) curve."""
        return any(self.curves[(cv, i)].ramp for i in self.independents)

    def zeroed(self) -> list[Curve]:
        """The curves written as zeros, in grid order."""
        return [c for c in self.ordered() if not c.include]

    def ordered(self) -> list[Curve]:
        """Every curve, CV by CV, independents in order."""
        return [self.curves[(cv, i)] for cv in self.cvs for i in self.independents]


def load_source(path: Path) -> Source:
    """Read the ``models.json`` of a run directory, or the file itself.

    Raises
    ------
    ConfigError
        When there is no such file or it is not a models document.
    """
    file = path / "models.json" if path.is_dir() else path
    if not file.is_file():
        raise ConfigError(str(path), "source", str(path), "no such run directory or models.json")
    try:
        doc = json.loads(file.read_text(encoding="utf-8"))
    except (ValueError, UnicodeDecodeError) as exc:
        raise ConfigError(str(file), "models.json", "", f"not JSON ({exc})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("models"), list):
        raise ConfigError(str(file), "models", "", "not a models.json (no 'models' list)")
    return Source(str(path), doc)


def model_of(entry: Mapping[str, Any]) -> ProcessModel:
    """The :class:`ProcessModel` of one ``models.json`` entry."""
    return ProcessModel(
        entry["type"],
        float(entry["gain"]),
        float(entry["deadtime_s"]),
        float(entry["lag_s"]),
        float(entry.get("lag2_s", 0.0)),
        float(entry.get("lead_s", 0.0)),
    )


def controller_interval(sources: Sequence[Source]) -> float:
    """The sources' scan (all equal), or the largest when every other divides it, s.

    Raises
    ------
    ConfigError
        When a source has no scan, or the scans clash.
    """
    scans = []
    for s in sources:
        if s.scan_s is None or not s.scan_s > 0:
            raise ConfigError(s.name, "run.scan_s", s.scan_s, "no scan: give --interval")
        scans.append(s.scan_s)
    largest = max(scans)
    clash = [x for x in scans if abs(largest / x - round(largest / x)) > 1e-9]
    if clash:
        raise ConfigError(
            "sources",
            "run.scan_s",
            sorted(set(scans)),
            f"scans clash ({clash[0]:g} s does not divide {largest:g} s): give --interval",
        )
    return largest


def _newest(sources: Sequence[Source]) -> dict[tuple[str, str], tuple[Source, Mapping[str, Any]]]:
    """Per (PV, input) the entry of the newest run (a tie: the source given last)."""
    order = sorted(
        enumerate(sources),
        key=lambda p: (p[1].end is not None, p[1].end.timestamp() if p[1].end else 0.0, p[0]),
    )
    chosen: dict[tuple[str, str], tuple[Source, Mapping[str, Any]]] = {}
    for _, source in order:  # oldest first: a newer run overwrites
        for entry in source.document["models"]:
            if not isinstance(entry, Mapping) or "pv" not in entry or "mv" not in entry:
                raise ConfigError(source.name, "models", entry, "an entry without pv and mv")
            chosen[(str(entry["pv"]), str(entry["mv"]))] = (source, entry)
    return chosen


def _reason(entry: Mapping[str, Any], excluded: bool) -> str | None:
    """Why a model's curve is zeroed, ``None`` when it is used."""
    if excluded:
        return "excluded"
    grade = str(entry.get("grade", "-"))
    if grade == "-":
        return "ungraded (-)"
    if grade in ZEROED_GRADES:
        return f"grade {grade}"
    return None


def _secondaries(
    newest: Mapping[tuple[str, str], tuple[Source, Mapping[str, Any]]],
) -> dict[str, Mapping[str, Any]]:
    """Per input, the cascade conversion of the newest model that has one (the OP → SP
    conversion is the loop's, not the CV's: a model without it borrows its input's)."""
    found: dict[str, tuple[float, Mapping[str, Any]]] = {}
    for source, entry in newest.values():
        sec = entry.get("secondary")
        if isinstance(sec, Mapping) and sec.get("sp_per_op") and sec.get("sp"):
            when = source.end.timestamp() if source.end else -math.inf
            if str(entry["mv"]) not in found or when > found[str(entry["mv"])][0]:
                found[str(entry["mv"])] = (when, sec)
    return {mv: sec for mv, (_, sec) in found.items()}


def _cell(
    source: Source,
    entry: Mapping[str, Any],
    excluded: bool,
    cascade: Mapping[str, Mapping[str, Any]] | None,
) -> tuple[str, Curve]:
    """The independent's tag and the curve (coefficients still to come) of one entry
    (``cascade``: per input the secondary to write it against, with ``--cascade-sp``)."""
    model = model_of(entry)
    units = entry.get("units") or {}
    independent = str(entry["mv"])
    ind_units = units.get("mv")
    secondary = entry.get("secondary")
    if cascade is not None and independent in cascade:
        secondary = cascade[independent]
        model = replace(model, gain=model.gain / float(secondary["sp_per_op"]))
        independent, ind_units = str(secondary["sp"]), secondary.get("units")
    run = str(source.document.get("run", {}).get("id") or source.name)
    curve = Curve(
        cv=str(entry["pv"]),
        independent=independent,
        role=str(entry.get("input", "mv")),
        model=model,
        grade=str(entry.get("grade", "-")),
        units=(units.get("pv"), ind_units),
        reason=_reason(entry, excluded),
        coefficients=(),
        run=run,
        secondary=secondary,
    )
    return independent, curve


def held_response(model: ProcessModel, interval_s: float, n: int) -> tuple[float, ...]:
    """The exact discrete unit-step response at ``interval_s``, ``n`` coefficients, held
    at the gain from the model's own 99 % settling time on (an integrating model: the
    ramp, not held).

    Parameters
    ----------
    model
        The model.
    interval_s
        Controller interval, s.
    n
        Coefficient count (times ``interval_s, ..., n·interval_s``).
    """
    y = model.simulate(np.ones(n + 1), interval_s)[1:]
    if model.type != "integrating":
        t = interval_s * np.arange(1, n + 1)
        y = np.where(t >= model.settling_time_s(), model.gain, y)
    return tuple(float(v) for v in y)


def build_matrix(
    sources: Sequence[Source],
    interval_s: float | None = None,
    n_coefficients: int | None = None,
    *,
    cascade_sp: bool = False,
    exclude: Iterable[tuple[str, str]] = (),
) -> ModelMatrix:
    """One model matrix from the sources' models.

    Parameters
    ----------
    sources
        The ``models.json`` documents (see :func:`load_source`).
    interval_s
        Controller interval, s (default: from the sources' scans, see the module).
    n_coefficients
        Coefficients per curve (default: the slowest included curve's settling time at
        the interval).
    cascade_sp
        Write a cascade primary's curves per unit of its secondary's SP.
    exclude
        ``(cv, independent)`` pairs to zero (the independent as the models name it).

    Raises
    ------
    ConfigError
        No sources or no models, clashing scans, a bad interval or count, or one
        independent both an MV and a DV.
    """
    if not sources:
        raise ConfigError("command line", "SOURCE", "", "no sources given")
    if interval_s is None:
        interval_s = controller_interval(sources)
    if not (math.isfinite(interval_s) and interval_s > 0):
        raise ConfigError("command line", "--interval", interval_s, "must be > 0 s")
    excluded = set(exclude)
    newest = _newest(sources)
    for pair in sorted(excluded - set(newest)):
        raise ConfigError("command line", "--exclude", "/".join(pair), "no source has this model")
    cells: dict[tuple[str, str], Curve] = {}
    cascade = _secondaries(newest) if cascade_sp else None
    for (pv, mv), (source, entry) in newest.items():
        try:
            independent, curve = _cell(source, entry, (pv, mv) in excluded, cascade)
        except (KeyError, TypeError, ValueError) as exc:
            raise ConfigError(
                source.name, f"models[{pv}/{mv}]", "", f"not a model ({exc!r})"
            ) from None
        cells[(pv, independent)] = curve
    if not cells:
        raise ConfigError(sources[0].name, "models", "[]", "no models in the sources")
    roles: dict[str, str] = {}
    for c in cells.values():
        if roles.setdefault(c.independent, c.role) != c.role:
            raise ConfigError(
                "sources", "input", c.independent, "is an MV in one model, a DV in another"
            )
    cvs = tuple(dict.fromkeys(c.cv for c in cells.values()))
    independents = tuple(sorted(roles, key=lambda i: (roles[i] != "mv", list(roles).index(i))))
    if n_coefficients is None:
        used = [c.model.settling_time_s() for c in cells.values() if c.include and c.model]
        n_coefficients = max(1, math.ceil(max(used, default=interval_s) / interval_s - 1e-9))
    if n_coefficients < 1:
        raise ConfigError("command line", "--coefficients", n_coefficients, "must be ≥ 1")
    curves: dict[tuple[str, str], Curve] = {}
    for cv in cvs:
        for ind in independents:
            c = cells.get((cv, ind)) or Curve(
                cv, ind, roles[ind], None, "", (None, None), "no model", (), ""
            )
            coeffs = (
                held_response(c.model, interval_s, n_coefficients)
                if c.include and c.model is not None
                else (0.0,) * n_coefficients
            )
            curves[(cv, ind)] = replace(c, coefficients=coeffs)
    return ModelMatrix(interval_s, n_coefficients, cvs, independents, curves)
