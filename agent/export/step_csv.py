"""A run's ``step_responses.csv``: its model matrix at the scan, as the ``csv`` export
writes it (:mod:`agent.export.matrix_csv`) — columns of one length, each held at its gain
past its own settling time (a ramp ramping), curves graded D or ``-`` zeroed, units, grade
and role in the header block.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from agent.export.matrix import Source, build_matrix
from agent.export.matrix_csv import write_matrix_csv
from agent.export.models import models_document
from agent.identify import FitResult

__all__ = ["write_step_responses"]


def write_step_responses(
    path: Path, models: Mapping[str, Any] | Sequence[FitResult], interval_s: float
) -> Path:
    """Write the unit-step responses of a run's models.

    Parameters
    ----------
    path
        The CSV file.
    models
        The run's ``models.json`` document (its units and roles go in the header), or
        its fits (one per CV; then the units and the roles are blank).
    interval_s
        Coefficient interval, s (usually the scan, or the MPC's sample time).
    """
    if isinstance(models, Mapping):
        doc = models
    else:  # fits do not know which inputs are DVs: the role is left blank, not guessed
        doc = models_document({}, list(models))
        for m in doc["models"]:
            m["input"] = ""
    # The run directory names the run (a models.json without an id: the folder it is in).
    matrix = build_matrix([Source(path.parent.name, doc)], interval_s)
    return write_matrix_csv(path, matrix)
