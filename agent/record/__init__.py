"""The record: what a run writes down, and when.

The run's clocks (:mod:`~agent.record.clock`, lockstep or wall) and the work that must
finish under cancellation (:mod:`~agent.record.shield`); each MV's value in force
(:mod:`~agent.record.inforce`) and the scans put on the grid (:mod:`~agent.record.recorder`,
:mod:`~agent.record.tail`); the journal and its typed events (:mod:`~agent.record.journal`,
:mod:`~agent.record.events`, :mod:`~agent.record.runstate`), written so they survive power
loss (:mod:`~agent.record.durable`); and the run's directory that holds them all
(:mod:`~agent.record.rundir`), which ``stepagent fit`` reads.

The record decides nothing: it imports neither the safety kernel (:mod:`agent.safety`),
which writes into it, nor the fits (:mod:`agent.fits`), which read it.
"""
