"""The fits of a run: models from its record.

A plan's models from records on the scan grid (:mod:`~agent.run.fits.planfit`, with
what each model carries for an MPC: :mod:`~agent.run.fits.context`; a DV taken as
sampled: :mod:`~agent.run.fits.sampled`); a run's fit when
its test ends (:mod:`~agent.run.fits.fitting`); the refit during a test that may end it
early (:mod:`~agent.run.fits.online`) and the judgement of when its models are good
enough (:mod:`~agent.run.fits.sufficiency`). The estimation itself is
:mod:`agent.identify`'s; models from the historian are :mod:`agent.history`'s.
"""
