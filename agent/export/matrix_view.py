"""The model matrix as the page draws it: per cell the curve the export writes (sampled at
the matrix's interval, zeros where zeroed), its 95 % band, the gain with its units, the
deadtime, the grade and whether it is used, and which model and run it is from — so the
page computes nothing and shows the same matrix the export writes
(:func:`agent.export.matrix.build_matrix` decides every rule).

The band is drawn from the model's parameter covariance as the run's report draws it
(:mod:`agent.identify.band`; an entry without one has none).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from agent.export.matrix import Curve, ModelMatrix
from agent.identify.band import draw_models, unit_steps

__all__ = ["cell_band", "matrix_view"]

#: Models drawn for a cell's band (fewer than a report's 300: a grid of small charts).
BAND_DRAWS = 200


def cell_band(
    curve: Curve, entry: Mapping[str, Any], interval_s: float, n: int
) -> tuple[list[float], list[float]] | None:
    """The 95 % band (low, high) of a used curve at ``interval_s, ..., n·interval_s``,
    from its entry's ``covariance``; ``None`` when zeroed or without one.

    Parameters
    ----------
    curve
        The matrix's curve.
    entry
        Its ``models.json`` entry.
    interval_s
        The matrix's interval, s.
    n
        Coefficient count.
    """
    cov = entry.get("covariance") or {}
    names, matrix = cov.get("parameters") or [], cov.get("matrix") or []
    if curve.model is None or not curve.include or not names or len(matrix) != len(names):
        return None
    values = np.array([[math.nan if v is None else float(v) for v in row] for row in matrix])
    if values.shape != (len(names), len(names)) or not np.all(np.isfinite(values)):
        return None
    scale = curve.model.gain / float(entry["gain"]) if float(entry["gain"]) else 1.0
    drawn = draw_models(curve.model, names, values * scale**2, draws=BAND_DRAWS)
    times = interval_s * np.arange(1, n + 1, dtype=float)
    low, high = np.percentile(unit_steps(drawn, times), [2.5, 97.5], axis=0)
    return [float(v) for v in low], [float(v) for v in high]


def _cell(
    curve: Curve, entry: Mapping[str, Any] | None, model_id: int | None, m: ModelMatrix
) -> dict[str, Any]:
    model = curve.model
    band = cell_band(curve, entry, m.interval_s, m.n_coefficients) if entry else None
    cv_units, ind_units = curve.units
    return {
        "cv": curve.cv,
        "independent": curve.independent,
        "role": curve.role,
        "model_id": model_id,
        "run_id": curve.run or None,
        "include": curve.include,
        "reason": curve.reason,
        "grade": curve.grade,
        "type": model.type if model else None,
        "gain": curve.gain,
        "fitted_gain": model.gain if model else None,
        "gain_units": f"{cv_units or '?'}/{ind_units or '?'}",
        "deadtime_s": model.deadtime_s if model else None,
        "lag_s": model.lag_s if model else None,
        "ramp": curve.ramp,
        "response": list(curve.coefficients),
        "low": band[0] if band else None,
        "high": band[1] if band else None,
    }


def matrix_view(
    m: ModelMatrix,
    entries: Mapping[tuple[str, str], Mapping[str, Any]],
    model_ids: Mapping[tuple[str, str], int],
) -> dict[str, Any]:
    """The matrix's JSON for the page.

    Parameters
    ----------
    m
        The matrix.
    entries
        Per (CV, independent) the ``models.json`` entry of its curve.
    model_ids
        Per (CV, independent) the catalog's id of that model.

    Returns
    -------
    dict
        ``interval_s``, ``n_coefficients``, ``time_to_steady_state_s``, ``cvs`` (tag,
        units, ramp), ``independents`` (tag, role, units) and ``cells``, CV by CV, each
        with its curve (``response`` from one interval on), band (``low``, ``high``),
        gain (0 when zeroed; ``fitted_gain`` the model's), ``gain_units``,
        ``deadtime_s``, ``lag_s``, ``grade``, ``include``, ``reason``, ``model_id`` and
        ``run_id``.
    """
    cells = [
        _cell(c, entries.get((c.cv, c.independent)), model_ids.get((c.cv, c.independent)), m)
        for c in m.ordered()
    ]
    units = {c.cv: c.units[0] for c in m.ordered() if c.units[0]}
    ind_units = {c.independent: c.units[1] for c in m.ordered() if c.units[1]}
    return {
        "interval_s": m.interval_s,
        "n_coefficients": m.n_coefficients,
        "time_to_steady_state_s": m.time_to_steady_state_s,
        "cvs": [{"tag": cv, "units": units.get(cv), "ramp": m.ramp(cv)} for cv in m.cvs],
        "independents": [
            {"tag": i, "role": m.role(i), "units": ind_units.get(i)} for i in m.independents
        ],
        "cells": cells,
    }
