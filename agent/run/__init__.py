"""The test run: the guard, the journal (and, next, the state machine and recorder)."""

from agent.run.guard import Gateway, Guard, WriteRecord
from agent.run.journal import Journal

__all__ = ["Gateway", "Guard", "Journal", "WriteRecord"]
