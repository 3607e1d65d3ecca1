"""Model identification: from recorded MV/PV data to models a control engineer trusts.

Pure numerics (numpy, scipy, pandas): no OPC UA, no settings, no I/O. Times in seconds,
values in engineering units; ``u[k]`` is held over ``[t_k, t_k + ts)`` and ``y[k]`` is
sampled at ``t_k`` (see :mod:`agent.lti`). Unusable records raise
:class:`~agent.errors.IdentificationError` (re-exported here).

Public surface::

    from agent.identify import fit
    result = fit(pv_record, {"TIC-101.OP": op_record}, ts=6.0)
    result.paths[0].model.gain, result.paths[0].ci95["gain"], result.paths[0].grade
"""

from agent.errors import IdentificationError
from agent.identify.estimate import fit
from agent.identify.models import ModelType, ProcessModel, StepResponse
from agent.identify.options import FitOptions
from agent.identify.results import FitMetrics, FitResult, FitWarning, PathResult, StructureChoice

__all__ = [
    "FitMetrics",
    "FitOptions",
    "FitResult",
    "FitWarning",
    "IdentificationError",
    "ModelType",
    "PathResult",
    "ProcessModel",
    "StepResponse",
    "StructureChoice",
    "fit",
]
