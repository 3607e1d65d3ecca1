"""The safety kernel: everything a plant write or a return passes through, and nothing else.

The approval that bounds a test (:mod:`~agent.run.kernel.approval`) and the leases that keep
two runs off one MV (:mod:`~agent.run.kernel.lease`); the guard, the only caller of the write
gateway (:mod:`~agent.run.kernel.guard`); what ends a test (:mod:`~agent.run.kernel.monitor`,
:mod:`~agent.run.kernel.stopswitch`) and what holds or reverses a designed move
(:mod:`~agent.run.kernel.relief`); the way back (:mod:`~agent.run.kernel.returning`); the run's
states and their only transitions (:mod:`~agent.run.kernel.state`), and what a journal says
about the MVs for recovery (:mod:`~agent.run.kernel.facts`).

It writes the record (:mod:`agent.run.record`: every write journalled and fsynced before it
is sent, each MV's value in force) and waits on the record's clock; nothing else in
:mod:`agent` is below it. A reviewer of a safety change reads this package, the record's
journal and clock, and :mod:`agent.dcs.gateway`.
"""
