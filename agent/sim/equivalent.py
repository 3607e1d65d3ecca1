"""The model of a structure a simulated plant's response *is*: what an identifier that
fits a FOPDT (or a second order) should find, to check it against.

A plant file's true model names a path's own deadtime and lag; the response an MV gets
through the loops around it is more than that path. The fired heater's TIC-101.OP acts
through FIC-101's closed loop (seconds of lag), and with AIC-103 in AUTO through the O2
trim, which answers each move of fuel with air that cools the heater: its step response
starts at 2 °C/% and settles at 1.6 °C/%. No FOPDT has that shape; the one that fits it
best has a deadtime of 269.4 s and a lag of 162.6 s (the path: 267 s, 186 s). A FOPDT fitted
from the plant's records is right when it finds that one, and a check against the path's
figures would hide an error of its own size (a recorder half a scan off, say). The second
order with lead that fits it best (θ 274.0 s, lags 184.8 s and 79.2 s, lead 102.8 s)
leaves an eighth of the FOPDT's misfit (0.0030 °C against 0.024): what a fit that
chooses the second order should find.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Literal

import numpy as np

from agent.errors import SimulationError
from agent.identify import ProcessModel, fit
from agent.sim.outcome import WriteOutcome
from agent.sim.pid import Mode
from agent.sim.plant import Plant
from agent.sim.plantfile import PlantFile

__all__ = ["Equivalent", "equivalent"]


@dataclass(frozen=True)
class Equivalent:
    """A plant's response to one step of an MV, and the model of a structure that fits it
    best.

    Attributes
    ----------
    model
        The model (gain in PV units per MV unit, deadtime, lags and lead in s).
    misfit
        The standard deviation of what the model leaves of the response, PV units (0 for
        a plant that is a model of that structure).
    """

    model: ProcessModel
    misfit: float


def equivalent(
    spec: PlantFile,
    pv: str,
    mv: str,
    modes: Mapping[str, str],
    *,
    step: float,
    model: Literal["fopdt", "sopdt"] = "fopdt",
    disturbance: str | None = None,
    settle_s: float = 600.0,
    horizon_s: float = 4000.0,
) -> Equivalent:
    """The model of structure ``model`` that best fits ``pv``'s noise-free answer to a step
    of ``mv``.

    The plant runs without noise and without its routine (no operator moves it) with its
    loops in ``modes``, settles, then ``mv`` is
    stepped by ``step`` (or ``disturbance`` is, ``mv`` being the indicator that reads
    it) and ``pv`` and the input recorded each plant step for ``horizon_s``; the FOPDT
    is fitted at the plant's step with the step's instant known.

    Parameters
    ----------
    spec
        The plant file (its noise is removed here).
    pv, mv
        The response's tag and the written tag stepped (``TIC-101.PV``, ``TIC-101.OP``).
    modes
        ``{loop: MAN|AUTO|CAS}`` while the step is made.
    step
        The step's size, ``mv``'s units (the disturbance's).
    model
        The structure fitted: ``fopdt`` or ``sopdt`` (second order with lead).
    disturbance
        The disturbance stepped, ``mv`` being the indicator that measures it
        (``feed_flow``, ``FI-102.PV``): the model is against the disturbance itself, as
        an indicator shows a step routine operation makes (in the plant step it is made;
        one made between two plant steps, as a test's ``inject_disturbance`` does, its
        indicator shows a step late).
    settle_s, horizon_s
        Plant time before the step and recorded after it, s.

    Returns
    -------
    Equivalent
        The model and what it leaves.

    Raises
    ------
    SimulationError
        When ``mv`` cannot be written in ``modes`` (an OP of a loop in AUTO).
    """
    # A routine's operators would move the plant during the step.
    plant = Plant(spec.without_noise().model_copy(update={"routine": None}))
    for loop, mode in modes.items():
        plant.set_mode_as_operator(loop, Mode[mode])
    plant.advance(settle_s)
    before = round(60.0 / plant.dt_s)
    rows = before + round(horizon_s / plant.dt_s)
    y, u = np.empty(rows), np.empty(rows)
    for k in range(rows):
        if k == before and disturbance is not None:
            plant.inject_disturbance(disturbance, step)
        elif k == before and plant.write(mv, plant.value(mv) + step) is not WriteOutcome.OK:
            raise SimulationError(f"{mv} cannot be stepped in the modes {dict(modes)}")
        y[k] = plant.value(pv)
        u[k] = plant.disturbance(disturbance) if disturbance is not None else plant.value(mv)
        plant.advance(plant.dt_s)
    # A trace of noise far under the response: the fit's intervals need some.
    y = y + np.random.default_rng(0).normal(0.0, 1e-6 * abs(step), rows)
    found = fit(y, {mv: u}, plant.dt_s, model=model, pv=pv)
    return Equivalent(found.paths[0].model, float(found.metrics.noise_sd))
