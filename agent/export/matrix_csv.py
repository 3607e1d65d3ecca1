"""The model matrix as CSV: one column per curve, all of one length, under a header block.

Layout: the first row names the columns (``tag``, then ``<CV>/<independent>`` per curve,
CV by CV, MVs then DVs); the header block follows, one row per key (first cell the key):

``cv``, ``independent``, ``role`` (``mv``/``dv``), ``cv_units``, ``independent_units``,
``grade``, ``gain``, ``deadtime_s``, ``include`` (1 used, 0 zeroed), ``reason`` (why
zeroed), ``ramp`` (1 for an integrating curve), ``run``;

then one row per coefficient, its first cell the time after the step in seconds
(``interval, 2·interval, ...``). Every column has every coefficient: held at the gain past
its own settling time, a ramp ramping, a zeroed curve all zeros.
"""

from __future__ import annotations

import csv
from pathlib import Path

from agent.export.matrix import Curve, ModelMatrix

__all__ = ["HEADER", "write_matrix_csv"]

#: The header block's keys, in order.
HEADER = (
    "cv",
    "independent",
    "role",
    "cv_units",
    "independent_units",
    "grade",
    "gain",
    "deadtime_s",
    "include",
    "reason",
    "ramp",
    "run",
)


def _header(c: Curve) -> dict[str, str]:
    return {
        "cv": c.cv,
        "independent": c.independent,
        "role": c.role,
        "cv_units": c.units[0] or "",
        "independent_units": c.units[1] or "",
        "grade": c.grade,
        "gain": repr(c.gain),
        "deadtime_s": repr(c.model.deadtime_s) if c.model is not None else "",
        "include": str(int(c.include)),
        "reason": c.reason or "",
        "ramp": str(int(c.ramp)),
        "run": c.run,
    }


def write_matrix_csv(path: Path, matrix: ModelMatrix) -> Path:
    """Write the matrix as CSV (layout in the module docstring).

    Parameters
    ----------
    path
        The file (written whole or not at all).
    matrix
        The model matrix.
    """
    curves = matrix.ordered()
    heads = [_header(c) for c in curves]
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("w", encoding="utf-8", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["tag", *(f"{c.cv}/{c.independent}" for c in curves)])
        for key in HEADER:
            w.writerow([key, *(h[key] for h in heads)])
        for k in range(matrix.n_coefficients):
            w.writerow(
                [f"{(k + 1) * matrix.interval_s:g}", *(repr(c.coefficients[k]) for c in curves)]
            )
    tmp.replace(path)
    return path
