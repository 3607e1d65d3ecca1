"""The fits: models from a run's record or from a historian window.

A plan's models from records on the scan grid (:mod:`~agent.run.fits.planfit`, with what each
model carries for an MPC: :mod:`~agent.run.fits.context`); a run's fit when its test ends
(:mod:`~agent.run.fits.fitting`), the refit during a test
that may end it early (:mod:`~agent.run.fits.online`) and the judgement of when its models
are good enough (:mod:`~agent.run.fits.sufficiency`); and the fit of a window of the
historian (:mod:`~agent.history.window`), read in chunks through the records pipeline
(:mod:`agent.records`). The estimation itself is :mod:`agent.identify`'s.
"""
