"""The tokens this service has lately seen good: STOP's memory for when the database
does not answer.

Every signed-in request reads its token's user from the database. A STOP must not wait
on a database that does not answer (:meth:`~agent.service.db.Database.run_reserved`
bounds it), and a STOP is the one request whose worst misuse is safe: it ends a test
and walks the MVs back. So a STOP whose token the database cannot judge in time is
judged by what this service last read of it — a token it verified within
:data:`SEEN_FOR_S`, with that user's role as it was — and by nothing else. A token
signed out, or a user removed or given another role, through this service is forgotten
at once.
"""

from __future__ import annotations

import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass

from agent.service.users import User, token_digest

__all__ = ["MAX_SEEN", "SEEN_FOR_S", "SeenTokens"]

#: How long a token verified good counts for a STOP the database cannot judge, s.
SEEN_FOR_S = 900.0
#: Most tokens remembered (the oldest forgotten first).
MAX_SEEN = 10_000


@dataclass(frozen=True)
class _Seen:
    user: User
    at: float  # monotonic s


class SeenTokens:
    """The tokens verified good lately, by digest (never the token itself).

    Parameters
    ----------
    clock
        Monotonic seconds (injected by tests).
    """

    def __init__(self, clock: Callable[[], float] = time.monotonic) -> None:
        self._clock = clock
        self._seen: OrderedDict[str, _Seen] = OrderedDict()

    def note(self, token: str, user: User) -> None:
        """``token`` was just verified good, as ``user`` (with their role now)."""
        key = token_digest(token)
        self._seen[key] = _Seen(user, self._clock())
        self._seen.move_to_end(key)
        while len(self._seen) > MAX_SEEN:
            self._seen.popitem(last=False)

    def recall(self, token: str) -> User | None:
        """The user ``token`` was verified as within :data:`SEEN_FOR_S`, else ``None``."""
        seen = self._seen.get(token_digest(token))
        if seen is None or self._clock() - seen.at > SEEN_FOR_S:
            return None
        return seen.user

    def forget(self, token: str) -> None:
        """``token`` signed out: not recalled any more."""
        self._seen.pop(token_digest(token), None)

    def forget_user(self, name: str) -> None:
        """Every token of user ``name`` (removed, or given another role) forgotten."""
        for key in [k for k, s in self._seen.items() if s.user.name == name]:
            del self._seen[key]
