"""Models from the historian: what routine operation already recorded.

Today the fit of a window an engineer chose (:mod:`~agent.history.window`: the plan's
tags read through OPC UA Historical Access in chunks, put on the scan grid by the
records pipeline, :mod:`agent.records`, and fitted as segments of one record, as a run's
data are by :mod:`agent.run.fits`). It reads and never writes: nothing here reaches the
safety kernel or the runner.
"""
