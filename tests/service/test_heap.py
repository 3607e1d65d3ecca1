"""The service's heap settled for its life (agent/service/heap.py): frozen once started,
unfrozen after; a host process that froze its own heap keeps it as it froze it."""

from __future__ import annotations

import gc

from agent.service.heap import settled_heap


def test_a_service_freezes_its_heap_while_it_serves_and_unfreezes_it_after() -> None:
    """A process with nothing frozen (the service's own): the live heap frozen in the
    block (its collections walk only what is made since), nothing frozen after."""
    gc.unfreeze()  # as a service's process is at its start (the test worker froze its own)
    with settled_heap():
        assert gc.get_freeze_count() > 0
    assert gc.get_freeze_count() == 0


def test_a_heap_its_host_froze_stays_frozen_through_and_after() -> None:
    """A host that froze its heap before serving (a test worker): the block neither
    collects, freezes more, nor unfreezes what the host froze."""
    gc.freeze()
    frozen = gc.get_freeze_count()
    with settled_heap():
        assert gc.get_freeze_count() == frozen
    assert gc.get_freeze_count() == frozen
