"""The test plan an operator approves: what may move, how far, and what is watched.

A plan (``config/plans/*.yaml``) names the server, the tag map and the DCS's mode
numbers, each MV with its envelope and signal, the CVs with hard limits, the DVs to
record, the scan, the longest test and the checks' settings. It is validated with one
message per bad field (name, value, why), including combinations no engineer should
approve: inverted limits, an amplitude that cannot fit, a hold shorter than the scan, a
closed-loop test that writes an OP, an open-loop test that writes an SP.

Tag convention: a logical tag ``TAG.PARAM`` maps to the string NodeId ``TAG.PARAM`` in
the plan's namespace URI unless the tag map says otherwise.

The models, a module a concern: :mod:`~agent.plan.fields` (the strict base, the number
types), :mod:`~agent.plan.server` (the DCS and the connection), :mod:`~agent.plan.variables`
(MVs and CVs), :mod:`~agent.plan.loops`, :mod:`~agent.plan.run` (the run, the heartbeat,
the checks), :mod:`~agent.plan.stop` (``stop_when``), :mod:`~agent.plan.whole` (the plan
and its cross-field checks) and :mod:`~agent.plan.parse` (from YAML).
"""

# The models that are not in __all__ were importable from agent.plan before it became a
# package; they stay so (``X as X``: an explicit re-export).
from agent.plan.fields import Finite as Finite
from agent.plan.fields import ModeName as ModeName
from agent.plan.fields import NonNegative as NonNegative
from agent.plan.fields import Positive as Positive
from agent.plan.loops import LoopPlan
from agent.plan.parse import load_plan, parse_plan
from agent.plan.run import ChecksPlan as ChecksPlan
from agent.plan.run import HeartbeatPlan, RunPlan
from agent.plan.server import ConnectionPlan as ConnectionPlan
from agent.plan.server import ServerPlan as ServerPlan
from agent.plan.stop import REFIT_BOUNDS_S, StopPlan
from agent.plan.variables import CvPlan, MvPlan
from agent.plan.variables import PriorPlan as PriorPlan
from agent.plan.variables import SignalPlan as SignalPlan
from agent.plan.variables import TuningPlan as TuningPlan
from agent.plan.whole import Plan

__all__ = [
    "REFIT_BOUNDS_S",
    "CvPlan",
    "HeartbeatPlan",
    "LoopPlan",
    "MvPlan",
    "Plan",
    "RunPlan",
    "StopPlan",
    "load_plan",
    "parse_plan",
]
