"""Password checks kept off the safety path: a small pool of their own with a bounded
queue, behind a limiter of failed attempts per user name and per client address.

An argon2 check costs about 180 ms of a core and 64 MiB. Run in the event loop's default
thread pool, a flood of wrong sign-ins would queue every database call behind it (a
STOP, a run's end); here it runs only in :class:`PasswordPool`'s few threads, and when
they are busy and their queue is full a sign-in is answered at once (503 with
``Retry-After``), never queued without end. Those threads run at the lowest CPU priority
the kernel gives (Linux: ``nice`` 19, for the thread alone): on a machine whose cores the
hashing could fill, the event loop (a STOP, a run's scans and its end) is served first.
Before any password is checked the limiter refuses a user name or an address locked
after too many failures (429 with ``Retry-After``, whatever the password); an admin can
lift a lockout. Approval signatures check a password too: they go through the same pool
and the same limiter.

The limiter's state is in the memory of this service process: instances sharing one
database count their failures apart, and a restart lifts every lockout. Behind a proxy
every client has the proxy's address (one address's threshold then covers them all).
"""

from __future__ import annotations

import asyncio
import math
import threading
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass
from typing import Any, Literal, TypeVar

from agent.errors import SignInBusyError, SignInLockedError
from agent.service.workers import Workers

__all__ = ["Limiter", "Lockout", "PasswordPool", "SignIn", "SignInLimits"]

T = TypeVar("T")
Kind = Literal["user", "address"]
MAX_KEYS = 10_000  # names or addresses with failures remembered, each (a flood's bound)


@dataclass(frozen=True)
class SignInLimits:
    """How sign-ins are held back (settings ``STEPAGENT_SIGNIN_*``).

    Attributes
    ----------
    max_failures
        Failed attempts of one user name within ``window_s`` that lock it.
    max_failures_per_address
        Failed attempts from one client address within ``window_s`` that lock it.
    window_s
        How far back failures count, s.
    lockout_s
        How long a lockout lasts, s.
    workers
        Threads checking passwords (each argon2 check takes one, and 64 MiB).
    queue
        Checks that may wait for a worker; one more is answered at once, refused.
    """

    max_failures: int = 5
    max_failures_per_address: int = 50
    window_s: float = 300.0
    lockout_s: float = 900.0
    workers: int = 2
    queue: int = 8


@dataclass(frozen=True)
class Lockout:
    """A user name or a client address locked out of signing in.

    Attributes
    ----------
    kind
        ``"user"`` or ``"address"``.
    key
        The user name or the address.
    failures
        Failed attempts that locked it.
    remaining_s
        Until it is lifted by itself, s.
    """

    kind: Kind
    key: str
    failures: int
    remaining_s: float

    def to_dict(self) -> dict[str, object]:
        """The API's view of it."""
        return {
            "kind": self.kind,
            "key": self.key,
            "failures": self.failures,
            "remaining_s": round(self.remaining_s, 1),
        }


class _Counts:
    """Failure times and lockouts of one kind of key, bounded in size."""

    def __init__(self, kind: Kind, threshold: int) -> None:
        self.kind: Kind = kind
        self.threshold = threshold
        self.failures: dict[str, deque[float]] = {}
        self.locked: dict[str, tuple[float, int]] = {}  # key -> (until, failures), monotonic

    def prune(self, now: float, window_s: float) -> None:
        for key in [k for k, (until, _) in self.locked.items() if until <= now]:
            del self.locked[key]
        for key in [k for k, times in self.failures.items() if times[-1] <= now - window_s]:
            del self.failures[key]

    def fail(self, key: str, now: float, limits: SignInLimits) -> Lockout | None:
        if len(self.failures) >= MAX_KEYS:
            self.prune(now, limits.window_s)
            while len(self.failures) >= MAX_KEYS:  # still full: forget the oldest
                del self.failures[next(iter(self.failures))]
        times = self.failures.setdefault(key, deque(maxlen=self.threshold))
        times.append(now)
        recent = sum(1 for t in times if t > now - limits.window_s)
        if recent < self.threshold:
            return None
        del self.failures[key]
        self.locked[key] = (now + limits.lockout_s, recent)
        return Lockout(self.kind, key, recent, limits.lockout_s)


class Limiter:
    """Failed sign-ins counted per user name and per client address; too many within
    the window lock the name (or the address) for a while.

    Parameters
    ----------
    limits
        The thresholds, window and lockout.
    clock
        Monotonic seconds (injected by tests).
    """

    def __init__(self, limits: SignInLimits, clock: Callable[[], float] = time.monotonic) -> None:
        self.limits = limits
        self._clock = clock
        self._users = _Counts("user", limits.max_failures)
        self._addresses = _Counts("address", limits.max_failures_per_address)

    def check(self, name: str, address: str) -> None:
        """Refuse a locked name or address before its password is checked.

        Raises
        ------
        SignInLockedError
            Saying which and for how long (``retry_after_s``).
        """
        now = self._clock()
        for counts, key in ((self._users, name), (self._addresses, address)):
            held = counts.locked.get(key)
            if held is None:
                continue
            until, failures = held
            if until <= now:
                del counts.locked[key]
                continue
            what = f"user {name!r}" if counts is self._users else f"address {address}"
            raise SignInLockedError(
                f"sign-in of {what} is locked for {math.ceil(until - now)} s after {failures}"
                " failed attempts (an admin can lift it)",
                retry_after_s=until - now,
            )

    def failed(self, name: str, address: str) -> list[Lockout]:
        """A wrong password: counted; returns the lockouts it started (to be audited)."""
        now = self._clock()
        started = [
            self._users.fail(name, now, self.limits),
            self._addresses.fail(address, now, self.limits),
        ]
        return [lock for lock in started if lock is not None]

    def succeeded(self, name: str) -> None:
        """The right password: the name's failures are forgotten (not the address's)."""
        self._users.failures.pop(name, None)

    def lift(self, kind: Kind, key: str) -> bool:
        """An admin lifts a lockout (and forgets the failures); False when none."""
        counts = self._users if kind == "user" else self._addresses
        counts.failures.pop(key, None)
        return counts.locked.pop(key, None) is not None

    def lockouts(self) -> list[Lockout]:
        """Every lockout in force, users first."""
        now = self._clock()
        out: list[Lockout] = []
        for counts in (self._users, self._addresses):
            counts.prune(now, self.limits.window_s)
            out += [
                Lockout(counts.kind, key, failures, until - now)
                for key, (until, failures) in sorted(counts.locked.items())
            ]
        return out


class PasswordPool:
    """Password checks in threads of their own (at the lowest CPU priority), at most
    ``workers + queue`` at a time.

    Parameters
    ----------
    workers
        Threads (each check holds one for the hash's time and memory).
    queue
        Checks that may wait for a thread.
    """

    def __init__(self, workers: int = 2, queue: int = 8) -> None:
        self._executor = Workers(workers, "password", lowest=True)
        self.capacity = workers + queue
        self._lock = threading.Lock()
        self._taken = 0
        self._closed = False
        self._closing = asyncio.Event()

    @property
    def taken(self) -> int:
        """Checks running or waiting now."""
        return self._taken

    async def run(self, work: Callable[[], T]) -> T:
        """``work()`` in a thread of the pool.

        Raises
        ------
        SignInBusyError
            At once, when ``capacity`` checks are running or waiting already; when the
            pool is closed (the service stopping), also for a check that was waiting.
        """
        with self._lock:
            if self._closed:
                raise _stopping()
            if self._taken >= self.capacity:
                raise SignInBusyError(
                    "too many sign-ins at once: try again in a second", retry_after_s=1.0
                )
            self._taken += 1
        try:
            future = self._executor.submit(work)
        except BaseException:
            self._give_back()
            raise
        # Its slot is given back when the work ends, not when the caller stops waiting:
        # a client that hangs up does not free a thread that is still hashing.
        future.add_done_callback(self._give_back)
        checked: asyncio.Future[Any] = asyncio.wrap_future(future)
        closing: asyncio.Future[Any] = asyncio.ensure_future(self._closing.wait())
        try:
            await asyncio.wait({checked, closing}, return_when=asyncio.FIRST_COMPLETED)
        finally:
            closing.cancel()
        if not checked.done():  # closed while it waited or ran: answered now, not after
            checked.cancel()
            raise _stopping()
        if checked.cancelled():  # dropped by close() from another thread
            raise _stopping()
        got: T = checked.result()
        return got

    def _give_back(self, _future: Future[Any] | None = None) -> None:
        with self._lock:
            self._taken -= 1

    def close(self) -> None:
        """Stop taking work: the checks waiting or running are answered at once with
        :class:`SignInBusyError` (the service stopping; a running one's thread ends its
        hash by itself, its result unused). From the event loop's thread."""
        with self._lock:
            self._closed = True
        self._closing.set()
        self._executor.shutdown()


def _stopping() -> SignInBusyError:
    return SignInBusyError("the service is stopping: no sign-in now", retry_after_s=5.0)


class SignIn:
    """Every password check of the service: the limiter first, then the pool.

    Parameters
    ----------
    limits
        Thresholds, window, lockout, workers and queue.
    on_lockout
        Told of each lockout as it starts, with the name and the address of the attempt
        that started it (the service audits it: one row per lockout, not per attempt).
    clock
        Monotonic seconds (injected by tests).
    """

    def __init__(
        self,
        limits: SignInLimits,
        on_lockout: Callable[[Lockout, str, str], None] = lambda *_: None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.limiter = Limiter(limits, clock)
        self.pool = PasswordPool(limits.workers, limits.queue)
        self._on_lockout = on_lockout

    async def attempt(self, name: str, address: str, work: Callable[[], T | None]) -> T | None:
        """``work()`` (a password check: ``None`` when wrong) unless ``name`` or
        ``address`` is locked out; a wrong password counted against both.

        Raises
        ------
        SignInLockedError
            The name or the address is locked out (nothing checked).
        SignInBusyError
            The pool is full (nothing checked, nothing counted).
        """
        self.limiter.check(name, address)
        got = await self.pool.run(work)
        if got is None:
            for lock in self.limiter.failed(name, address):
                self._on_lockout(lock, name, address)
        else:
            self.limiter.succeeded(name)
        return got

    def close(self) -> None:
        """Stop the pool (first thing when the service stops: no check then holds a
        request open, or a core, while the runs go back and the API closes)."""
        self.pool.close()
