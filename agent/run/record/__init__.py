"""The record: what a run writes down, and when.

The run's clocks (:mod:`~agent.run.record.clock`, lockstep or wall) and the work that
must finish under cancellation (:mod:`~agent.run.record.shield`); each MV's value in
force (:mod:`~agent.run.record.inforce`) and the scans put on the grid
(:mod:`~agent.run.record.recorder`, :mod:`~agent.run.record.tail`); the journal and its
typed events (:mod:`~agent.run.record.journal`, :mod:`~agent.run.record.events`,
:mod:`~agent.run.record.runstate`), written so they survive power loss
(:mod:`~agent.run.record.durable`); and the run's directory that holds them all
(:mod:`~agent.run.record.rundir`), which ``stepagent fit`` reads.

The record decides nothing: it imports neither the safety kernel
(:mod:`agent.run.kernel`), which writes into it, nor the fits (:mod:`agent.run.fits`),
which read it.
"""
