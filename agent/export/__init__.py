"""What a run hands on: ``models.json``, step-response CSV, report, python-control objects.

Public surface::

    from agent.export import models_document, write_step_responses, write_report
"""

from agent.export.models import SCHEMA, models_document
from agent.export.report import summary_text, write_report
from agent.export.step_csv import write_step_responses

__all__ = [
    "SCHEMA",
    "models_document",
    "summary_text",
    "write_report",
    "write_step_responses",
]
