"""The safety kernel: everything a plant write or a return passes through, and nothing else.

The approval that bounds a test (:mod:`~agent.run.kernel.approval`, signed with
:mod:`~agent.run.kernel.keys`, over the envelope of :mod:`~agent.run.kernel.envelope`)
and the leases that keep two runs off one MV (:mod:`~agent.run.kernel.lease`); the
guard, the only caller of the write gateway (:mod:`~agent.run.kernel.guard`, its records
and late writes in :mod:`~agent.run.kernel.writes`), and the one place that gateway is
built (:mod:`~agent.run.kernel.plant`); what ends a test
(:mod:`~agent.run.kernel.monitor`, :mod:`~agent.run.kernel.stopswitch`) and what holds
or reverses a designed move (:mod:`~agent.run.kernel.relief`); the way back
(:mod:`~agent.run.kernel.returning`); the run's states and their only transitions
(:mod:`~agent.run.kernel.state`), and what a journal says about the MVs for recovery
(:mod:`~agent.run.kernel.facts`).

It writes the record (:mod:`agent.run.record`: every write journalled and fsynced
before it is sent, each MV's value in force) and waits on the record's clock; it never
imports the fits or the runner above it. A reviewer of a safety change reads this
package, the record's journal, clock and shield, and :mod:`agent.dcs.gateway`.
"""
