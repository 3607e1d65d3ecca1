"""python-control transfer functions of a ``models.json`` (optional: ``pip install control``).

python-control has no pure delay in a continuous transfer function, so each model comes
with its deadtime beside it, and optionally a Padé approximation multiplied in.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from agent.errors import StepAgentError
from agent.identify.models import ProcessModel

__all__ = ["ControlModel", "transfer_functions"]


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
    """

    pv: str
    mv: str
    tf: Any
    deadtime_s: float
    with_delay: Any


def transfer_functions(
    document: Mapping[str, Any], pade_order: int | None = None
) -> list[ControlModel]:
    """Every model of a ``models.json`` document as python-control objects.

    Parameters
    ----------
    document
        The parsed ``models.json``.
    pade_order
        Order of the Padé approximation of the deadtime, or ``None`` for none.

    Raises
    ------
    StepAgentError
        When python-control is not installed.
    """
    try:
        import control
    except ImportError:
        raise StepAgentError(
            "python-control is not installed: pip install control (or stepagent[control])"
        ) from None
    out = []
    for m in document["models"]:
        model = ProcessModel(
            m["type"],
            m["gain"],
            m["deadtime_s"],
            m["lag_s"],
            m.get("lag2_s", 0.0),
            m.get("lead_s", 0.0),
        )
        num, den = model.transfer()
        tf = control.tf(num, den)
        delayed = None
        if pade_order is not None and model.deadtime_s > 0:
            pn, pd = control.pade(model.deadtime_s, pade_order)
            delayed = tf * control.tf(pn, pd)
        out.append(ControlModel(m["pv"], m["mv"], tf, model.deadtime_s, delayed))
    return out
