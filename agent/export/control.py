"""python-control transfer functions of a ``models.json`` or a model matrix (optional:
``pip install control``, or ``stepagent[control]``).

Each model has its **exact** discrete form at an interval (``ProcessModel.discrete_tf``:
deadtime included as whole and fractional delays, a ``TransferFunction`` with ``dt``), the
delay-free continuous form with the deadtime beside it, and — only on request — the
continuous form times a Padé approximation of the deadtime (its step response off by up
to 10.9, 5.5, 3.7 % of K at orders 1, 2, 3 for K e^{-60s}/(90s+1); 16.7, 8.5, 5.7 % where
deadtime = lag, 300 s; the discrete form within 4e-15·K of the exact response). The
grade, the role (``mv`` or ``dv``) and the cascade ``secondary`` travel with it.

The ``control`` export format is a pickle of plain data (a dict; its layout in
:func:`write_control`), python-control's own objects inside.
"""

from __future__ import annotations

import pickle
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from agent.errors import StepAgentError
from agent.export.matrix import ModelMatrix, model_of
from agent.identify.models import ProcessModel

__all__ = ["ControlModel", "matrix_systems", "transfer_functions", "write_control"]


@dataclass(frozen=True)
class ControlModel:
    """One model as python-control sees it.

    Attributes
    ----------
    pv, mv
        The path.
    tf
        ``control.TransferFunction`` of the delay-free part (time in seconds).
    deadtime_s
        The deadtime, s.
    with_delay
        ``tf`` times a Padé approximation of the deadtime (``None`` without ``pade_order``).
    discrete
        The exact discrete model at ``interval_s``, deadtime included (``None`` without
        an interval).
    interval_s
        Its sample time, s.
    grade, role
        The model's grade (A..D, ``-``) and its input's role (``mv`` or ``dv``).
    secondary
        The cascade conversion (``sp``, ``sp_per_op``, ...), when the model has one.
    """

    pv: str
    mv: str
    tf: Any
    deadtime_s: float
    with_delay: Any
    discrete: Any = None
    interval_s: float | None = None
    grade: str = "-"
    role: str = "mv"
    secondary: Mapping[str, Any] | None = None


def _control() -> ModuleType:
    try:
        import control
    except ImportError:  # an optional dependency (the 'control' extra)
        raise StepAgentError(
            "python-control is not installed: pip install control (or stepagent[control])"
        ) from None
    module: ModuleType = control
    return module


def _discrete(control: ModuleType, model: ProcessModel, interval_s: float) -> Any:
    """``control.tf`` of the exact discrete model (``z⁻¹`` coefficients padded to one
    length are the same numbers in descending powers of ``z``)."""
    b, a = model.discrete_tf(interval_s)
    width = max(len(b), len(a))
    b = np.pad(np.asarray(b, dtype=float), (0, width - len(b)))
    a = np.pad(np.asarray(a, dtype=float), (0, width - len(a)))
    return control.tf(b, a, interval_s)


def _delayed(control: ModuleType, tf: Any, deadtime_s: float, pade_order: int | None) -> Any:
    if pade_order is None:
        return None
    if deadtime_s <= 0:
        return tf
    pn, pd = control.pade(deadtime_s, pade_order)
    return tf * control.tf(pn, pd)


def transfer_functions(
    document: Mapping[str, Any],
    pade_order: int | None = None,
    interval_s: float | None = None,
) -> list[ControlModel]:
    """Every model of a ``models.json`` document as python-control objects.

    Parameters
    ----------
    document
        The parsed ``models.json``.
    pade_order
        Order of the Padé approximation of the deadtime, or ``None`` for none.
    interval_s
        Sample time of the exact discrete form, s (default: the run's ``scan_s``, if any).

    Raises
    ------
    StepAgentError
        When python-control is not installed.
    """
    control = _control()
    if interval_s is None:
        interval_s = document.get("run", {}).get("scan_s")
    out = []
    for m in document["models"]:
        model = model_of(m)
        num, den = model.transfer()
        tf = control.tf(num, den)
        out.append(
            ControlModel(
                m["pv"],
                m["mv"],
                tf,
                model.deadtime_s,
                _delayed(control, tf, model.deadtime_s, pade_order),
                _discrete(control, model, float(interval_s)) if interval_s else None,
                float(interval_s) if interval_s else None,
                str(m.get("grade", "-")),
                str(m.get("input", "mv")),
                m.get("secondary"),
            )
        )
    return out


def matrix_systems(matrix: ModelMatrix, pade_order: int | None = None) -> dict[str, Any]:
    """The matrix as python-control systems (the layout :func:`write_control` saves).

    Parameters
    ----------
    matrix
        The model matrix.
    pade_order
        Order of a Padé approximation of each deadtime, or ``None`` for none.
    """
    control = _control()
    systems: dict[str, Any] = {}
    for c in matrix.ordered():
        used = c.include and c.model is not None
        model = c.model if used else None
        tf = control.tf(*model.transfer()) if model is not None else control.tf([0.0], [1.0])
        systems[f"{c.cv}/{c.independent}"] = {
            "cv": c.cv,
            "independent": c.independent,
            "role": c.role,
            "grade": c.grade,
            "include": c.include,
            "reason": c.reason,
            "secondary": dict(c.secondary) if c.secondary else None,
            "units": c.units,
            "deadtime_s": model.deadtime_s if model is not None else 0.0,
            "continuous": tf,
            "discrete": (
                _discrete(control, model, matrix.interval_s)
                if model is not None
                else control.tf([0.0], [1.0], matrix.interval_s)
            ),
            "with_delay": _delayed(control, tf, model.deadtime_s, pade_order) if model else None,
        }
    return {
        "interval_s": matrix.interval_s,
        "n_coefficients": matrix.n_coefficients,
        "cvs": list(matrix.cvs),
        "independents": list(matrix.independents),
        "roles": [matrix.role(i) for i in matrix.independents],
        "systems": systems,
    }


def write_control(path: Path, matrix: ModelMatrix, pade_order: int | None = None) -> Path:
    """Pickle the matrix's python-control systems: a dict with ``interval_s``,
    ``n_coefficients``, ``cvs``, ``independents``, ``roles`` and ``systems`` — per
    ``"<CV>/<independent>"`` its ``discrete`` (exact, ``dt`` = the interval),
    ``continuous`` (delay-free) and ``deadtime_s``, ``with_delay`` (Padé, ``None`` unless
    asked), ``role``, ``grade``, ``include``, ``reason``, ``secondary`` and ``units``.

    Parameters
    ----------
    path
        The file (written whole or not at all).
    matrix
        The model matrix.
    pade_order
        Order of a Padé approximation of each deadtime, or ``None`` for none.

    Raises
    ------
    StepAgentError
        When python-control is not installed.
    """
    data = matrix_systems(matrix, pade_order)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(pickle.dumps(data))
    tmp.replace(path)
    return path
