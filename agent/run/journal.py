"""The run's journal: every write recorded, and fsynced, before it is sent.

One JSON object per line in ``journal.jsonl`` of the run directory. A run that dies is
found from it at the next start (the last ``intent`` without its ``written``, the values
the MVs had before the test). Appending is the only operation; nothing is rewritten.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

__all__ = ["Journal"]


class Journal:
    """An append-only, fsynced JSON-lines file.

    Parameters
    ----------
    path
        The journal file (created with its directory when missing).
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        path.parent.mkdir(parents=True, exist_ok=True)
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o640)

    def append(self, record: dict[str, Any]) -> None:
        """Write one record and fsync it before returning."""
        line = (json.dumps(record, sort_keys=True, default=str) + "\n").encode()
        os.write(self._fd, line)
        os.fsync(self._fd)

    def close(self) -> None:
        """Close the file (records already written stay on disk)."""
        os.close(self._fd)

    @staticmethod
    def read(path: Path) -> list[dict[str, Any]]:
        """All complete records of a journal (a torn last line is ignored)."""
        out: list[dict[str, Any]] = []
        if not path.is_file():
            return out
        for line in path.read_text(encoding="utf-8").splitlines():
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError:
                break
        return out
