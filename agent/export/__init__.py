"""What a run hands on: ``models.json``, step-response CSV, report, and the model matrix
an MPC package imports (``stepagent export``: DMCplus-style ``.mdl``, CSV, MATLAB,
python-control).

Public surface::

    from agent.export import models_document, write_step_responses, write_report
    from agent.export import build_matrix, load_source, ModelMatrix
"""

from agent.export.matrix import ModelMatrix, build_matrix, load_source
from agent.export.models import SCHEMA, models_document
from agent.export.report import summary_text, write_report
from agent.export.step_csv import write_step_responses

__all__ = [
    "SCHEMA",
    "ModelMatrix",
    "build_matrix",
    "load_source",
    "models_document",
    "summary_text",
    "write_report",
    "write_step_responses",
]
