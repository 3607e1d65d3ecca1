"""The parts of a running test, each an object given the :class:`~.shared.RunningTest`
they share: the writer (and its landing of one move, and the soft limits), the scanner
(readiness and the recorder), the judge (the monitor, the connection watch, the stop
watch), the heartbeat and the identifier. :mod:`agent.run.tasks` runs them as one task
group."""
