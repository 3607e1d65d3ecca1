"""Fixtures and helpers shared by every test package."""

from __future__ import annotations

import asyncio
import gc
import itertools
import os
import shutil
import tempfile
from collections.abc import AsyncIterator, Iterator
from pathlib import Path

# One BLAS thread per process, set before NumPy loads: the suite runs a worker per core
# and fits in threads beside the event loop, and OpenBLAS's own threads then fight them
# (a 4-MV, 20,000-sample fit measured 1.48 s with two threads and 1.21 s with one on a
# quiet machine, 4-7 s against 1.4 s with the other core busy). A value set outside wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import fastapi.dependencies.models as fastapi_dependencies
import pytest
from argon2 import PasswordHasher
from hypothesis import settings

from agent.service import users
from agent.sim import SimServer, free_loopback_port

free_port = free_loopback_port  # the name the tests use

SERVER_TIMEOUT = 60.0  # s, to start or stop a simulated server


async def serving(srv: SimServer) -> AsyncIterator[SimServer]:
    """Start a simulated server, hand it over, stop it; each step under a timeout."""
    async with asyncio.timeout(SERVER_TIMEOUT):
        await srv.start()
    try:
        yield srv
    finally:
        async with asyncio.timeout(SERVER_TIMEOUT):
            await srv.stop()


# Property tests are deterministic by default (the same examples every run, no example
# database); STEPAGENT_HYPOTHESIS=explore searches afresh, e.g. before a release.
settings.register_profile("deterministic", derandomize=True, database=None, print_blob=True)
settings.register_profile("explore", derandomize=False)
settings.load_profile(os.environ.get("STEPAGENT_HYPOTHESIS", "deterministic"))


#: argon2id at its smallest (1 pass over 1 MiB, ~1 ms): the tests sign in hundreds of
#: times, and each check at the service's own cost (3 passes over 64 MiB) took 0.2-0.4 s
#: of a core, a minute of the suite. The same code hashes and verifies; the service's
#: own parameters are asserted by the tests marked ``real_argon2``, which keep them.
QUICK_HASHER = PasswordHasher(time_cost=1, memory_cost=1024, parallelism=1)


@pytest.fixture(autouse=True)
def quick_password_hashing(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> None:
    """Every test but those marked ``real_argon2`` hashes passwords at the smallest cost."""
    if request.node.get_closest_marker("real_argon2") is None:
        monkeypatch.setattr(users, "_HASHER", QUICK_HASHER)


#: Where the tests' temporary directories go when the machine has a RAM disk: the run
#: writes its journal and data rows with an fsync each (durable on a plant's disk), and on
#: a disk shared by two test workers those fsyncs took a fifth of a lockstep run's time.
RAM_DISK = Path("/dev/shm")


@pytest.hookimpl(tryfirst=True)
def pytest_configure(config: pytest.Config) -> None:
    """The temporary directories on the RAM disk (one of this session's own), unless
    ``--basetemp`` is given or there is none; xdist's workers get theirs inside it."""
    if config.option.basetemp or hasattr(config, "workerinput"):
        return
    if not (RAM_DISK.is_dir() and os.access(RAM_DISK, os.W_OK)):
        return
    base = tempfile.mkdtemp(prefix="stepagent-tests-", dir=RAM_DISK)
    config.option.basetemp = base
    config.add_cleanup(lambda: shutil.rmtree(base, ignore_errors=True))


#: FastAPI's caches of what kind of callable each dependency and endpoint is, kept per
#: function object (4,096 of them): every service a test serves makes new endpoint
#: closures, each holding its service and through it the simulated plant's OPC UA address
#: space, 130,000 objects a service kept alive by the cache. Dozens of them made every full
#: collection of a test worker slower (0.7 s a collection after one, 1.6 s after
#: eighteen), and the service collects once at each start (agent/service/heap.py).
_FASTAPI_CALLABLE_CACHES = (
    "_is_gen_callable_cached",
    "_is_async_gen_callable_cached",
    "_is_coroutine_callable_cached",
)


def release_served_apps() -> None:
    """Forget the endpoints of the apps served so far (a served app lives in one
    process for good; a test worker serves hundreds, one after the other)."""
    for name in _FASTAPI_CALLABLE_CACHES:
        cached = getattr(fastapi_dependencies, name, None)
        if cached is not None:  # another FastAPI may keep no such cache
            cached.cache_clear()


#: Tests between two collections of the whole heap (one of 0.5-0.7 s).
REFREEZE_EVERY = 50
_tests_ended = itertools.count(1)  # in this worker


@pytest.fixture(autouse=True)
def heap_settled_between_tests() -> Iterator[None]:
    """After each test: the apps it served are not kept alive by FastAPI's caches, its
    garbage is collected, and what is still alive is frozen (:func:`gc.freeze`).

    A full collection walks every object of the worker that is not frozen: the
    libraries' ~700,000 of them, for each simulated server's 130,000 of garbage a test
    leaves (0.5-0.7 s a collection; 18 % of a lockstep run test's CPU, 30 % of a service
    test's). Frozen, the worker's long-lived heap is walked no more: a collection walks
    what the running test made (a service keeps the heap as the worker froze it,
    agent/service/heap.py). With the long-lived heap out of its count, a full collection
    would come about ten times as often by the default thresholds; one in a hundred of
    the middle generation's, not one in ten, keeps it to about one a test.

    What a test leaves alive until the next one starts (pytest's hold on its fixtures
    and reports, some 1,000 objects a test) would stay frozen once it is garbage, so
    every :data:`REFREEZE_EVERY` tests the whole heap is unfrozen and collected first.
    """
    yield
    release_served_apps()
    if next(_tests_ended) % REFREEZE_EVERY == 0:
        gc.unfreeze()
    gc.collect()
    gc.freeze()
    gc.set_threshold(700, 10, 100)
