"""The test run: approval, the guard, the journal (next: state machine and recorder)."""

from agent.run.approval import Approval, approve, plan_hash
from agent.run.guard import Gateway, Guard, WriteRecord
from agent.run.journal import Journal

__all__ = ["Approval", "Gateway", "Guard", "Journal", "WriteRecord", "approve", "plan_hash"]
