"""The model matrix as a DMCplus-style text model file (``.mdl``).

The layout is the one public DMCplus ``.mdl`` readers parse (line by line, fields split on
whitespace); every line below is one line of the file::

    <comment: one line; stepagent lists the zeroed curves here, each with why>
    <number of source files N>
    <N lines: one source (run directory or models.json) each>
    <number of independents>
    <number of dependents>
    <number of coefficients>
    <controller interval, minutes>            (readers skip this line)
    <time to steady state, minutes>           (coefficients × interval)
    9896                                      (the new-style model flag)
    <per independent: "<i> <TAG> <units> <mv|dv>">
    <per dependent: "<j> <TAG> <units>">
    <per dependent, in order:>
      "<TAG> <ramp 0|1>"                      (the ramp flag is the second field)
      ten lines "<key> <value>": units, ramp, interval_s, coefficients,
        time_to_steady_state_s, curves_used, curves_zeroed, mvs, dvs, source_runs
      <per independent, in order:>
        "<TAG> <units> <mv|dv> <grade> <include 0|1> <gain>"   (the gain is the last field)
        <the coefficients, five to a line, until the count is reached>

Units: the dependent's engineering units per the independent's; a ramp curve's gain is its
slope per minute (DMCplus's time unit) — the coefficients stay the response itself. Tags
and units may hold no whitespace (units with spaces are written with ``_``; ``-`` where
unknown). Numbers are written with 17 significant digits (read back exactly).
"""

from __future__ import annotations

from pathlib import Path

from agent.errors import ConfigError
from agent.export.matrix import Curve, ModelMatrix

__all__ = ["NEW_STYLE", "write_dmc"]

#: The flag DMCplus readers take for a new-style model file.
NEW_STYLE = 9896


def _word(text: str | None) -> str:
    """A field without whitespace (``-`` when unknown)."""
    return "_".join(str(text).split()) if text else "-"


def _tag(tag: str) -> str:
    if not tag or any(ch.isspace() for ch in tag):
        raise ConfigError("dmc", "tag", tag, "a DMCplus model file needs tags without spaces")
    return tag


def comment(matrix: ModelMatrix) -> str:
    """The file's one comment line: the interval, the horizon and each zeroed curve with why."""
    zeroed = "; ".join(f"{c.cv}/{c.independent} ({c.reason})" for c in matrix.zeroed())
    return (
        f"stepagent model matrix: interval {matrix.interval_s:g} s, "
        f"{matrix.n_coefficients} coefficients; zeroed: {zeroed or 'none'}"
    )


def _curve_lines(c: Curve, interval_s: float) -> list[str]:
    gain = c.gain * 60.0 if c.ramp else c.gain
    lines = [
        f"{c.independent} {_word(c.units[1])} {c.role} {c.grade or 'none'} "
        f"{int(c.include)} {gain:.17g}"
    ]
    k = c.coefficients
    lines += [" ".join(f"{v:.17g}" for v in k[i : i + 5]) for i in range(0, len(k), 5)]
    return lines


def write_dmc(path: Path, matrix: ModelMatrix, sources: list[str]) -> Path:
    """Write the matrix as a DMCplus-style ``.mdl`` file (layout in the module docstring).

    Parameters
    ----------
    path
        The file (written whole or not at all).
    matrix
        The model matrix.
    sources
        The sources it was built from, as given.

    Raises
    ------
    ConfigError
        A tag with whitespace.
    """
    minutes = matrix.interval_s / 60.0
    ind_units = {c.independent: c.units[1] for c in matrix.ordered() if c.model is not None}
    lines = [comment(matrix), str(len(sources)), *sources]
    lines += [str(len(matrix.independents)), str(len(matrix.cvs)), str(matrix.n_coefficients)]
    lines += [f"{minutes:.17g}", f"{matrix.time_to_steady_state_s / 60.0:.17g}", str(NEW_STYLE)]
    for i, ind in enumerate(matrix.independents, 1):
        lines.append(f"{i} {_tag(ind)} {_word(ind_units.get(ind))} {matrix.role(ind)}")
    cv_units = {c.cv: c.units[0] for c in matrix.ordered() if c.model is not None}
    for j, cv in enumerate(matrix.cvs, 1):
        lines.append(f"{j} {_tag(cv)} {_word(cv_units.get(cv))}")
    mvs = sum(matrix.role(i) == "mv" for i in matrix.independents)
    for cv in matrix.cvs:
        row = [matrix.curves[(cv, i)] for i in matrix.independents]
        used = sum(c.include for c in row)
        runs = sorted({c.run for c in row if c.run})
        lines.append(f"{cv} {int(matrix.ramp(cv))}")
        lines += [
            f"units {_word(cv_units.get(cv))}",
            f"ramp {int(matrix.ramp(cv))}",
            f"interval_s {matrix.interval_s:.17g}",
            f"coefficients {matrix.n_coefficients}",
            f"time_to_steady_state_s {matrix.time_to_steady_state_s:.17g}",
            f"curves_used {used}",
            f"curves_zeroed {len(row) - used}",
            f"mvs {mvs}",
            f"dvs {len(matrix.independents) - mvs}",
            f"source_runs {_word(','.join(runs))}",
        ]
        for c in row:
            lines += _curve_lines(c, matrix.interval_s)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text("\n".join(lines) + "\n", encoding="utf-8")
    tmp.replace(path)
    return path
