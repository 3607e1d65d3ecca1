"""``models.json``: the fitted models of a run, schema-versioned for MPC and tuning tools.

Layout (``stepagent.models/2``)::

    {"schema": "stepagent.models/2",
     "run": {"id": ..., "plan": ..., "scan_s": ..., "start": ..., "end": ..., "state": ...},
     "models": [{"pv": ..., "mv": ..., "type": "fopdt" | "integrating" | "sopdt",
                 "gain": ..., "gain_fraction": ..., "deadtime_s": ..., "lag_s": ...,
                 "ci95": {"gain": [lo, hi], ...}, "grade": "A".."D" | "-",
                 "warnings": [{"code": ..., "message": ..., "numbers": {...}}, ...],
                 ...}]}

Version 2 (this): each warning is an object — its ``code`` to act on, its ``message`` to
read and the ``numbers`` it quotes; version 1 had ``"code: message"`` strings.

A run's models also carry ``units``, ``settling_time_s``, ``coefficients``, ``test``,
``conditions``, ``tuning`` and ``operating_point`` (added by
:func:`agent.run.fits.fitting.fit_run`, which knows the plan and the data), and a
controlled PV ``expected_gain``. Each model has ``gain_ci95_rel`` and
``dynamics_ci95_rel``, the grade's two terms, and ``covariance`` (``parameters``, the
fit's own, and their ``matrix``): what the step response's 95 % band is drawn from, so a
catalog's model can draw its band without the run. The ``run`` of a plan
with ``stop_when`` says how the test ``ended`` (``sufficient``, ``planned_end``,
``extended_end``) and ``stop_when`` (the target, whether the whole test's fit meets it,
pair by pair); a test whose signal soft CV limits changed has ``signal_as_written``.
These are additions: version 2 still.

Gains are in engineering units (PV units per MV unit; integrating: per second);
``gain_fraction`` is dimensionless (fraction of PV range per fraction of MV range, from
the tags' EURange), ``null`` when a range is unknown. Times are seconds.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from agent.identify import FitResult

__all__ = ["SCHEMA", "models_document"]

SCHEMA = "stepagent.models/2"


def models_document(run: Mapping[str, Any], results: Sequence[FitResult]) -> dict[str, Any]:
    """The ``models.json`` document of a run.

    Parameters
    ----------
    run
        Facts of the run (id, plan, scan, start, end, ...).
    results
        One fit per CV.
    """
    models: list[dict[str, Any]] = []
    for r in results:
        models.extend(r.to_dict()["models"])
    return {"schema": SCHEMA, "run": dict(run), "models": models}
